"""The local misregistration nuisance (:mod:`simgen.gap.misreg`) on a pair whose displacement
field is written in this test: a smooth sub-pixel warp of a textured clear shot, plus a thin
bright streak that the field must not absorb."""

from __future__ import annotations

import numpy as np

from simgen.gap.misreg import BOUND_PX, apply_displacement, refine


def _scene(H=96, W=128, seed=3):
    from scipy import ndimage

    rng = np.random.default_rng(seed)
    tex = ndimage.gaussian_filter(rng.random((H, W)), 2.0)
    tex = 0.05 + 0.6 * (tex - tex.min()) / np.ptp(tex)
    return np.stack([tex, tex * 0.9, tex * 0.8], axis=-1)


def test_recovers_a_smooth_subpixel_field_and_leaves_the_streak():
    clear = _scene()
    H, W = clear.shape[:2]
    yy, xx = np.mgrid[:H, :W]
    field = np.stack([0.8 * np.cos(xx / W * np.pi), -0.6 * (yy / H)], axis=-1)
    flare = apply_displacement(clear, field)
    streak = np.exp(-0.5 * ((yy - 0.4 * xx - 20) / 0.8) ** 2) * 0.1
    flare = flare + streak[:, :, None]
    use = np.ones((H, W), bool)
    use[:4], use[-4:], use[:, :4], use[:, -4:] = False, False, False, False
    out, rec = refine(flare, clear, use, tiles=8)
    inner = (slice(16, -16), slice(16, -16))
    before = np.abs(np.log(flare / clear))[inner][(streak[inner] < 1e-3)]
    after = np.abs(np.log(flare / out))[inner][(streak[inner] < 1e-3)]
    # the misregistration residual away from the streak mostly goes
    assert np.median(after) < 0.3 * np.median(before)
    assert rec["max_px"] <= BOUND_PX
    # the streak stays in the residual (flare - refined clear): at least 80 % of its light
    on = streak > 0.05
    assert (flare - out).mean(axis=2)[on].sum() > 0.8 * streak[on].sum()


def test_no_displacement_on_a_registered_pair():
    clear = _scene(seed=4)
    rng = np.random.default_rng(1)
    flare = clear * np.exp(0.01 * rng.standard_normal(clear.shape))
    out, rec = refine(flare, clear, np.ones(clear.shape[:2], bool))
    assert rec["max_px"] < 0.2
