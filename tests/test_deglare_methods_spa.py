"""spa (saturated-pixel-aware deconvolution): recovery of clipped sources from their stray light.

Captures are built as ``min(X conv g, s)`` with an independent direct (scipy) convolution of the
sampled kernel, so the method is checked against the forward model, not against itself.
"""

import numpy as np
import pytest
from scipy import ndimage
from scipy.signal import fftconvolve

from deglare.methods.spa import _cell_argmin, spa, spa_estimate
from deglare.methods.wiener import wiener
from simgen.camera.gsf import ParametricGSF
from simgen.errors import InputError

GSF = ParametricGSF.exp(0.92, 1e-3, 0.5, 0.6)  # 21 % of the light in the glare tail
SAT = 50.0


def direct_capture(X, gsf):
    H, W, C = X.shape
    k = gsf.kernel(H, W)
    return np.stack([fftconvolve(X[:, :, c], k, mode="full")[H - 1:2 * H - 1, W - 1:2 * W - 1]
                     for c in range(C)], axis=-1)


def night_scene(seed=0, H=128, W=160, sources=((40, 50, 2, 3e4), (90, 120, 1, 2e5),
                                               (30, 130, 3, 8e3))):
    """Blocky scene radiance 0-4 with dark blocks (the dark channel prior holds) + disk sources."""
    rng = np.random.default_rng(seed)
    base = rng.uniform(0, 1, (H // 8, W // 8, 3))
    base[base < 0.35] = 0.0
    X = np.kron(base, np.ones((8, 8, 1))) * 4.0
    yy, xx = np.mgrid[:H, :W]
    truth = []
    for cy, cx, r, L in sources:
        m = (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r
        X[m] = L
        truth.append(((cy, cx), float(L * m.sum())))
    return X, truth


def match(sources, centre, channel):
    got = [s for s in sources if s.channel == channel and not s.merged
           and abs(s.centroid_yx[0] - centre[0]) < 10 and abs(s.centroid_yx[1] - centre[1]) < 10]
    assert len(got) == 1, got
    return got[0]


def log_rmse(est, X, where):
    e = np.log(np.maximum(est, 0.0) + 0.1) - np.log(X + 0.1)
    return float(np.sqrt(np.mean(e[where] ** 2)))


@pytest.fixture(scope="module")
def disks():
    X, truth = night_scene()
    Y = np.minimum(direct_capture(X, GSF), SAT)
    return X, truth, Y, spa_estimate(Y, GSF, saturation=SAT)


def test_recovers_each_sources_integrated_radiance(disks):
    X, truth, Y, res = disks
    assert (Y >= SAT).any(axis=2).sum() > 500  # halos are clipped far beyond the disks
    for c in range(3):
        for centre, R in truth:
            est = match(res.sources, centre, c).integrated
            assert est == pytest.approx(R, rel=0.10), (c, centre, est, R)


def test_beats_wiener_in_the_unsaturated_halo(disks):
    X, truth, Y, res = disks
    sat = (Y >= SAT).any(axis=2)
    halo = ndimage.binary_dilation(sat, iterations=30) & ~sat
    e_spa = log_rmse(res.output, X, halo)
    e_wie = log_rmse(wiener(Y, GSF), X, halo)
    assert e_spa < 0.3 * e_wie, (e_spa, e_wie)
    # and the clipped pixels are refilled with at least the clip level
    assert np.all(res.filled[Y >= SAT] >= SAT)


def test_no_saturated_pixel_equals_wiener():
    """Nothing clipped: spa is its step 5 alone, Wiener with the same noise weighting
    (``keep_noise``, default on in spa) and the plain filter without it; on this noise-free
    capture the weighting changes nothing (deglare.methods.noise_gain)."""
    X, _ = night_scene(sources=((40, 50, 2, 300.0),))
    Y = direct_capture(X, GSF)
    ref = wiener(Y, GSF)
    tol = 1e-6 * float(np.abs(ref).max())
    for level in (None, float(Y.max()) * 1.01):
        np.testing.assert_allclose(spa(Y, GSF, saturation=level), wiener(Y, GSF, keep_noise=True),
                                   rtol=0, atol=tol)
        np.testing.assert_allclose(spa(Y, GSF, saturation=level, keep_noise=False), ref, rtol=0,
                                   atol=tol)
    np.testing.assert_allclose(wiener(Y, GSF, keep_noise=True), ref, rtol=0,
                               atol=1e-4 * float(np.abs(ref).max()))


def test_noise_keeps_recovery_within_ten_percent():
    X, truth = night_scene(seed=4)
    Y = direct_capture(X, GSF)
    Y = np.minimum(Y + np.random.default_rng(2).normal(0.0, 0.3, Y.shape), SAT)
    res = spa_estimate(Y, GSF, saturation=SAT)
    for centre, R in truth:
        assert match(res.sources, centre, 1).integrated == pytest.approx(R, rel=0.10)


def test_extended_source_uses_inner_layers():
    """A uniform bright rectangle (a tunnel exit): not a point, not its whole clipped halo."""
    X, _ = night_scene(sources=())
    X[50:70, 60:100] = 3000.0
    Y = np.minimum(direct_capture(X, GSF), SAT)
    res = spa_estimate(Y, GSF, saturation=SAT)
    src = match(res.sources, (60, 80), 1)
    assert src.area_px > 1.5 * 800  # the clipped footprint is much larger than the source
    assert src.integrated == pytest.approx(3000.0 * 800, rel=0.10)
    assert src.radiance_core < 0.5 * src.integrated  # mostly layers, not the point core


def test_chromatic_clip_levels_and_components_merge():
    """Per-channel clip levels (white balance) and more components than max_components."""
    X, truth = night_scene()
    Y = direct_capture(X, GSF)
    levels = np.array([40.0, 50.0, 70.0])
    Yc = np.minimum(Y, levels)
    res = spa_estimate(Yc, GSF, saturation=levels, max_components=2)
    for c in range(3):
        own = [s for s in res.sources if s.channel == c and not s.merged]
        merged = [s for s in res.sources if s.channel == c and s.merged]
        assert len(own) == 1 and len(merged) == 1  # the largest alone, the other two share
        big = max(truth, key=lambda t: t[1])
        assert own[0].integrated == pytest.approx(big[1], rel=0.15)
        assert (Yc[:, :, c] >= levels[c]).sum() == res.info["channels"][c]["saturated_px"]


def test_dark_points_are_the_darkest_pixel_of_each_cell():
    v = np.full((6, 9), 5.0)
    v[1, 2], v[4, 4], v[0, 8], v[5, 6] = 1.0, 0.5, 2.0, 0.1
    v[3:, :3] = np.inf  # no candidate in this cell
    ys, xs = _cell_argmin(v, 3)
    got = {(int(y), int(x)) for y, x in zip(ys, xs)}
    assert (1, 2) in got and (4, 4) in got and (0, 8) in got and (5, 6) in got
    assert len(got) == 5  # 6 cells, one without candidates


def test_bad_input():
    img = np.ones((10, 40, 3))
    with pytest.raises(InputError, match="smaller than the 15x15"):
        spa(img, GSF, saturation=2.0)
    with pytest.raises(InputError, match="every pixel is saturated"):
        spa(np.full((32, 32, 3), 5.0), GSF, saturation=5.0)
    bad = np.ones((32, 32, 3))
    bad[3, 4, 0] = np.nan
    with pytest.raises(InputError, match="non-finite"):
        spa(bad, GSF, saturation=2.0)
    with pytest.raises(InputError, match="GSF"):
        spa(np.ones((32, 32, 3)), None, saturation=2.0)
    with pytest.raises(InputError, match="saturation"):
        spa(np.ones((32, 32, 3)), GSF, saturation=[1.0, 2.0])


def test_lsi_solver_matches_a_general_nlp_solver():
    """The LSI -> LDP -> NNLS step against SLSQP on small random problems."""
    from scipy import optimize

    from deglare.methods.spa import _lsi

    rng = np.random.default_rng(0)
    for _ in range(5):
        E = rng.normal(size=(12, 4))
        f = rng.normal(size=12)
        c = rng.normal(size=4)
        G = rng.normal(size=(8, 4))
        h = rng.uniform(0.1, 1.0, 8)  # x = 0 is feasible
        x = _lsi(E, f, c, G, h)
        ref = optimize.minimize(
            lambda z, E=E, f=f, c=c: float(((E @ z - f) ** 2).sum() + c @ z), np.zeros(4),
            constraints=[{"type": "ineq", "fun": lambda z, G=G, h=h: h - G @ z}],
            method="SLSQP", options={"ftol": 1e-14, "maxiter": 500}).x
        np.testing.assert_allclose(x, ref, atol=1e-5)
        assert np.all(G @ x <= h + 1e-9)
    # infeasible constraints are reported, not papered over
    G = np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert _lsi(np.eye(2), np.zeros(2), np.zeros(2), G, np.array([-1.0, -1.0])) is None


@pytest.mark.slow
def test_lambda_limits_and_the_dark_channel_assumption(disks):
    """lam -> 0 (quantile -> 0: as much stray light as the constraints allow) and lam = 1e3
    (the median, least absolute deviations) bracket the default (quantile 0.25); a scene without
    dark pixels breaks the prior's assumption and the scene's own glare is then attributed to
    the sources (a larger overestimate)."""
    X, truth, Y, res = disks
    base = [match(res.sources, c, 1).integrated / R - 1 for c, R in truth]
    for lam in (1e-6, 1e3):
        r = spa_estimate(Y, GSF, saturation=SAT, lam=lam)
        errs = [match(r.sources, c, 1).integrated / R - 1 for c, R in truth]
        assert all(abs(e) < 0.10 for e in errs), (lam, errs)
    X2 = np.maximum(X, 1.0)  # no radiance below 1 anywhere
    r = spa_estimate(np.minimum(direct_capture(X2, GSF), SAT), GSF, saturation=SAT)
    bright = [match(r.sources, c, 1).integrated / R - 1 for c, R in truth]
    assert all(b > a for a, b in zip(base, bright)), (base, bright)


@pytest.mark.slow
def test_published_camera_gsf_through_the_camera_model():
    """A published two-term GSF (Sony a7R 50 mm, p1 = 0.065: most light in the tails) and the
    ideal camera model (min(k (L conv g), saturation_dn)); the scene's own stray light is
    removed before the sources are re-estimated."""
    from simgen.camera.model import Camera
    from simgen.camera.profile import load_profile

    cam = Camera(load_profile("sony_a7r_50mm"))
    X, truth = night_scene()
    H, W = X.shape[:2]
    gsf = cam.effective_gsf(H, W)
    cap = cam.expose(X, 10.0, ideal=True, tf="linear")
    k = np.asarray(cap.meta["dn_per_unit_radiance"])
    sat = np.full(3, float(cap.meta["saturation_dn"]))
    res = spa_estimate(cap.linear, gsf, saturation=sat)
    for centre, R in truth:
        assert match(res.sources, centre, 1).integrated == pytest.approx(R * k[1], rel=0.10)
    # Re-specified: this used to assert that the scene-glare step cuts the error at
    # exposure 1 by 40 %. That error was the overestimate of the old "maximise the explained
    # stray light" programme; the quantile fit has none to cut here. At exposure 1 the first
    # source barely clips (its radiance < 2 x the clip-level content of its 13-px footprint):
    # it cannot be told from a clipped surface, is classed as one and held at |F| s / g(0),
    # which for a barely clipping source is within a factor 2 below its truth by construction.
    cap1 = cam.expose(X, 1.0, ideal=True, tf="linear")
    k1 = np.asarray(cap1.meta["dn_per_unit_radiance"])[1]
    with_sg = spa_estimate(cap1.linear, gsf, saturation=sat)
    without = spa_estimate(cap1.linear, gsf, saturation=sat, scene_glare=False)
    centre, R = truth[0]
    for r in (with_sg, without):
        src = match(r.sources, centre, 1)
        assert not src.is_source
        assert src.integrated == pytest.approx(src.clip_content)
        assert 0.5 * R * k1 <= src.integrated <= R * k1
    # the other source there is far above its clip content: a source, within 10 %
    centre, R = truth[1]
    src = match(with_sg.sources, centre, 1)
    assert src.is_source and src.integrated == pytest.approx(R * k1, rel=0.10)


def test_scene_glare_point_sums_match_the_fft_convolution():
    """The block/exact direct sums used for the scene's own glare vs simgen.camera.convolve."""
    from deglare.methods.spa import _image_glare_at, _Kernel
    from simgen.camera.convolve import convolve

    rng = np.random.default_rng(0)
    H, W = 100, 130
    img = np.kron(rng.uniform(0, 1, (H // 5, W // 5)), np.ones((5, 5))) * 4
    ref = convolve(img, GSF) - GSF.sample(np.zeros(1), np.zeros(1))[0] * img
    py, px = rng.integers(0, H, 300), rng.integers(0, W, 300)
    got = _image_glare_at(img, py, px, _Kernel(GSF, 0, 1.0, H, W))
    np.testing.assert_allclose(got, ref[py, px], rtol=0.04)


def test_mostly_clipped_frame_falls_back_to_wiener_on_the_clipped_capture():
    """More than max_saturated_fraction clipped: no source estimate, Wiener on the capture."""
    import numpy as np

    from deglare.methods.spa import spa_estimate
    from deglare.methods.wiener import wiener_deconvolve
    from simgen.camera.convolve import convolve
    from simgen.camera.gsf import ParametricGSF

    g = ParametricGSF.exp(0.9, 2e-3, 1.0, 0.5)
    rng = np.random.default_rng(1)
    x = rng.uniform(0.5, 1.0, (48, 64, 1))
    x[:, :40] = 50.0  # the left 5/8 of the frame far above the clip level (73 % clip)
    y = np.minimum(convolve(x, g), 2.0)
    res = spa_estimate(y, g, saturation=2.0)
    assert "Wiener on the clipped capture" in res.info["note"]
    assert res.sources == []
    w = np.asarray(wiener_deconvolve(y, g, 1e-4, 0)).reshape(res.output.shape)
    plain = spa_estimate(y, g, saturation=2.0, keep_noise=False)
    np.testing.assert_allclose(plain.output, w, rtol=1e-5, atol=1e-6)
    # with the noise weighting (the default): the capture plus the weighted correction
    from deglare.methods.noise_gain import keep_noise

    np.testing.assert_allclose(res.output, keep_noise(y, w), rtol=1e-5, atol=1e-6)
    # below the threshold the estimate runs
    x2 = rng.uniform(0.5, 1.0, (48, 64, 1))
    x2[20:24, 30:34] = 300.0  # a source: 2 % of the frame clips
    y2 = np.minimum(convolve(x2, g), 2.0)
    assert spa_estimate(y2, g, saturation=2.0).sources


def test_guard_threshold_is_the_measured_gap_between_8_and_19_percent_clipped():
    """The guard criterion (package docstring: no measured capture clips between 8.1 and 19.2 %,
    every one from 19.2 % on is worse with the estimate): about 20 % of the frame clipped falls
    back to Wiener on the clipped capture, about 10 % is estimated."""
    from deglare.methods.spa.estimate import spa_estimate as est
    from simgen.camera.convolve import convolve

    g = ParametricGSF.exp(0.9, 2e-3, 1.0, 0.5)
    rng = np.random.default_rng(2)
    for share, falls_back in ((0.17, True), (0.10, False)):
        x = rng.uniform(0.2, 0.6, (60, 80, 1))
        cols = int(round(share * 80))
        x[:, :cols] = 50.0  # a bright band over `share` of the frame, far above the clip level
        y = np.minimum(convolve(x, g), 2.0)
        frac = float((y >= 2.0).mean())  # the band's glare clips a few columns more
        assert (0.19 < frac < 0.25) if falls_back else (0.09 < frac < 0.15), frac
        res = est(y, g, saturation=2.0)
        assert ("Wiener on the clipped capture" in res.info.get("note", "")) == falls_back
        assert bool(res.sources) != falls_back
