"""Polar tiles round the sources: the photo pairs' split into fit and held-out pixels.

A streak is a line from its source. On a checkerboard of square tiles a line at 45 degrees
steps from tile to tile along the board's diagonal and stays on one colour; at 35-56 degrees
it does for several tiles. Its bright start (the two or three tiles next to the source, which
hold most of its excess) then lies on one side of the split, and the side decides: on a
synthetic pair with four rays at 40, 130, 220 and 310 degrees (``tests/test_gap_crossfit.py``)
the held-out share of ``starburst`` is 0.65 with one colour fitted and 0.03 with the other.

Here every pixel belongs to its nearest source (the nearest clipped pixel, Euclidean distance
transform) and is tiled in polar coordinates about that source: ``SECTORS`` sectors of
equal angle about its centroid and bands of ``BAND_PX`` of distance from its edge. The
colours alternate in both (``(sector + band) mod 2``), so a line from a source, at any angle,
crosses the bands of its sector and lies half on each colour from its first pixels on (a line
along a sector's edge is on two sectors of opposite colours, band by band); a ring or a halo
about it is on every sector, half on each colour too. Far from every source the tiles are
long arcs (at 100 px, 39 x ``BAND_PX`` px with 16 sectors).
"""

from __future__ import annotations

import numpy as np

SECTORS = 16  # sectors of 22.5 degrees about each source
BAND_PX = 8.0  # bands of distance from the source's edge


def polar_tiles(sources: np.ndarray, sectors: int = SECTORS,
                band_px: float = BAND_PX) -> tuple[np.ndarray, np.ndarray]:
    """(tile index H x W, 0 .. n-1; colour H x W, 0 or 1) of the polar tiles about the sources
    (H x W bool, True on the clipped pixels; at least one). A source's own pixels are band 0
    of their sector."""
    from scipy import ndimage

    H, W = sources.shape
    lab, n = ndimage.label(sources)
    if n == 0:
        raise ValueError("polar_tiles: no source")
    dist, (iy, ix) = ndimage.distance_transform_edt(~sources, return_indices=True)
    owner = lab[iy, ix]  # the source of the nearest clipped pixel
    cy, cx = (np.asarray(c) for c in zip(*ndimage.center_of_mass(sources, lab,
                                                                 range(1, n + 1))))
    yy, xx = np.mgrid[:H, :W]
    ang = np.arctan2(yy - cy[owner - 1], xx - cx[owner - 1]) % (2 * np.pi)
    sector = np.minimum((ang / (2 * np.pi) * sectors).astype(np.int64), sectors - 1)
    band = (dist / band_px).astype(np.int64)
    colour = (sector + band) % 2
    key = (owner.astype(np.int64) * sectors + sector) * (int(band.max()) + 1) + band
    _, tiles = np.unique(key.ravel(), return_inverse=True)
    return tiles.reshape(H, W), colour
