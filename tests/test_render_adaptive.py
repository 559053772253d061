"""Adaptive sampling of the light-group passes (simgen/render/adaptive.py): the tile noise
estimate and the budget split on independent data, the sample-list pass against Mitsuba's own
film render, and the merged render's region means against the spatial reference."""

import numpy as np
import pytest

from simgen.errors import InputError
from simgen.render import adaptive as AD
from simgen.render import regions as RG
from simgen.render.regions import interior
from simgen.render.renderer import render_description, select_variant
from simgen.render.scenes import build_scene

YW = np.array([0.2126, 0.7152, 0.0722])


def test_fraction_and_first_pass():
    """adaptive_spp is a fraction in [0, 1); the first pass is two half-passes of
    round(spp * (1 - f) / 2) spp, at least 1 each."""
    for bad in (1.0, -0.1, "x", None):
        with pytest.raises(InputError):
            AD.check_fraction(bad)
    assert AD.check_fraction(0.5) == 0.5
    assert AD.first_pass_spp(8, 0.5) == 2
    assert AD.first_pass_spp(48, 0.5) == 12
    assert AD.first_pass_spp(2, 0.9) == 1


def test_tile_noise_estimates_the_relative_variance_of_the_mean():
    """Two independent buffers of known per-pixel std sigma around a mean mu: the estimate is
    (sigma^2 / 2) / mu^2 per tile (the variance of the mean of the two, Rousselle et al. 2011)
    within its sampling error, and a tile twice as noisy is found 4x as variable."""
    rng = np.random.default_rng(3)
    H, W, T = 64, 96, AD.TILE
    mu = np.full((H, W), 2.0)
    sigma = np.full((H, W), 0.2)
    sigma[:T, :T] = 0.4
    a, b = (np.repeat((mu + sigma * rng.standard_normal((H, W)))[..., None], 3, -1)
            for _ in range(2))
    v = AD.tile_noise(a, b)
    assert v.shape == (H // T, W // T)
    expect = (0.2 ** 2 / 2) / (2.0 * (1 + AD.REL_FLOOR)) ** 2
    assert np.median(v) == pytest.approx(expect, rel=0.1)
    assert v[0, 0] / np.median(v) == pytest.approx(4.0, rel=0.25)


def test_allocation_keeps_the_budget_and_favours_the_noisier_tiles():
    """The extra samples never exceed the budget, use most of it, are non-decreasing in the
    measured noise (the noisiest tiles get the most), and equalise the tiles' variance after
    the pass where the cap does not bind; no budget or no noise: nothing."""
    rng = np.random.default_rng(5)
    v = rng.lognormal(0.0, 1.0, 200)
    px = np.full(200, 256.0)
    n1, spp = 4, 8
    budget = (spp - n1) * px.sum()
    x = AD.allocate(v, n1, budget, px, AD.MAX_EXTRA * spp)
    assert (x * px).sum() <= budget
    assert (x * px).sum() >= 0.9 * budget
    o = np.argsort(v)
    assert np.all(np.diff(x[o]) >= 0)
    assert x.max() <= AD.MAX_EXTRA * spp
    got = (x > 0) & (x < AD.MAX_EXTRA * spp)
    after = v[got] * n1 / (n1 + x[got])
    assert after.max() / after.min() < 1.5
    assert not AD.allocate(v, n1, 0.0, px, 64).any()
    assert not AD.allocate(np.zeros(200), n1, budget, px, 64).any()


def test_sample_list_pass_matches_mitsubas_film_render():
    """render_samples (the sensor's ray generation over a list of samples) against
    mi.render of the same scene, integrator and spp (Mitsuba's Cornell box, 48 x 48, 16 spp,
    independent sampler): the mean within 1 % and the median per-pixel squared difference to
    one film render the same as between two film renders (ratio 0.8-1.25; the median, since
    the mean square is dominated by a few caustic fireflies; measured 0.96-1.17): a pixel
    shift or a wrong ray weight would add the image's edges or a scale to it."""
    import mitsuba as mi

    v = select_variant()
    if v.startswith("scalar"):
        pytest.skip("adaptive sampling needs an llvm or cuda variant")
    mi.set_variant(v)
    import drjit as dr

    scene = mi.load_dict(mi.cornell_box())
    n, spp = 48, 16
    sensor = mi.load_dict({
        "type": "perspective", "fov": 39.3077,
        "to_world": mi.ScalarTransform4f().look_at(origin=[0, 0, 3.9], target=[0, 0, 0],
                                                   up=[0, 1, 0]),
        "film": {"type": "hdrfilm", "width": n, "height": n, "rfilter": {"type": "box"},
                 "pixel_format": "rgb"},
        "sampler": {"type": "independent", "sample_count": spp}})
    integ = mi.load_dict({"type": "path", "max_depth": 4})
    films = [np.asarray(mi.render(scene, sensor=sensor, integrator=integ, spp=spp,
                                  seed=dr.opaque(mi.UInt32, s)), np.float64)[..., :3] @ YW
             for s in (1, 2)]
    s, traced = AD.render_samples(mi, scene, sensor, integ, np.repeat(np.arange(n * n), spp),
                                  lambda j: dr.opaque(mi.UInt32, 7 + j), n, n)
    assert traced >= n * n * spp
    ours = (s / spp) @ YW
    assert ours.mean() == pytest.approx(films[0].mean(), rel=0.01)
    ratio = np.median((ours - films[0]) ** 2) / np.median((films[1] - films[0]) ** 2)
    assert 0.8 <= ratio <= 1.25, ratio


@pytest.mark.slow
def test_adaptive_render_means_match_the_spatial_reference():
    """Without the denoiser, adaptive_spp = 0.5 on the tunnel at 96 x 54, 16 spp: the merged
    render's region means (road, lower walls, right walkway) against the spatial
    reference (2 x 32 spp) within 3 combined standard errors (the reference's from its 2
    region means, the render's from its pixels' deviation from the reference's mean image)
    and within 1.5 % (the choice of tiles from the first pass could bias the merge, adaptive.py);
    the extra samples fill most of the budget and never exceed it, and the meta records it.
    Not the ceiling: without the denoiser its glare-group light at this size is heavy-tailed
    (the two 4-spp half-passes' ceiling means differed 3x, 21.1 against 6.6 cd/m^2), so one
    render's pixel spread does not give its SE."""
    v = select_variant()
    if v.startswith("scalar"):
        pytest.skip("adaptive sampling needs an llvm or cuda variant")
    desc = build_scene("tunnel", 0, 0)
    w, h, spp = 96, 54, 16
    fr = render_description(desc, w, h, spp, 3, 0, v, denoiser="none",
                            groups_to_render=("glare", "ambient"), adaptive_spp=0.5)
    meta = fr.meta["denoise"]["adaptive_spp"]
    assert meta["fraction"] == 0.5 and meta["first_pass_spp"] == 8
    for g in ("glare", "ambient"):
        assert 0.8 * (spp - 8) * w * h <= meta["extra_samples"][g] <= (spp - 8) * w * h
    ref = RG.spatial_reference(desc, w, h, 32, (101, 102), v)
    y = fr.glare_scene() @ YW
    ybar = ref["Y"].mean(axis=0)
    names = np.array(ref["names"] + ["<none>"])[ref["part_index"]]
    for part in ("road", "wall_l_lower", "wall_r_lower", "walkway_r"):
        m = interior(names == part)
        assert m.sum() > 100, part
        rm, se = RG.reference_stats(ref["Y"], m)
        se_r = np.std(y[m] - ybar[m], ddof=1) / np.sqrt(m.sum()) / rm
        comb = np.hypot(se, se_r)
        assert abs(y[m].mean() / rm - 1) <= min(3 * comb + 1e-4, 0.015), (part, comb)
