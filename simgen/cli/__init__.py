"""simgen: camera models, paired datasets, GSF calibration, sim-to-real gap diagnosis.

Each subcommand lives in its own module exposing ``register(subparsers)``, which adds a parser whose
``func`` default takes the parsed args and returns an exit code (0 on success). Bad input raises
:class:`simgen.errors.SimgenError`; this entry point turns it into a one-line ``error: ...`` on
stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from simgen.errors import SimgenError

# one line per subcommand module (each defines register(subparsers))
COMMANDS = [
    "simgen.cli.expose",
    "simgen.cli.gap",
    "simgen.cli.generate",
    "simgen.cli.demo",
    "simgen.cli.calibrate",
]


def build_parser(prog: str = "simgen", commands=None, description: str | None = None
                 ) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=description or __doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    for mod in COMMANDS if commands is None else commands:
        importlib.import_module(mod).register(sub)
    return parser


def run(parser: argparse.ArgumentParser, argv=None) -> int:
    """Parse ``argv`` and run the chosen subcommand; bad input -> one line on stderr, exit 2."""
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except SimgenError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130


def main(argv=None) -> int:
    return run(build_parser(), argv)


if __name__ == "__main__":
    sys.exit(main())
