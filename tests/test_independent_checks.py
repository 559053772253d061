"""Checks against values computed here, independently of the code under test: PSNR with a data
range other than 1, Wiener deconvolution by an asymmetric kernel, GSF resampling to finer
(``s < 1``) and coarser (``s > 1``) grids, and the gap diagnosis's shrink and ranking.

Each case is one where the project's own formulas could be wrong without any symmetric or
unit-range example noticing (``range`` vs ``range^2`` agree at 1, ``G`` vs ``conj(G)`` agree for a
centred symmetric kernel, ``s`` vs ``s^2`` agree at ``s = 1``).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.fft as sfft
from scipy import integrate
from scipy.signal import fftconvolve

from deglare.methods.common import wiener_deconvolve
from deglare.methods.wiener import wiener
from deglare.metrics.image import psnr_encoded
from simgen.camera.gsf import KernelGSF, ParametricGSF, RadialTableGSF, load_gsf

# -- PSNR -------------------------------------------------------------------------------------


@pytest.mark.parametrize("data_range", [255.0, 65535.0, 0.5, 4.0])
def test_psnr_uses_the_square_of_the_data_range(data_range):
    rng = np.random.default_rng(7)
    ref = rng.uniform(0, data_range, (9, 11, 3))
    test = ref + rng.normal(0, 0.01 * data_range, ref.shape)
    mse = sum((float(t) - float(r)) ** 2 for t, r in zip(test.ravel(), ref.ravel())) / ref.size
    expect = 10.0 * math.log10(data_range ** 2 / mse)
    assert psnr_encoded(test, ref, data_range=data_range) == pytest.approx(expect, rel=1e-12)


def test_psnr_8bit_constant_offset_by_hand():
    # codes 0..255, every code off by 5: MSE = 25, PSNR = 20 log10(255 / 5) = 34.15 dB
    ref = np.arange(256, dtype=np.float64).reshape(16, 16)
    got = psnr_encoded(ref + 5.0, ref, data_range=255.0)
    assert got == pytest.approx(20.0 * math.log10(51.0), abs=1e-12)
    assert got == pytest.approx(34.151, abs=1e-3)


# -- Wiener deconvolution by an asymmetric kernel ---------------------------------------------

def asymmetric_kernel() -> np.ndarray:
    """A 9 x 11 kernel: a 7/8 centre and an off-centre blob (2 rows down, 3 columns left) plus a
    weak streak to the right: no symmetry at all, so its spectrum is complex. Dyadic values: exact
    in the float32 a kernel file is read as."""
    k = np.zeros((9, 11))
    cy, cx = 4, 5
    k[cy, cx] = 0.875
    k[cy + 2, cx - 3] = 2.0 ** -4
    k[cy + 1, cx - 3] = k[cy + 2, cx - 2] = 2.0 ** -6
    k[cy, cx + 1:cx + 5] = [2.0 ** -7, 2.0 ** -8, 2.0 ** -9, 2.0 ** -10]
    return k


def direct_capture(X, karr):
    """``Y(i) = sum_d k(d) X(i - d)`` over the H x W frame (zero outside), by scipy; the kernel
    array's centre element is offset 0."""
    H, W, C = X.shape
    cy, cx = karr.shape[0] // 2, karr.shape[1] // 2
    return np.stack([fftconvolve(X[:, :, c], karr, mode="full")[cy:cy + H, cx:cx + W]
                     for c in range(C)], axis=-1)


def wiener_by_hand(Y, karr, nsr):
    """``conj(G) Y / (|G|^2 + nsr)`` on a zero-padded grid of at least (2H-1) x (2W-1), with the
    kernel laid out circularly (offset d at index d mod P), numpy's complex FFT."""
    H, W, C = Y.shape
    P, Q = sfft.next_fast_len(2 * H - 1, real=True), sfft.next_fast_len(2 * W - 1, real=True)
    kc = np.zeros((P, Q))
    cy, cx = karr.shape[0] // 2, karr.shape[1] // 2
    for a in range(karr.shape[0]):
        for b in range(karr.shape[1]):
            kc[(a - cy) % P, (b - cx) % Q] += karr[a, b]
    G = np.fft.fft2(kc)
    out = np.empty_like(Y)
    for c in range(C):
        Yp = np.zeros((P, Q))
        Yp[:H, :W] = Y[:, :, c]
        Xf = np.conj(G) * np.fft.fft2(Yp) / (np.abs(G) ** 2 + nsr)
        out[:, :, c] = np.fft.ifft2(Xf).real[:H, :W]
    return out


@pytest.fixture(scope="module")
def kernel_gsf(tmp_path_factory):
    """The asymmetric kernel given as a GSF file (``model = "kernel"``, an NPY next to it)."""
    d = tmp_path_factory.mktemp("kernel_gsf")
    np.save(d / "k.npy", asymmetric_kernel())
    (d / "g.toml").write_text('[gsf]\nmodel = "kernel"\nfile = "k.npy"\n')
    gsf = load_gsf(d / "g.toml")
    assert isinstance(gsf, KernelGSF)
    return gsf


def test_kernel_gsf_samples_the_off_centre_blob_where_it_is(kernel_gsf):
    assert kernel_gsf.sample(np.array(2), np.array(-3)) == 2.0 ** -4
    assert kernel_gsf.sample(np.array(-2), np.array(3)) == 0.0
    assert kernel_gsf.sample(np.array(0), np.array(4)) == 2.0 ** -10


@pytest.mark.parametrize("nsr", [1e-4, 0.05])
def test_wiener_asymmetric_kernel_matches_a_direct_computation(kernel_gsf, nsr):
    rng = np.random.default_rng(11)
    X = rng.uniform(0.0, 5.0, (20, 27, 3))
    X[6, 9] = 400.0
    Y = direct_capture(X, asymmetric_kernel())
    got = wiener_deconvolve(Y, kernel_gsf, nsr)
    ref = wiener_by_hand(Y, asymmetric_kernel(), nsr)
    np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_wiener_asymmetric_kernel_recovers_the_latent_image(kernel_gsf):
    """No glare leaves the frame (a dark border wider than the kernel's reach), so one Wiener
    filtering with a vanishing nsr inverts the capture exactly (no refinement to hide a wrong
    filter)."""
    rng = np.random.default_rng(12)
    X = np.zeros((30, 36, 3))
    X[6:-6, 6:-6] = rng.uniform(0.0, 5.0, (18, 24, 3))
    X[14, 24] = 800.0  # a source whose blob and streak are displaced, not mirrored
    Y = direct_capture(X, asymmetric_kernel())
    assert np.abs(Y - X).max() > 10.0  # the glare is there to be removed
    got = wiener(Y, kernel_gsf, nsr=1e-14)
    np.testing.assert_allclose(got, X, atol=1e-4)
    # the blob's image 2 rows down, 3 left of the source is gone
    assert abs(float(got[16, 21, 0]) - X[16, 21, 0]) < 1e-4


# -- GSF resampling: s^2 g(s r) for s < 1 and s > 1 -------------------------------------------

B, A, C = 0.01, 0.3, 0.7  # g_c(r) = B exp(-A r^C)


def g_c(r):
    return B * math.exp(-A * r ** C)


@pytest.mark.parametrize("s", [0.25, 0.5, 0.8])
def test_finer_grid_off_centre_is_s_squared_times_g_at_s_r(s):
    ref_w = 100.0
    W = int(round(ref_w / s))
    gsf = ParametricGSF.exp(0.9, B, A, C, reference_width_px=ref_w)
    assert gsf.pixel_scale(W) == pytest.approx(s)
    for dy, dx in [(0, 1), (3, -4), (-7, 2), (12, 0), (-20, -15)]:
        r = math.hypot(dy, dx)
        got = float(gsf.sample(np.array(dy), np.array(dx), 0, gsf.pixel_scale(W)))
        assert got == pytest.approx(s * s * g_c(s * r), rel=1e-12), (s, dy, dx)


@pytest.mark.parametrize("s", [0.25, 0.5, 0.8])
def test_finer_grid_centre_is_p1_plus_the_integral_over_the_pixel(s):
    """Centre pixel of side s (reference pixels): p1 + the integral of g_c over
    [-s/2, s/2]^2 (= s^2 times its mean), by adaptive quadrature."""
    gsf = ParametricGSF.exp(0.9, B, A, C, reference_width_px=100.0)
    integral, _ = integrate.dblquad(lambda y, x: g_c(math.hypot(x, y)), -s / 2, s / 2,
                                    -s / 2, s / 2, epsabs=1e-14, epsrel=1e-10)
    got = float(gsf.sample(np.array(0), np.array(0), 0, s))
    assert got - 0.9 == pytest.approx(integral, rel=1e-3)
    assert 0.85 * s * s * B < got - 0.9 < s * s * B  # ~ area times the peak


@pytest.mark.parametrize("s", [0.25, 0.5])
def test_finer_grid_kernel_sum_is_the_analytic_integral(s):
    """A fine grid (s < 1) sums ``s^2 g(s r)`` = a Riemann sum of the 2-D integral: p1 + 2 pi b / a^2
    for b exp(-a r) (done by hand, not by the code's own integral)."""
    b, a = 0.02, 0.5
    reach = 45.0  # reference pixels: exp(-a * 45) ~ 2e-10
    H = W = int(math.ceil(reach / s)) + 1
    gsf = ParametricGSF.exp(0.9, b, a, 1.0, reference_width_px=W * s)
    assert gsf.pixel_scale(W) == pytest.approx(s)
    total = gsf.kernel(H, W).sum()
    assert total == pytest.approx(0.9 + 2 * math.pi * b / a ** 2, rel=1e-2)


@pytest.mark.parametrize("s", [2.0, 3.0, 4.0])
def test_coarser_grid_far_out_and_binned_centre(s):
    """s > 1: beyond the binned core ``s^2 g_c(s r)``; inside it each coarse pixel sums the
    reference-grid samples weighted by the overlap of their unit cells with the pixel."""
    gsf = ParametricGSF.exp(0.9, B, A, C, reference_width_px=100.0 * s)
    n_core = math.ceil(24.0 / s)  # the core binned from the reference grid (24 reference px)
    for dy, dx in [(0, n_core + 1), (n_core + 3, -2), (-(n_core + 5), n_core + 5)]:
        got = float(gsf.sample(np.array(dy), np.array(dx), 0, s))
        assert got == pytest.approx(s * s * g_c(s * math.hypot(dy, dx)), rel=1e-12), (s, dy, dx)

    def weights(i):
        """Overlap of reference cells [d - 1/2, d + 1/2) with the coarse [(i - 1/2) s, (i + 1/2) s)."""
        lo, hi = (i - 0.5) * s, (i + 0.5) * s
        out = {}
        for d in range(math.floor(lo) - 1, math.ceil(hi) + 2):
            w = min(hi, d + 0.5) - max(lo, d - 0.5)
            if w > 0:
                out[d] = w
        return out

    for iy, ix in [(0, 0), (0, 1), (2, -1), (-3, 3)]:
        expect = sum(wy * wx * g_c(math.hypot(y, x))
                     for y, wy in weights(iy).items() for x, wx in weights(ix).items())
        expect += 0.9 if (iy, ix) == (0, 0) else 0.0
        got = float(gsf.sample(np.array(iy), np.array(ix), 0, s))
        assert got == pytest.approx(expect, rel=1e-12), (s, iy, ix)


def test_coarser_grid_kernel_sum_is_the_analytic_integral():
    b, a, s = 0.02, 0.25, 3.0
    H = W = 40  # 120 reference pixels: exp(-0.25 * 117) ~ 2e-13
    gsf = ParametricGSF.exp(0.9, b, a, 1.0, reference_width_px=W * s)
    assert gsf.kernel(H, W).sum() == pytest.approx(0.9 + 2 * math.pi * b / a ** 2, rel=1e-3)


RT_R = (0.0, 2.0, 6.0)
RT_G = (1.0, 0.1, 0.001)


def radial_by_hand(r):
    """Log-linear interpolation of the table, zero beyond its last radius."""
    if r > RT_R[-1]:
        return 0.0
    for r0, r1, g0, g1 in zip(RT_R, RT_R[1:], RT_G, RT_G[1:]):
        if r0 <= r <= r1:
            t = (r - r0) / (r1 - r0)
            return math.exp(math.log(g0) + t * (math.log(g1) - math.log(g0)))
    raise AssertionError(r)


@pytest.mark.parametrize("s", [0.5, 0.75, 2.0, 2.5])
def test_radial_table_resampled_off_centre_is_s_squared_times_g_at_s_r(s):
    gsf = RadialTableGSF(RT_R, (RT_G,), reference_width_px=100.0)
    for dy, dx in [(0, 1), (1, 1), (-2, 1), (0, 3), (4, -3)]:
        r = math.hypot(dy, dx)
        got = float(gsf.sample(np.array(dy), np.array(dx), 0, s))
        assert got == pytest.approx(s * s * radial_by_hand(s * r), rel=1e-12, abs=1e-300), \
            (s, dy, dx)
    # the centre value (delta included) is the table's g(0), at every scale
    assert float(gsf.sample(np.array(0), np.array(0), 0, s)) == 1.0


# -- gap diagnosis: shrink and ranking ---------------------------------------------------------

GAP_W, GAP_H, GAP_T = 128, 80, 30.0


@pytest.fixture(scope="module")
def vignetted():
    """A "real" capture with vignetting (strength 1.5) and a simulator without it."""
    from simgen.camera.model import Camera
    from simgen.camera.profile import load_profile
    from simgen.gap.diagnose import GapProblem
    from simgen.render.analytic import night_scene

    prof = load_profile("ids_ui3860cp")
    rad = night_scene(GAP_W, GAP_H, seed=3)
    real = Camera(prof, effects=[("vignetting", {"strength": 1.5})]).expose(
        rad, GAP_T, seed=1, white_balance="none").linear
    return prof, rad, real, GapProblem(rad, real, Camera(prof, effects=[]), GAP_T)


def gap_by_hand(real, sim, mask):
    """rms of log(real) - log(sim) over the valid samples."""
    d = np.log(real[mask].astype(np.float64)) - np.log(sim[mask].astype(np.float64))
    return float(np.sqrt(np.mean(d * d)))


def test_gap_shrink_is_one_minus_the_gap_ratio_and_low_for_a_non_explanation(vignetted):
    from simgen.camera.model import Camera

    prof, rad, real, prob = vignetted
    rep = prob.diagnose(["defocus", "vignetting"])  # the explanation listed last
    g0 = gap_by_hand(real, prob.base_sim, prob.mask)
    assert rep["gap_before"] == pytest.approx(g0, rel=1e-12)
    by_name = {c["effect"]: c for c in rep["candidates"]}
    for name, c in by_name.items():
        cam = Camera(prof, effects=[(name, c["params"])])
        after = gap_by_hand(real, cam.mean_linear(cam.optical_image(rad), GAP_T), prob.mask)
        assert c["gap_after"] == pytest.approx(after, rel=1e-9), name
        assert c["shrink"] == pytest.approx(1.0 - after / g0, rel=1e-9, abs=1e-12), name
    # defocus does not explain a vignetting gap: the gap hardly shrinks
    assert by_name["defocus"]["shrink"] < 0.1
    assert by_name["defocus"]["explained"] < 0.1
    # vignetting does, and is ranked first although listed last
    assert by_name["vignetting"]["shrink"] > 0.6
    assert [c["effect"] for c in rep["candidates"]] == ["vignetting", "defocus"]
    assert rep["best"]["effect"] == "vignetting"


def test_gap_ranking_sorts_unsorted_candidates_and_reports_shrink(vignetted, monkeypatch):
    """Fits stubbed with known remaining gaps, given in an order that is not the ranking: the
    report must rank them by the gap that remains, with shrink and explained share by hand."""
    prof, rad, real, prob = vignetted
    g0 = gap_by_hand(real, prob.base_sim, prob.mask)
    floor = prob.noise_floor()
    ratios = {"ghosts": 0.9, "starburst": 0.25, "vignetting": 0.6, "extra_glare": 1.0,
              "defocus": 0.95}

    def fake_fit(name, sweeps=None, grid=None, **kw):  # base=, start= (combination steps)
        return {"effect": name, "params": {}, "gap_after": ratios[name] * g0,
                "camera": prob.camera}

    monkeypatch.setattr(prob, "fit_effect", fake_fit)
    rep = prob.diagnose(list(ratios))
    assert [c["effect"] for c in rep["candidates"]] == ["starburst", "vignetting", "ghosts",
                                                        "defocus", "extra_glare"]
    assert rep["best"]["effect"] == "starburst"
    for c in rep["candidates"]:
        q = ratios[c["effect"]]
        assert c["shrink"] == pytest.approx(1.0 - q, abs=1e-12), c["effect"]
        assert c["explained"] == pytest.approx((g0 ** 2 - (q * g0) ** 2) / (g0 ** 2 - floor ** 2),
                                               rel=1e-12), c["effect"]
    assert rep["candidates"][-1]["shrink"] == pytest.approx(0.0, abs=1e-12)
