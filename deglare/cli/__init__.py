"""deglare: run glare-reduction methods on images and score them on paired datasets.

Subcommands live in their own modules (``register(subparsers)``), dispatched by
:func:`simgen.cli.run`, which turns bad input into a one-line ``error: ...`` on stderr and exit
status 2.
"""

from __future__ import annotations

import sys

from simgen.cli import build_parser, run

# one line per subcommand module (each defines register(subparsers))
COMMANDS = [
    "deglare.cli.apply",
    "deglare.cli.score",
    "deglare.cli.train_detector",
]


def main(argv=None) -> int:
    return run(build_parser("deglare", COMMANDS, __doc__.splitlines()[0]), argv)


if __name__ == "__main__":
    sys.exit(main())
