"""The one record of software versions that go into outputs (capture sidecars, dataset manifests,
calibration provenance): Python and the packages that shape the output bytes."""

from __future__ import annotations

import functools
import platform
from importlib import metadata

# distribution names
VERSIONED_PACKAGES = ("glare-sim", "numpy", "scipy", "mitsuba", "drjit", "openexr",
                      "opencv-contrib-python-headless", "colour-science", "colour-demosaicing",
                      "trimesh")


@functools.lru_cache(maxsize=1)
def _versions() -> tuple:
    from simgen import __version__

    out = {"python": platform.python_version(), "simgen": __version__}
    for name in VERSIONED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return tuple(out.items())


def package_versions() -> dict:
    """``{"python": ..., "simgen": ..., distribution: version or None}`` for :data:`VERSIONED_PACKAGES`."""
    return dict(_versions())
