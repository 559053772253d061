"""Command-line options shared by several commands (``simgen generate``, ``deglare score``)."""

from __future__ import annotations


def add_ray_arguments(p) -> None:
    """``--address``, ``--fallback-local``, ``--connect-timeout`` (also used by deglare)."""
    p.add_argument("--address", default=None,
                   help="run on the Ray cluster at this address (HOST:PORT of its head, or "
                        "'auto'; default: $RAY_ADDRESS, else no cluster). Output must be on "
                        "storage every node mounts at the same path")
    p.add_argument("--fallback-local", action="store_true",
                   help="work in-process (with a warning) when Ray cannot start or the "
                        "cluster cannot be reached (default: exit with an error)")
    p.add_argument("--connect-timeout", type=float, default=30.0, metavar="S",
                   help="give up starting / reaching Ray after S seconds (default 30)")
