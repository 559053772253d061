"""Compare two ``simgen demo`` outputs, before and after a change that must not change numbers.

Compares ``summary.json``, the deglare ``results.json`` metric values and the dataset manifest
checksums. Keys that hold timings, versions or paths are left out.

Usage: ``python scripts/compare_demo.py OLD_DEMO_DIR NEW_DEMO_DIR``; exit status 1 on any
difference.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

DROP = ("timing", "notes", "seconds", "time", "elapsed", "version", "path", "dir", "out",
        "created", "_s", "packages", "per_s")


def clean(x):
    if isinstance(x, dict):
        return {k: clean(v) for k, v in x.items() if not any(d in k.lower() for d in DROP)}
    if isinstance(x, list):
        return [clean(v) for v in x]
    if isinstance(x, str) and "/" in x:
        return "<path>"
    return x


def diff(a, b, where="") -> list[str]:
    if type(a) is not type(b):
        return [f"{where}: {a!r} != {b!r}"[:300]]
    if isinstance(a, dict):
        out = []
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                out.append(f"{where}.{k}: only in {'new' if k not in a else 'old'}")
            else:
                out += diff(a[k], b[k], f"{where}.{k}")
        return out
    if isinstance(a, list):
        if len(a) != len(b):
            return [f"{where}: length {len(a)} != {len(b)}"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in diff(x, y, f"{where}[{i}]")]
    both_nan = isinstance(a, float) and a != a and b != b
    return [] if a == b or both_nan else [f"{where}: {a!r} != {b!r}"[:300]]


def main(argv) -> int:
    old, new = Path(argv[0]), Path(argv[1])
    bad = 0
    for rel in ("summary.json", "deglare/results.json"):
        d = diff(clean(json.loads((old / rel).read_text())),
                 clean(json.loads((new / rel).read_text())), rel)
        print(rel, "identical" if not d else f"{len(d)} differences")
        for line in d[:20]:
            print("  ", line)
        bad += len(d)
    files_old = json.loads((old / "dataset" / "manifest.json").read_text())["files"]
    files_new = json.loads((new / "dataset" / "manifest.json").read_text())["files"]
    d = diff(files_old, files_new, "manifest.files")
    print("manifest checksums", "identical" if not d else f"{len(d)} differences",
          f"({len(files_old)} files)")
    for line in d[:20]:
        print("  ", line)
    bad += len(d)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
