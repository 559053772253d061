"""Field checks of the TOML files (camera profiles, GSF files, scene and dataset recipes).

Every check raises :class:`~simgen.errors.ProfileError` with a one-line message that names the
file and the field: ``<where> <reason>``, where ``where`` is ``"<source>: field '<name>'"``
(:func:`field`) or any other prefix a caller passes (scene recipes use
``"<source>: <section>.<field>:"``). The helpers that take a mapping ``d`` and a ``key`` return
``default`` when the key is absent, or raise "missing field" when no default is given.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

from simgen.errors import ProfileError

REQUIRED = object()  # the default of a field that must be present


def parse_toml(text, source) -> dict:
    """Parse TOML ``text`` (str or UTF-8 bytes); a malformed file raises ProfileError naming
    ``source`` and the parser's reason."""
    try:
        if isinstance(text, bytes):
            text = text.decode("utf-8")
        return tomllib.loads(text)
    except UnicodeDecodeError:
        raise ProfileError(f"{source}: not UTF-8 text") from None
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{source}: malformed TOML ({exc})") from None


def read_toml(path) -> dict:
    """Read and parse the TOML file ``path`` (errors name the file)."""
    path = Path(path)
    if not path.is_file():
        raise ProfileError(f"{path}: no such file")
    return parse_toml(path.read_bytes(), path)


def field(source: str, name: str) -> str:
    """The ``where`` prefix of a field: ``<source>: field '<name>'``."""
    return f"{source}: field '{name}'"


def error(where: str, msg: str) -> ProfileError:
    return ProfileError(f"{where} {msg}")


def field_error(source: str, name: str, msg: str) -> ProfileError:
    return error(field(source, name), msg)


def missing(source: str, name: str) -> ProfileError:
    return ProfileError(f"{source}: missing field '{name}'")


def _bounds(lo, hi, lo_open) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{lo}, {hi}]"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {lo}"
    return f"<= {hi}"


def check_number(value, where: str, lo=None, hi=None, lo_open: bool = False,
                 integer: bool = False, integral_floats: bool = True):
    """``value`` as a float (``integer``: an int) after checking type and bounds.

    ``integer`` with ``integral_floats`` accepts floats with an integral value (``3.0``).
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        kind = "an integer" if integer else "a finite number"
        raise error(where, f"must be {kind}, got {value!r}")
    if integer and not (isinstance(value, int)
                        or (integral_floats and math.isfinite(value) and value.is_integer())):
        raise error(where, f"must be an integer, got {value!r}")
    if not math.isfinite(value):
        raise error(where, f"must be a finite number, got {value!r}")
    if (lo is not None and (value <= lo if lo_open else value < lo)) or \
            (hi is not None and value > hi):
        raise error(where, f"must be {_bounds(lo, hi, lo_open)}, got {value!r}")
    return int(value) if integer else float(value)


def number(d: dict, key: str, source: str, lo=None, hi=None, lo_open: bool = False,
           default=REQUIRED, per_channel: bool = False, name: str | None = None):
    """A finite number (float) within bounds; ``per_channel`` also takes a list of 1 or 3
    numbers (returned as a list of floats). ``name``: the field as shown (default ``key``)."""
    name = key if name is None else name
    if key not in d:
        if default is REQUIRED:
            raise missing(source, name)
        return default
    v = d[key]
    where = field(source, name)
    if per_channel and isinstance(v, list):
        if len(v) not in (1, 3):
            raise error(where, f"must be a number or a list of 3, got {v!r}")
        return [check_number(x, where, lo, hi, lo_open) for x in v]
    return check_number(v, where, lo, hi, lo_open)


def integer(d: dict, key: str, source: str, lo=None, hi=None, default=REQUIRED,
            integral_floats: bool = False, name: str | None = None) -> int:
    """An integer within bounds (``integral_floats``: ``3.0`` counts as 3)."""
    name = key if name is None else name
    if key not in d:
        if default is REQUIRED:
            raise missing(source, name)
        return default
    return check_number(d[key], field(source, name), lo, hi, integer=True,
                        integral_floats=integral_floats)


def triple(d: dict, key: str, source: str, lo=0.0, hi=None, lo_open: bool = True) -> tuple:
    """A list of exactly 3 numbers within bounds, as a tuple of floats."""
    v = d.get(key)
    where = field(source, key)
    if not isinstance(v, list) or len(v) != 3:
        raise error(where, f"must be a list of 3 numbers, got {v!r}")
    return tuple(check_number(x, where, lo, hi, lo_open) for x in v)


def name_list(d: dict, key: str, source: str, default=REQUIRED) -> list:
    """A non-empty list of distinct non-empty names (a single string counts as a list of one)."""
    if key not in d:
        if default is REQUIRED:
            raise missing(source, key)
        return list(default)
    v = d[key]
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, list) or not v or not all(isinstance(x, str) and x for x in v):
        raise field_error(source, key, f"must be a non-empty list of names, got {v!r}")
    if len(set(v)) != len(v):
        raise field_error(source, key, f"has duplicates: {v!r}")
    return v


def table(d: dict, key: str, source: str) -> dict:
    """A required sub-table ``[key]``."""
    t = d.get(key)
    if t is None:
        raise ProfileError(f"{source}: missing table [{key}]")
    if not isinstance(t, dict):
        raise ProfileError(f"{source}: [{key}] must be a table")
    return t


def boolean(value, where: str) -> bool:
    if not isinstance(value, bool):
        raise error(where, f"must be true or false, got {value!r}")
    return value


def choice(value, where: str, choices) -> str:
    if not isinstance(value, str) or value not in choices:
        raise error(where, f"must be one of {', '.join(choices)}, got {value!r}")
    return value


def unknown_keys(d: dict, known, source: str, prefix: str = "") -> None:
    """Raise on the first key of ``d`` not in ``known`` (sorted, so the message is stable)."""
    bad = sorted(set(d) - set(known))
    if bad:
        raise ProfileError(f"{source}: unknown field '{prefix}{bad[0]}' "
                           f"(known: {', '.join(sorted(known))})")
