"""The layout's rules (docs/ARCHITECTURE.md), checked on the source tree:

* no import cycle among project modules;
* no source file over 600 lines (data tables excepted);
* outside ``simgen.dataset``, no module spells a capture's or a frame record's file name;
* library modules never import a command module (commands are leaves).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("simgen", "deglare")
DATA_TABLES = {"simgen/render/scenes/spectral_tables.py"}  # numbers only
MAX_LINES = 600


def _modules() -> dict:
    mods = {}
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            parts = list(p.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            mods[".".join(parts)] = p
    return mods


def _imports(name: str, path: Path, mods: dict) -> set:
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = name.split(".") if is_pkg else name.split(".")[:-1]
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([node.module] if node.module else []))
            names = [base] + [f"{base}.{a.name}" for a in node.names]
        else:
            continue
        out.update(n for n in names if n in mods)
    out.discard(name)
    # a package's own submodules importing the package face are not cycles
    return {d for d in out if not (name.startswith(d + ".") and mods[d].name == "__init__.py")}


def _cycles(graph: dict) -> list:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, on, stack, out, counter = {}, {}, set(), [], [], [0]

    def visit(v):
        work = [(v, iter(sorted(graph[v])))]
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        while work:
            node, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = counter[0]
                    counter[0] += 1
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                    break
                if w in on:
                    low[node] = min(low[node], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    comp = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        comp.append(w)
                        if w == node:
                            break
                    if len(comp) > 1:
                        out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_planted_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycle():
    mods = _modules()
    graph = {m: _imports(m, p, mods) for m, p in mods.items()}
    assert _cycles(graph) == []


def test_no_source_file_over_600_lines():
    long = []
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            rel = p.relative_to(ROOT).as_posix()
            n = len(p.read_text().splitlines())
            if n > MAX_LINES and rel not in DATA_TABLES:
                long.append((rel, n))
    assert long == []


LAYOUT_NAMES = re.compile(r"raw_(\{|glare|uniform|mosaic)|glare_free\.png|frame\.json")


def test_only_the_dataset_package_spells_the_layout():
    spellers = []
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            rel = p.relative_to(ROOT).as_posix()
            if rel.startswith("simgen/dataset/"):
                continue
            if LAYOUT_NAMES.search(p.read_text()):
                spellers.append(rel)
    assert spellers == []


def test_library_never_imports_a_command_module():
    mods = _modules()
    bad = []
    for m, p in mods.items():
        if ".cli" in m or m.endswith(".cli"):
            continue
        bad += [(m, d) for d in _imports(m, p, mods) if ".cli." in d or d.endswith(".cli")]
    assert bad == []
