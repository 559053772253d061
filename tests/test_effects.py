"""The effect registry: vignetting (cos^4), chromatic GSF, ghosts, blooming, defocus, and the
``--effect NAME:key=value`` syntax."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simgen.camera.effects import (
    EFFECTS,
    STAGES,
    EffectContext,
    parse_spec,
    pillbox_kernel,
    resolve,
    vignetting_falloff,
)
from simgen.camera.gsf import ExpTerm, ParametricGSF
from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.errors import InputError


def test_registry_has_required_effects():
    for name in ("vignetting", "chromatic_gsf", "ghosts", "blooming", "defocus"):
        assert name in EFFECTS
    for eff in EFFECTS.values():
        assert eff.stage in STAGES
        for p in eff.params.values():
            assert p.lo <= p.default <= p.hi


def test_vignetting_cos4_at_corner_by_hand():
    H, W, f = 30, 40, 50.0
    v = vignetting_falloff(H, W, f)
    # corner pixel (0, 0): distance from the image centre ((H-1)/2, (W-1)/2)
    r = math.hypot(14.5, 19.5)
    theta = math.atan(r / f)
    assert v[0, 0] == pytest.approx(math.cos(theta) ** 4, rel=1e-12)
    assert v[H - 1, W - 1] == pytest.approx(math.cos(theta) ** 4, rel=1e-12)
    assert vignetting_falloff(H, W, f, strength=0.5)[0, 0] == pytest.approx(math.cos(theta) ** 2)
    assert v.max() <= 1.0 and v[14, 19] > 0.999


def test_vignetting_in_the_camera():
    """Through the camera (delta GSF, uniform radiance, no noise): corner/centre ratio follows
    cos^4 of the field angle with the profile's focal length scaled to the image grid."""
    prof = load_profile("ids_ui3860cp")
    H, W = 30, 54
    cam = Camera(prof, gsf=ParametricGSF.delta(), effects=[("vignetting", {})])
    opt = cam.optical_image(np.ones((H, W, 3), np.float32))
    f_px = 3.5e-3 / 2.9e-6 * W / 1936  # 3.5 mm lens, 2.9 um pixels, image W px over 1936
    r = math.hypot((H - 1) / 2, (W - 1) / 2)
    expected = math.cos(math.atan(r / f_px)) ** 4
    assert opt[0, 0, 1] == pytest.approx(expected, rel=1e-9)
    # left edge: a pinhole 3.5 mm lens over the 5.61 mm-wide IMX290 sees 38.7 deg off axis
    edge = math.cos(math.atan(math.hypot(0.5 if H % 2 == 0 else 0.0, (W - 1) / 2) / f_px)) ** 4
    assert opt[H // 2, 0, 0] == pytest.approx(edge, rel=1e-9)
    assert 0.37 < edge < 0.39
    # the ideal capture ignores every effect
    opt_ideal = cam.optical_image(np.ones((H, W, 3), np.float32), ideal=True)
    assert np.all(opt_ideal == 1.0)


def test_chromatic_gsf_effect_scales_amplitude_by_wavelength():
    gsf = ParametricGSF.exp(0.9, 0.01, 0.5, 0.7)
    ctx = EffectContext(width=10, height=10, wavelength_nm=(610.0, 540.0, 465.0))
    eff, p = resolve("chromatic_gsf", {"exponent": 2.0})
    g = eff.apply(gsf, ctx, **p)
    assert g.chromatic
    for c, lam in enumerate((610.0, 540.0, 465.0)):
        p1, terms = g.channel(c)
        assert p1 == 0.9
        assert terms[0].b == pytest.approx(0.01 * (540.0 / lam) ** 2, rel=1e-12)
        assert terms[0].a == pytest.approx(0.5)
    # blue glares more than red (Rayleigh-like 1/lambda^2 scatter)
    assert g.channel(2)[1][0].b > g.channel(0)[1][0].b


def _blob(H, W, cy, cx, sigma, peak=1.0):
    y, x = np.mgrid[0:H, 0:W]
    return peak * np.exp(-((y - cy) ** 2 + (x - cx) ** 2) / (2 * sigma**2))


@pytest.mark.parametrize("m,rtol", [(-1.0, 1e-9), (-0.5, 1e-3), (-2.0, 1e-3)])
def test_ghosts_conserve_energy(m, rtol):
    """A ghost adds reflectance x the input flux (when it lands inside the frame), mirrored
    through the optical centre."""
    H, W = 80, 100
    img = np.zeros((H, W, 3))
    for c in range(3):
        img[:, :, c] = _blob(H, W, 34, 44, 4.0, 100.0 * (c + 1))
    eff, p = resolve("ghosts", {"reflectance": 0.01, "blur_px": 2.0, "magnification": m})
    out = eff.apply(img, EffectContext(width=W, height=H), **p)
    ghost = out - img
    for c in range(3):
        assert ghost[:, :, c].sum() == pytest.approx(0.01 * img[:, :, c].sum(), rel=rtol)
    # the ghost's centroid sits at centre + m * (source - centre)
    g = ghost[:, :, 0]
    y, x = np.mgrid[0:H, 0:W]
    cy, cx = (H - 1) / 2, (W - 1) / 2
    assert (g * y).sum() / g.sum() == pytest.approx(cy + m * (34 - cy), abs=0.05)
    assert (g * x).sum() / g.sum() == pytest.approx(cx + m * (44 - cx), abs=0.05)


def test_stray_light_effects_are_marked_glare():
    assert EFFECTS["ghosts"].is_glare
    assert not EFFECTS["vignetting"].is_glare and not EFFECTS["blooming"].is_glare


def test_blooming_conserves_charge():
    fw = 1000.0
    ctx = EffectContext(width=20, height=40, full_well_e=fw)
    e = np.full((40, 20), 200.0)
    e[18:22, 8:12] = 5000.0  # strongly over the full well
    eff, p = resolve("blooming", {"fraction": 0.5, "passes": 16})
    out = eff.apply(e, ctx, **p)
    assert out.sum() == pytest.approx(e.sum(), rel=1e-12)  # spills stay inside the frame
    # charge moved vertically only: untouched columns keep their values
    np.testing.assert_array_equal(out[:, :8], e[:, :8])
    np.testing.assert_array_equal(out[:, 12:], e[:, 12:])
    assert out[17, 9] > 200.0 and out[16, 9] > 200.0
    # below saturation nothing moves
    low = np.random.default_rng(0).uniform(0, fw, (40, 20))
    np.testing.assert_array_equal(eff.apply(low, ctx, **p), low)
    # and the input array is not modified
    assert e[18, 8] == 5000.0


@pytest.mark.parametrize("radius", [0.6, 1.5, 3.0, 7.3])
def test_defocus_kernel_sums_to_one(radius):
    k = pillbox_kernel(radius)
    assert k.sum() == pytest.approx(1.0, rel=1e-12)
    assert k.shape[0] % 2 == 1 and k.shape == k.shape[::-1]
    np.testing.assert_allclose(k, k[::-1, ::-1])
    # area-sampled disk: the fraction of the peak value times the pixel count ~ pi r^2
    assert k.sum() / k.max() == pytest.approx(math.pi * radius**2, rel=0.15)


def test_defocus_conserves_flux_inside_frame():
    img = np.zeros((40, 40, 3))
    img[20, 20] = 1.0
    eff, p = resolve("defocus", {"radius_px": 3.0})
    out = eff.apply(img, EffectContext(width=40, height=40), **p)
    assert out[:, :, 0].sum() == pytest.approx(1.0, rel=1e-9)
    assert out[20, 24, 0] == 0.0 and out[20, 22, 0] > 0.0


def test_parse_spec():
    assert parse_spec("vignetting") == ("vignetting", {})
    assert parse_spec("vignetting:strength=2") == ("vignetting", {"strength": "2"})
    name, vals = parse_spec("ghosts:reflectance=1e-3, blur_px=4")
    assert name == "ghosts" and vals == {"reflectance": "1e-3", "blur_px": "4"}
    assert resolve(name, vals)[1] == {"reflectance": 1e-3, "blur_px": 4.0, "magnification": -1.0,
                                      "shape": 0.0}


@pytest.mark.parametrize("spec,match", [
    ("vignetting:strength=5", r"vignetting: parameter strength = 5.0 out of range \[0.0, 4.0\]"),
    ("vignetting:strength=-1", "out of range"),
    ("vignetting:strength=nan", "out of range"),
    ("vignetting:strength=abc", "not a number"),
    ("vignetting:power=1", "unknown parameter 'power'"),
    ("vignetting:strength", "expected NAME:key=value"),
    ("sparkle", "effect 'sparkle' unknown"),
    ("ghosts:reflectance=0.2", "ghosts: parameter reflectance"),
    ("blooming:fraction=2", "blooming: parameter fraction"),
])
def test_parse_spec_errors(spec, match):
    with pytest.raises(InputError, match=match):
        parse_spec(spec)


def test_glare_free_drops_glare_effects_keeps_others():
    prof = load_profile("ids_ui3860cp")
    cam = Camera(prof, gsf=ParametricGSF.exp_sum(0.9, [ExpTerm(0.01, 0.5, 0.8)]),
                 effects=[("ghosts", {"reflectance": 0.01}), ("vignetting", {})])
    rad = np.zeros((20, 30, 3), np.float32)
    rad[5, 5] = 1000.0
    free = cam.optical_image(rad, glare_free=True)
    # g = delta and no ghost: the only light is the source, vignetted
    assert np.count_nonzero(free[:, :, 0]) == 1
    f_px = prof.focal_length_px(30)
    r = math.hypot(5 - 9.5, 5 - 14.5)
    assert free[5, 5, 0] == pytest.approx(1000.0 * (f_px**2 / (f_px**2 + r * r)) ** 2, rel=1e-9)


def test_new_effects_registered_with_sources():
    for name in ("chromatic_starburst", "contamination", "row_fpn", "column_fpn"):
        assert name in EFFECTS
        assert "(" in (EFFECTS[name].apply.__doc__ or "") or name in ("row_fpn", "column_fpn")
    assert "shape" in EFFECTS["ghosts"].params and EFFECTS["ghosts"].params["shape"].default == 0


def test_ghost_shape_conserves_energy_and_disk_is_flat():
    ctx = EffectContext(width=64, height=64)
    img = np.zeros((64, 64, 3))
    img[20, 20] = 1.0
    eff, _ = resolve("ghosts")
    gauss = eff.apply(img, ctx, reflectance=1.0, blur_px=3.0, magnification=-1.0, shape=0.0) - img
    disk = eff.apply(img, ctx, reflectance=1.0, blur_px=3.0, magnification=-1.0, shape=1.0) - img
    assert gauss.sum() == pytest.approx(3.0, rel=1e-6) and disk.sum() == pytest.approx(3.0, rel=1e-6)
    # the disk (R = 6) is flat inside: the ghost of (20, 20) sits at (43, 43)
    assert disk[43, 43, 0] == pytest.approx(disk[43, 46, 0], rel=1e-6)
    assert gauss[43, 43, 0] > 1.5 * gauss[43, 46, 0]


def test_chromatic_starburst_red_spikes_reach_further():
    ctx = EffectContext(width=96, height=96)
    img = np.zeros((96, 96, 3))
    img[48, 48] = 1.0
    eff, p = resolve("chromatic_starburst", {"blades": 4, "strength": 0.01, "length_px": 10})
    out = eff.apply(img, ctx, **p) - img
    assert out.sum(axis=(0, 1)) == pytest.approx([0.01] * 3, rel=5e-3)  # less what leaves the frame
    far = out[48, 48 + 30]  # along the 0-degree spike
    assert far[0] > far[1] > far[2] > 0


def test_line_fpn_is_a_fixed_offset_per_line():
    ctx = EffectContext(width=10, height=8)
    e = np.full((8, 10), 100.0)
    col = resolve("column_fpn")[0].apply(e, ctx, sigma_e=5.0, seed=1)
    assert np.allclose(col - col[0], 0) and col[0].std() > 1
    row = resolve("row_fpn")[0].apply(e, ctx, sigma_e=5.0, seed=1)
    assert np.allclose(row - row[:, :1], 0)
    again = resolve("row_fpn")[0].apply(e, ctx, sigma_e=5.0, seed=1)
    assert np.array_equal(row, again)


def test_contamination_adds_a_wide_uneven_veil():
    ctx = EffectContext(width=64, height=48)
    img = np.zeros((48, 64, 3))
    img[24, 32] = 100.0
    eff, p = resolve("contamination", {"amount": 0.1, "radius_px": 10})
    veil = eff.apply(img, ctx, **p) - img
    assert veil[24, 45, 1] > 0 and veil[24, 45, 1] < veil[24, 36, 1]
    assert veil.sum() == pytest.approx(100.0 * 3 * 0.1, rel=0.6)


@pytest.mark.parametrize("radius", [0.0, 0.01])
def test_defocus_kernel_of_a_vanishing_disk_is_a_delta(radius):
    """A radius the fit may try at its lower bound: finite, all light in the centre pixel."""
    k = pillbox_kernel(radius)
    assert np.isfinite(k).all()
    assert k.sum() == pytest.approx(1.0) and k[k.shape[0] // 2, k.shape[1] // 2] == pytest.approx(1.0)
