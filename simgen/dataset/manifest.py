"""Dataset manifest: schema version, recipe, seeds, package versions and the sha256 of every file.

``manifest.json`` is written last (atomically) by ``simgen generate``; a dataset directory without
it is incomplete (``--resume`` continues it). Its ``files`` table maps every file of the dataset,
relative to the dataset root with ``/`` separators, to its sha256; the manifest itself is the only
file not listed. The manifest holds no timestamps or timings, so the same recipe and seed give a
byte-identical manifest (the determinism test relies on it).

Each frame directory carries a ``frame.json`` (written after all of the frame's files) listing the
sha256 of the frame's files: ``--resume`` trusts a frame only when its ``frame.json`` exists and
every listed file still hashes to the recorded value.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from simgen.dataset.layout import FRAME_RECORD_NAME, MANIFEST_NAME
from simgen.errors import InputError

SCHEMA = "simgen.dataset.reader"
SCHEMA_VERSION = 1
__all__ = ["SCHEMA", "SCHEMA_VERSION", "MANIFEST_NAME", "FRAME_RECORD_NAME", "sha256_file",
           "sha256_bytes", "relpath", "hash_files", "check_files", "load_json", "load_manifest",
           "list_dataset_files", "is_temp_name"]

_CHUNK = 1 << 20


def sha256_file(path) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while True:
            block = fh.read(_CHUNK)
            if not block:
                break
            h.update(block)
    return h.hexdigest()


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def relpath(path, root) -> str:
    """``path`` relative to ``root`` with ``/`` separators (manifest keys)."""
    return Path(path).resolve().relative_to(Path(root).resolve()).as_posix()


def hash_files(root, rel_paths) -> dict:
    """``{rel: sha256}`` for the given relative paths, in sorted order."""
    root = Path(root)
    return {rel: sha256_file(root / rel) for rel in sorted(rel_paths)}


def check_files(root, files: dict) -> list[str]:
    """Problems with ``files`` (``{rel: sha256}``) under ``root``: missing or changed files.

    Returns one line per problem (empty when every file is present and hashes as recorded).
    """
    root = Path(root)
    problems = []
    for rel, digest in files.items():
        p = root / rel
        if not p.is_file():
            problems.append(f"{rel}: missing")
        elif sha256_file(p) != digest:
            problems.append(f"{rel}: sha256 mismatch (file changed or truncated)")
    return problems


def load_json(path, what="file") -> dict:
    """Read a JSON object; :class:`InputError` naming the file when absent or malformed."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such {what}")
    try:
        obj = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: malformed JSON ({exc})") from None
    if not isinstance(obj, dict):
        raise InputError(f"{path}: expected a JSON object")
    return obj


def load_manifest(root) -> dict:
    """The manifest of dataset ``root``, schema-checked."""
    root = Path(root)
    path = root / MANIFEST_NAME
    if not root.is_dir():
        raise InputError(f"{root}: not a directory")
    if not path.is_file():
        raise InputError(f"{path}: missing (incomplete dataset? rerun `simgen generate` with "
                         f"--resume)")
    man = load_json(path, "manifest")
    if man.get("schema") != SCHEMA:
        raise InputError(f"{path}: field 'schema' is {man.get('schema')!r}, expected {SCHEMA!r}")
    version = man.get("schema_version")
    if not isinstance(version, int) or version > SCHEMA_VERSION or version < 1:
        raise InputError(f"{path}: field 'schema_version' {version!r} unsupported "
                         f"(this simgen reads 1..{SCHEMA_VERSION})")
    for key in ("files", "frames", "recipe", "seeds", "versions"):
        if key not in man:
            raise InputError(f"{path}: missing field {key!r}")
    if not isinstance(man["files"], dict):
        raise InputError(f"{path}: field 'files' must be an object of path -> sha256")
    return man


def list_dataset_files(root) -> list[str]:
    """Every regular file under ``root`` except the manifest, as sorted relative paths."""
    root = Path(root)
    out = []
    for p in root.rglob("*"):
        if p.is_file():
            rel = p.relative_to(root).as_posix()
            if rel != MANIFEST_NAME:
                out.append(rel)
    return sorted(out)


def is_temp_name(name: str) -> bool:
    """Names :mod:`simgen.io.atomic` gives temporaries (``.stem.XXXX.tmp.ext``)."""
    return name.startswith(".") and ".tmp" in name
