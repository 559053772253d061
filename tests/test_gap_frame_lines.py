"""Lines of no emitter (:func:`simgen.gap.lines.frame_lines`, :func:`simgen.gap.lines.
add_frame_lines`): thin lines whose source lies outside the frame, drawn over a textured
background by code written here (distance to a line, not the module's binning), must be found
to 1 degree and 1 pixel with nothing found off them, and their emitter placed outside the
frame at the brighter end, pointing in; the texture alone gives at most one line."""

from __future__ import annotations

import numpy as np
from conftest import line_clutter

from simgen.gap.lines import FRAME_Z_MIN, add_frame_lines, frame_lines

H, W = 150, 220
# (a point of the line (y, x) outside the frame, direction in degrees from +x towards +y)
LINES = (((-30.0, 40.0), 62.0), ((90.0, 260.0), 167.0))


def _line(p, deg, amp, fwhm, fade=0.0):
    """A line through ``p`` (y, x) in direction ``deg``: a Gaussian of FWHM ``fwhm`` across,
    ``amp * exp(-fade * t)`` along (``t`` from ``p`` along the direction)."""
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    d = np.deg2rad(deg)
    dist = np.abs((xx - p[1]) * np.sin(d) - (yy - p[0]) * np.cos(d))
    t = (xx - p[1]) * np.cos(d) + (yy - p[0]) * np.sin(d)
    return amp * np.exp(-0.5 * (dist / (fwhm / 2.3548)) ** 2) * np.exp(-fade * t)


def _dist_to(found, p, deg):
    """Direction error (degrees, mod 180) and the distance (px) of ``p`` from a found line."""
    th = found["theta"]
    c = np.array([0.5 * (H - 1), 0.5 * (W - 1)]) + found["rho"] * np.array(
        [np.cos(th), -np.sin(th)])
    dd = np.asarray(p) - c
    across = abs(dd[0] * np.cos(th) - dd[1] * np.sin(th))
    err = abs((np.degrees(th) - deg + 90.0) % 180.0 - 90.0)
    return err, across


def test_lines_from_outside_the_frame_are_found():
    rng = np.random.default_rng(21)
    ex = line_clutter(rng, (H, W), 1.0, 0.7)
    for p, deg in LINES:
        ex += _line(p, deg, 2.0, 1.3)
    found = frame_lines(ex, np.ones((H, W), bool))
    for p, deg in LINES:
        assert any(e <= 1.0 and a <= 1.0 for e, a in (_dist_to(f, p, deg) for f in found)), \
            (p, deg, found)
    # at most one off them (a line's neighbours within 4 degrees and 3 px are one line), as for
    # the texture alone (below): z >= FRAME_Z_MIN over ~6e4 lines of a heavy-tailed texture
    off = [f for f in found
           if not any(e <= 4.0 and a <= 3.0 for e, a in (_dist_to(f, p, deg) for p, deg in LINES))]
    assert len(off) <= 1, off
    # and the drawn lines far above it
    assert min(f["z"] for f in found if f not in off) > 2 * max([f["z"] for f in off] + [0.0])


def test_texture_alone_has_at_most_one_frame_line():
    rng = np.random.default_rng(22)
    found = frame_lines(line_clutter(rng, (H, W), 1.0, 0.7), np.ones((H, W), bool))
    assert len(found) <= 1, found
    assert all(f["z"] >= FRAME_Z_MIN for f in found)


def test_the_emitter_of_a_line_from_outside_is_outside_at_its_brighter_end():
    rng = np.random.default_rng(23)
    # one line entering at the top, fading downwards (its source above the frame)
    p, deg = LINES[0]
    ex = line_clutter(rng, (H, W), 1.0, 0.7) + _line(p, deg, 4.0, 1.3, fade=1.0 / 120.0)
    use = np.ones((H, W), bool)
    ems = add_frame_lines([], ex, use, np.zeros((H, W), bool))
    ours = [e for e in ems if e.get("frame_line")]
    assert ours
    best = min(ours, key=lambda e: abs((np.degrees(e["angles"][0]) - deg + 180) % 360 - 180))
    cy, cx = best["centre"]
    assert cy < 0.0  # above the frame, where the line is brightest
    assert abs((np.degrees(best["angles"][0]) - deg + 180) % 360 - 180) <= 1.5  # pointing in
    # a candidate that already runs along the line covers it: no new emitter
    cover = [{"centre": [cy, cx], "angles": list(best["angles"]), "kind": "free"}]
    again = add_frame_lines(cover, ex, use, np.zeros((H, W), bool))
    near = [e for e in again[1:] if abs((np.degrees(e["angles"][0]) - deg + 90) % 180 - 90) <= 2]
    assert not near, near
