"""GSF models: the discrete sampling convention, analytic integrals, resampling, file format."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simgen.camera.gsf import ExpTerm, ParametricGSF, RadialTableGSF, gsf_from_table, load_gsf, save_gsf
from simgen.errors import ProfileError


def test_discrete_convention_centre_and_offsets():
    """g(0) = p1 + sum_k b_k; elsewhere g = sum_k b_k exp(-a_k r^c_k), r = hypot(dx, dy)."""
    t1, t2 = ExpTerm(1.60387, 0.941155, 0.999069), ExpTerm(0.0133445, 7.27489, 0.0781611)
    gsf = ParametricGSF.exp_sum(0.25, [t1, t2])
    H, W = 6, 9
    k = gsf.kernel(H, W)
    assert k.shape == (2 * H - 1, 2 * W - 1) and k.dtype == np.float64
    assert k[H - 1, W - 1] == pytest.approx(0.25 + 1.60387 + 0.0133445, rel=1e-15)
    # offset (dy, dx) = (3, 4): r = 5
    g5 = 1.60387 * math.exp(-0.941155 * 5**0.999069) + 0.0133445 * math.exp(-7.27489 * 5**0.0781611)
    for dy, dx in [(3, 4), (-3, 4), (4, -3), (-4, -3)]:
        assert k[H - 1 + dy, W - 1 + dx] == pytest.approx(g5, rel=1e-13)
    assert gsf.radial([5.0])[0] == pytest.approx(g5, rel=1e-13)
    # the corner offset (H-1, W-1)
    r = math.hypot(H - 1, W - 1)
    assert k[0, 0] == pytest.approx(t1(r) + t2(r), rel=1e-13)
    # not normalised: the kernel sum is the transmission
    assert gsf.transmission(H, W) == pytest.approx(k.sum(), rel=1e-14)
    assert k.sum() > 1.0


def test_paper_exp_params():
    gsf = ParametricGSF.exp(0.92, 0.02, 4.0, 0.25)
    assert gsf.params == {"p1": 0.92, "p2": 0.02, "p3": 4.0, "p4": 0.25}
    k = gsf.kernel(3, 3)
    assert k[2, 2] == pytest.approx(0.94)
    assert k[2, 3] == pytest.approx(0.02 * math.exp(-4.0))
    assert k[1, 1] == pytest.approx(0.02 * math.exp(-4.0 * math.sqrt(2) ** 0.25))


@pytest.mark.parametrize("term,size", [(ExpTerm(1.0, 0.01, 2.0), 64),   # Gaussian, sigma 7 px
                                       (ExpTerm(0.5, 0.1, 1.0), 128),   # exponential
                                       (ExpTerm(2.0, 0.02, 1.5), 96)])
def test_sampled_sum_approaches_analytic_integral(term, size):
    """For a smooth term whose tail is negligible inside the kernel, sum over the integer grid
    ~ integral over the plane, 2 pi b Gamma(2/c) / (c a^(2/c))."""
    by_hand = 2 * math.pi * term.b * math.gamma(2 / term.c) / (term.c * term.a ** (2 / term.c))
    assert term.integral_2d() == pytest.approx(by_hand, rel=1e-14)
    gsf = ParametricGSF.exp_sum(0.0, [term])
    s = gsf.kernel(size, size).sum()
    assert s == pytest.approx(term.integral_2d(), rel=2e-3)
    assert gsf.integral() == pytest.approx(term.integral_2d())


def test_integral_known_cases():
    # Gaussian b exp(-a r^2): pi b / a
    assert ExpTerm(3.0, 0.5, 2.0).integral_2d() == pytest.approx(math.pi * 3.0 / 0.5)
    # exponential b exp(-a r): 2 pi b / a^2
    assert ExpTerm(1.0, 2.0, 1.0).integral_2d() == pytest.approx(2 * math.pi / 4.0)
    assert ExpTerm(0.0, 1.0, 1.0).integral_2d() == 0.0
    assert ParametricGSF.exp(0.7, 1.0, 2.0, 1.0).integral() == pytest.approx(0.7 + math.pi / 2)


def test_reference_width_resampling_conserves_total():
    """A GSF fitted at 4x the resolution, applied to a 4x smaller image: the kernel sum at the
    coarse scale matches the kernel sum at the fine (reference) scale; p1 (delta) is kept."""
    H, W, s = 24, 32, 4
    gsf = ParametricGSF.exp(0.9, 0.01, 0.3, 0.7, reference_width_px=W * s)
    fine = gsf.kernel(H * s, W * s)  # image_width = W*s: scale 1, the fit's own grid
    coarse = gsf.kernel(H, W)  # scale 4
    assert gsf.pixel_scale(W) == pytest.approx(4.0)
    # compare the light within the same physical radius (the coarse kernel reaches 4x less far
    # in coarse pixels, the same distance in sensor pixels)
    assert coarse.sum() == pytest.approx(fine.sum(), rel=5e-3)
    # far from the centre: the midpoint rule s^2 g(s r)
    assert coarse[H - 1, W - 1 + 10] == pytest.approx(s * s * 0.01 * math.exp(-0.3 * 40.0**0.7),
                                                      rel=1e-12)
    # near the centre: the reference-grid samples binned into the coarse pixel by the overlap
    # of their unit cells: coarse offset (0, 1) covers [-2, 2] x [2, 6] reference pixels
    wy = {-2: 0.5, -1: 1.0, 0: 1.0, 1: 1.0, 2: 0.5}
    wx = {2: 0.5, 3: 1.0, 4: 1.0, 5: 1.0, 6: 0.5}
    by_hand = sum(a * b * 0.01 * math.exp(-0.3 * math.hypot(y, x) ** 0.7)
                  for y, a in wy.items() for x, b in wx.items())
    assert coarse[H - 1, W] == pytest.approx(by_hand, rel=1e-12)
    # the centre: p1 plus the reference cells of [-2, 2]^2 (edge cells half, corners 1/4)
    by_hand = 0.9 + sum(a * b * 0.01 * math.exp(-0.3 * math.hypot(y, x) ** 0.7)
                        for y, a in wy.items() for x, b in wy.items())
    assert coarse[H - 1, W - 1] == pytest.approx(by_hand, rel=1e-12)
    # the delta part is not scaled
    assert coarse[H - 1, W - 1] > 0.9 and coarse[H - 1, W - 1] < 0.9 + s * s * 0.01


@pytest.mark.parametrize("scale", [8.0, 5.5, 2.0, 32.0])
def test_resampling_conserves_total_of_published_sub_pixel_peaks(scale):
    """The published Sony a7R + 50 mm fit has terms that fall by 1/e within one reference pixel
    (a1 = 0.96, c1 = 1) and a c2 = 0.046 term whose value at r = 0 is a sub-pixel spike: on the
    reference grid they put b1 + b2 in the centre pixel. A coarser image must keep that light:
    coarse kernel sum ~ reference-grid kernel sum over the same physical extent."""
    H, W = 16, 24
    ref_w = W * scale
    gsf = ParametricGSF.exp_sum(0.064660, [ExpTerm(0.102904, 0.956533, 0.999458),
                                           ExpTerm(0.0552167, 12.454, 0.0461258)], ref_w)
    coarse = gsf.kernel(H, W).sum()
    fine_h, fine_w = int(round(H * scale)), int(round(W * scale))
    fine = gsf.kernel(fine_h, fine_w, image_width=ref_w).sum()  # scale 1: the reference grid
    assert coarse == pytest.approx(fine, rel=3e-3)
    # the centre coarse pixel holds at least p1 + b1 + b2 (the reference-grid centre sample)
    assert gsf.kernel(H, W)[H - 1, W - 1] > 0.064660 + 0.102904 + 0.0552167


def test_chromatic_parameters():
    gsf = ParametricGSF.exp([0.9, 0.91, 0.92], 0.01, [0.5, 0.6, 0.7], 0.8)
    assert gsf.chromatic and gsf.n_channels == 3
    for c, (p1, p3) in enumerate([(0.9, 0.5), (0.91, 0.6), (0.92, 0.7)]):
        k = gsf.kernel(4, 4, channel=c)
        assert k[3, 3] == pytest.approx(p1 + 0.01)
        assert k[3, 5] == pytest.approx(0.01 * math.exp(-p3 * 2**0.8))
    assert not ParametricGSF.exp(0.9, 0.01, 0.5, 0.8).chromatic


def test_delta():
    d = ParametricGSF.delta()
    assert d.is_delta()
    k = d.kernel(5, 5)
    assert k[4, 4] == 1.0 and k.sum() == 1.0


def test_toml_roundtrip(tmp_path):
    for gsf in [ParametricGSF.exp(0.95, 1e-3, 0.5, 0.7),
                ParametricGSF.exp([0.9, 0.91, 0.92], 0.01, [0.5, 0.6, 0.7], 0.8, 24),
                ParametricGSF.exp_sum(1.0017, [ExpTerm(1.60387, 0.941155, 0.999069),
                                               ExpTerm(0.0133445, 7.27489, 0.0781611)], 48),
                RadialTableGSF((0.0, 1.0, 4.0), ((0.9, 0.01, 0.001),))]:
        path = save_gsf(tmp_path / "g.toml", gsf, {"gsf": "test"})
        back = load_gsf(path)
        assert back.model == gsf.model
        np.testing.assert_allclose(back.kernel(5, 6, channel=2 if gsf.chromatic else 0),
                                   gsf.kernel(5, 6, channel=2 if gsf.chromatic else 0), rtol=1e-15)


@pytest.mark.parametrize("table,field", [
    ({"model": "exp", "p1": 0.9, "p2": 0.01, "p3": -0.1, "p4": 0.5}, "p3"),
    ({"model": "exp", "p1": 0.9, "p2": 0.01, "p3": 0.1, "p4": 0.0}, "p4"),
    ({"model": "exp", "p1": 0.9, "p2": 0.01, "p3": 0.1, "p4": -1}, "p4"),
    ({"model": "exp", "p1": 0.9, "p2": -0.01, "p3": 0.1, "p4": 0.5}, "p2"),
    ({"model": "exp", "p1": 0.9, "p2": 0.01, "p4": 0.5}, "p3"),
    ({"model": "exp", "p1": 0.9, "p2": 0.01, "p3": "x", "p4": 0.5}, "p3"),
    ({"model": "exp", "p1": [0.9, 0.9], "p2": 0.01, "p3": 0.1, "p4": 0.5}, "p1"),
    ({"model": "exp-sum", "p1": 0.9, "terms": [{"b": 1, "a": 1, "c": 0}]}, "c"),
    ({"model": "exp-sum", "p1": 0.9}, "terms"),
    ({"model": "gauss"}, "model"),
    ({"p1": 1.0}, "model"),
    ({"model": "radial-table", "r": [0, 2, 1], "g": [1, 0.1, 0.01]}, "r"),
    ({"model": "radial-table", "r": [0, 1, 2], "g": [1, -0.1, 0.01]}, "g"),
    ({"model": "kernel", "file": "missing.npy"}, "file"),
])
def test_bad_tables_name_source_and_field(tmp_path, table, field):
    import tomli_w

    path = tmp_path / "bad.toml"
    path.write_text(tomli_w.dumps({"gsf": table}))
    with pytest.raises(ProfileError) as ei:
        load_gsf(path)
    msg = str(ei.value)
    assert str(path) in msg and f"'{field}'" in msg and "\n" not in msg


def test_bad_kernel_files(tmp_path):
    np.save(tmp_path / "even.npy", np.ones((4, 5)))
    with pytest.raises(ProfileError, match="odd"):
        gsf_from_table({"model": "kernel", "file": "even.npy"}, "t", tmp_path)
    np.save(tmp_path / "neg.npy", -np.ones((3, 3)))
    with pytest.raises(ProfileError, match=">= 0"):
        gsf_from_table({"model": "kernel", "file": "neg.npy"}, "t", tmp_path)
    (tmp_path / "junk.npy").write_bytes(b"not numpy")
    with pytest.raises(ProfileError, match="junk.npy"):
        gsf_from_table({"model": "kernel", "file": "junk.npy"}, "t", tmp_path)
