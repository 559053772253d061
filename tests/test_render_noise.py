"""Render noise with the renderer's defaults (OIDN denoiser, spatial light sampling,
multi-jittered samples) and the demo's light-group sample budget (the glare group at
datasets/demo.toml's ``group_spp_factor``): relative std between two independent renders (same layout, sampler
seeds 1 and 2) on every flat region of both demo scenes, and the mean against a reference
that can judge 1 %: K independent renders with the spatial light sampling and no denoiser
(unbiased: checked against Mitsuba's own path integrator below), whose standard error comes
from the spread of the K region means (``simgen.render.regions``: the rule). The sources
(directly seen emitters) keep their luminance. Also the parts of the spatial light sampling
(simgen/render/lights.py)."""

from pathlib import Path

import numpy as np
import pytest

from simgen.dataset.recipe import load_recipe
from simgen.render import denoise as DN
from simgen.render import lights as LS
from simgen.render import regions as RG
from simgen.render.regions import flat, interior
from simgen.render.renderer import render_description, select_variant
from simgen.render.scenes import build_scene

YW = np.array([0.2126, 0.7152, 0.0722])
W, H = 160, 90
SPP = 48  # the demo's samples per frame (400 x 225 x 8 spp = 160 x 90 x 50) at this size,
# rounded down to a count the multi-jittered sampler takes as it is (6 x 8)
# the demo's light-group sample budget (datasets/demo.toml's group_spp_factor: the glare
# group at a multiple of spp, chosen by the rule in README, "Render noise")
DEMO_SPP_FACTOR = load_recipe(Path(__file__).resolve().parent.parent / "datasets" / "demo.toml",
                              check_scenes=False).group_spp_factor
REF_SPP, REF_SEEDS = 64, tuple(range(101, 109))   # K = 8 independent reference renders
MIN_FLAT = 30   # every part with at least this many flat pixels at 160 x 90 is measured

# (scene, part): the verdicts measured at this size with the demo's group_spp_factor (README,
# "Render noise"); a known miss is an xfail(strict): it fails the suite the day the target is
# met, so that the list stays true (measured 2026-12-22; README "Render noise" has the numbers;
# the intervals: regions.noise_interval on the same renders, benchmarks/render_noise.py at
# this size with --glare-spp-factor)
KNOWN_MISS: dict = {}   # none since the glare group's direct and indirect light are denoised
# apart (DN.denoise_split): the night road's left treeline (61 flat px, albedo 0.03) was 3.51 %
# [95 % interval 2.27-5.10] at this size, 1.13 % [0.75-1.66] with it (README, "Render noise")
MEAN_NA = {("night_road", "hazard_car_windows"),   # reference SE 0.41 % (glossy)
           ("night_road", "treeline_l")}           # reference SE 0.71 %
PARTS = {"tunnel": ("bus01_body", "ceiling", "road", "walkway_l", "walkway_r", "wall_l_lower",
                    "wall_l_upper", "wall_r_lower", "wall_r_upper"),
         "night_road": ("hazard_car_windows", "road", "treeline_l", "treeline_r", "verge_r")}

_MEASURED = {}   # within one test run only: the renders of a scene are shared by its checks


def rel_noise(ya, yb, m):
    """std between two independent renders over their mean, on the pixels ``m``."""
    return np.sqrt(np.mean((ya[m] - yb[m]) ** 2) / 2) / (0.5 * (ya[m] + yb[m]).mean())


def _measure(scene):
    if scene in _MEASURED:
        return _MEASURED[scene]
    v = select_variant()
    desc = build_scene(scene, 0, 0)
    a, b = (render_description(desc, W, H, SPP, s, 0, v, denoiser="oidn",
                               group_spp_factor=DEMO_SPP_FACTOR) for s in (1, 2))
    ref = RG.spatial_reference(desc, W, H, REF_SPP, REF_SEEDS, v)
    names = np.array(ref["names"] + ["<none>"])[ref["part_index"]]
    Ya, Yb = (f.glare_scene() @ YW for f in (a, b))
    ybar = ref["Y"].mean(axis=0)
    rows = {}
    for p in sorted(set(ref["names"])):
        f = flat(names == p, ybar)
        if f.sum() < MIN_FLAT:
            continue
        rm, se = RG.reference_stats(ref["Y"], f)
        mean = 0.5 * (Ya[f] + Yb[f]).mean()
        rows[p] = {"noise": rel_noise(Ya, Yb, f), "mean": mean / rm - 1, "ref_se": se,
                   "mean_ok": RG.judge_mean(mean, rm, se)}
    _MEASURED[scene] = {"a": a, "b": b, "ref": ref, "names": names, "rows": rows}
    return _MEASURED[scene]


def _cases():
    for scene, parts in PARTS.items():
        for part in parts:
            for check in ("noise", "mean"):
                miss = KNOWN_MISS.get((scene, part, check))
                yield pytest.param(scene, part, check, id=f"{scene}-{part}-{check}",
                                   marks=[pytest.mark.xfail(strict=True, reason=miss)]
                                   if miss else [])


needs_oidn = pytest.mark.skipif(not DN.available(), reason="pyoidn not importable")


@pytest.mark.slow
@needs_oidn
@pytest.mark.parametrize("scene", list(PARTS))
def test_every_flat_region_is_measured(scene):
    """The parts with at least MIN_FLAT flat pixels are exactly the listed ones (none is left
    out of the rule silently), and the reference can judge the mean (SE <= 0.25 %) on every
    one of them but the listed few."""
    rows = _measure(scene)["rows"]
    assert sorted(rows) == sorted(PARTS[scene])
    na = {p for p, r in rows.items() if r["mean_ok"] is None}
    assert na == {p for s, p in MEAN_NA if s == scene}, {p: rows[p]["ref_se"] for p in na}


@pytest.mark.slow
@needs_oidn
@pytest.mark.parametrize(("scene", "part", "check"), list(_cases()))
def test_flat_region_noise_and_mean(scene, part, check):
    """The target on one flat region at the demo's samples per frame (160 x 90, 48 spp, the
    glare group at the demo's group_spp_factor): the
    relative noise between two renders <= 2 % (RG.MAX_NOISE), and the mean of the two within
    1 % of the reference where the reference's SE is at most 0.25 % (RG.judge_mean; n/a
    elsewhere: then the check is only that the SE is reported)."""
    r = _measure(scene)["rows"][part]
    if check == "noise":
        assert r["noise"] <= RG.MAX_NOISE, r
    elif r["mean_ok"] is None:
        assert (scene, part) in MEAN_NA and r["ref_se"] > RG.MAX_REF_SE, r
    else:
        assert r["mean_ok"], r


@pytest.mark.slow
@needs_oidn
def test_tunnel_defaults_and_sources_keep_their_luminance():
    """The tunnel renders with the defaults (OIDN, spatial light sampling, 4 light samples
    per vertex in the glare group, the label-aware illumination filter). The sources: the
    luminaires (small: all their pixels and a 1-px ring, so that the split of an edge pixel's
    light between the lamp and its neighbour, anti-aliasing noise, cancels) and the exit sky
    keep their luminance within 1 % of the reference (the mean of the two renders)."""
    from scipy.ndimage import binary_dilation

    d = _measure("tunnel")
    a, b, names = d["a"], d["b"], d["names"]
    assert a.meta["denoise"]["method"] == "oidn"
    assert a.meta["denoise"]["light_sampling"] == "spatial"
    assert a.meta["denoise"]["light_samples"] == {"glare": 4, "ambient": 4}
    assert a.meta["denoise"]["part_filter"] == DN.PART_FILTER
    # the glare group's direct and indirect light denoised apart (DN.denoise_split)
    assert a.meta["denoise"]["direct_split"] == {"glare": True, "ambient": False}
    # the demo's sample budget: the ambient group at SPP, the glare group at its factor (the
    # sampler may round the count up)
    assert a.meta["group_spp_factor"] == DEMO_SPP_FACTOR
    assert a.meta["group_spp"]["ambient"] == SPP
    assert a.meta["group_spp"]["glare"] >= round(SPP * DEMO_SPP_FACTOR.get("glare", 1.0))
    Ya, Yb = (f.glare_scene() @ YW for f in (a, b))
    Yr = d["ref"]["Y"].mean(axis=0)
    lamps = binary_dilation(np.char.startswith(names.astype(str), "tunnel_lamp_")
                            & ~np.char.startswith(names.astype(str), "tunnel_lamp_housing"),
                            np.ones((3, 3), bool))
    sky = interior(names == "exit_portal_sky")
    for m in (lamps, sky):
        assert m.sum() >= 2
        assert 0.5 * (Ya[m] + Yb[m]).sum() == pytest.approx(Yr[m].sum(), rel=0.01)


@pytest.mark.slow
@needs_oidn
def test_night_road_whole_road_interior():
    """The night road's whole road interior, the light pools' boundaries included: noise
    <= 3 %, mean within 1 % of the reference."""
    d = _measure("night_road")
    Ya, Yb = (f.glare_scene() @ YW for f in (d["a"], d["b"]))
    m = interior(d["names"] == "road")
    rm, se = RG.reference_stats(d["ref"]["Y"], m)
    assert se <= RG.MAX_REF_SE
    assert rel_noise(Ya, Yb, m) <= 0.03
    assert 0.5 * (Ya[m] + Yb[m]).mean() == pytest.approx(rm, rel=RG.MEAN_TOL)


@pytest.mark.slow
def test_spatial_light_sampling_is_unbiased_and_less_noisy_without_denoiser():
    """Without the denoiser: the spatial emitter choice (lights.py) against Mitsuba's own path
    integrator with its global choice and independent sampler, same samples: per-part means
    within 1.5 % of a 256-spp render of the latter (both are unbiased; measured -0.6 to
    +0.3 % with the default light samples, -0.5 to +0.2 % with one) and the per-pixel noise
    at most half (measured 0.03-0.04 against 0.36-0.67 on the road and lower walls, 96x54,
    16 spp). Several light samples per vertex (the default, 4 in the glare group) against
    one: the same means (the MIS weights count them) and less noise (measured 0.033-0.044
    against 0.056-0.072: at most 0.8 of it)."""
    v = select_variant()
    desc = build_scene("tunnel", 0, 0)
    kw = dict(denoiser="none", groups_to_render=("glare", "ambient"))
    sp = [render_description(desc, 96, 54, 16, s, 0, v, light_sampling="spatial", **kw)
          for s in (1, 2)]
    one = [render_description(desc, 96, 54, 16, s, 0, v, light_sampling="spatial",
                              light_samples=1, **kw) for s in (1, 2)]
    gl = [render_description(desc, 96, 54, 16, s, 0, v, light_sampling="global", **kw)
          for s in (1, 2)]
    hi = render_description(desc, 96, 54, 256, 5, 0, v, light_sampling="global", **kw)
    assert sp[0].meta["denoise"]["light_samples"]["glare"] == LS.LIGHT_SAMPLES["glare"] > 1
    assert one[0].meta["denoise"]["light_samples"] == {"glare": 1, "ambient": 1}
    names = np.array(hi.part_names + ["<none>"])[hi.part_index]
    Ys, Y1, Yg, Yh = ([f.glare_scene() @ YW for f in fr] for fr in (sp, one, gl, [hi]))
    for part in ("road", "wall_r_lower", "wall_l_lower"):
        m = interior(names == part)
        assert m.sum() > 100
        assert rel_noise(*Ys, m) < 0.5 * rel_noise(*Yg, m), part
        assert rel_noise(*Ys, m) < 0.8 * rel_noise(*Y1, m), part
        for Y in (Ys, Y1):
            assert 0.5 * (Y[0][m] + Y[1][m]).mean() == pytest.approx(Yh[0][m].mean(), rel=0.015)


@pytest.mark.slow
def test_spatial_reference_mean_matches_mitsubas_path_on_the_night_road():
    """The reference's independent check where the light is headlamp beams and street lamps:
    regions.spatial_reference (2 x 16 spp, no denoiser) against Mitsuba's own path integrator
    (global emitter choice, independent sampler, 256 spp) at 96x54 on the road and right verge
    interiors. Both are unbiased, so they agree within 3 combined standard errors (the
    reference's from its 2 region means, path's from its independent pixels' deviation from
    the reference's mean image) and within 1.5 %; the combined SE is <= 0.6 %, so the check
    can fail (measured +0.20 / +0.15 %, combined SE 0.40 / 0.46 %)."""
    v = select_variant()
    desc = build_scene("night_road", 0, 0)
    ref = RG.spatial_reference(desc, 96, 54, 16, (1, 2), v)
    hi = render_description(desc, 96, 54, 256, 5, 0, v, denoiser="none", light_sampling="global",
                            groups_to_render=("glare", "ambient"))
    yh = hi.glare_scene() @ YW
    ybar = ref["Y"].mean(axis=0)
    names = np.array(ref["names"] + ["<none>"])[ref["part_index"]]
    for part in ("road", "verge_r"):
        m = interior(names == part)
        assert m.sum() > 300, part
        rm, se = RG.reference_stats(ref["Y"], m)
        se_path = np.std(yh[m] - ybar[m], ddof=1) / np.sqrt(m.sum()) / rm
        comb = np.hypot(se, se_path)
        assert comb <= 0.006, (part, se, se_path)
        assert abs(rm / yh[m].mean() - 1) <= min(3 * comb, 0.015), (part, rm / yh[m].mean())


def test_light_samples_must_be_positive():
    """The integrator refuses fewer than one next-event estimate per vertex."""
    from simgen.errors import InputError

    with pytest.raises(InputError, match="light_samples"):
        LS.integrator(None, 3, False, 0)


@needs_oidn
def test_rare_indirect_samples_are_denoised_apart_from_the_direct_light():
    """Independent data (no renderer): a flat dim part (albedo 0.03) whose light is a smooth
    direct component (0.5 % per pixel at 195 spp) plus an indirect one of 10 % of the mean
    made of rare large samples (each 136x the mean: 0.14 per pixel at 195 spp, so a bump of
    0.7x the level where one lands), as on the night road's left treeline at 160x90 with the
    glare group at 195 spp (its indirect light from the street lamps' heads and the road in
    front of headlamps). Denoised in one pass (OIDN, then the part match) OIDN keeps a blob
    of each such sample; denoised apart (DN.denoise_split) the noise between two renders is
    at most 0.6 of that (measured 0.34 of it over three seeded pairs: 0.38-0.63 % against
    1.26-1.51 %), and the part keeps the noisy render's luminance sum. A part left to one pass
    (``one_pass``) comes out as from DN.denoise and the part match."""
    H, W, n, bump = 48, 64, 195, 0.7 * 195
    part = np.zeros((H, W), np.int32)
    alb = np.full((H, W, 3), 0.03, np.float32)
    nrm = np.zeros((H, W, 3), np.float32)
    nrm[..., 2] = 1.0
    one, split = [], []
    for trial in range(3):
        rng = np.random.default_rng(1000 + trial)
        pair_one, pair_split = [], []
        for _ in range(2):
            direct = 0.02 * (1 + 0.005 * rng.standard_normal((H, W)))
            indirect = 0.02 * rng.poisson(n * 0.1 / bump, (H, W)) * bump / n
            d = np.repeat(direct[..., None], 3, -1).astype(np.float32)
            t = (d + indirect[..., None]).astype(np.float32)
            pair_one.append(DN.match_part_means(t, DN.denoise(t, alb, nrm), part) @ YW)
            out = DN.denoise_split(t, d, alb, nrm, part)
            assert (out @ YW).sum() == pytest.approx((t @ YW).sum(), rel=1e-4)
            pair_split.append(out @ YW)
            # a part left to one pass (the renderer's glossy parts) is denoised as before
            np.testing.assert_array_equal(
                DN.denoise_split(t, d, alb, nrm, part, one_pass=np.array([True])),
                DN.match_part_means(t, DN.denoise(t, alb, nrm), part,
                                    outlier_parts=np.array([True])))
        one.append(rel_noise(*pair_one, np.ones((H, W), bool)))
        split.append(rel_noise(*pair_split, np.ones((H, W), bool)))
    assert np.mean(split) <= 0.6 * np.mean(one), (split, one)


@pytest.mark.slow
@needs_oidn
def test_direct_channels_are_the_first_vertex_estimate(monkeypatch):
    """The integrator's ``direct.*`` channels (``lights.integrator(direct_aov=True)``), which
    DN.denoise_split takes as the glare group's direct light: with ``max_depth`` 2 they are the
    whole estimate (no indirect light); with 3 they equal the ``max_depth`` 2 render's with the
    same seed (the first vertex draws the same samples), the rest is the indirect light, and
    the estimate itself is the one the integrator gives without the channels."""
    seen = []
    real_split, real_denoise = DN.denoise_split, DN.denoise

    def spy_split(c, d, *args, **kw):
        seen.append((c.copy(), d.copy()))
        return real_split(c, d, *args, **kw)

    def spy_denoise(c, *args, **kw):
        seen.append((c.copy(), None))
        return real_denoise(c, *args, **kw)

    monkeypatch.setattr(DN, "denoise_split", spy_split)
    monkeypatch.setattr(DN, "denoise", spy_denoise)
    v = select_variant()
    out = {}
    for depth, apart in ((2, True), (3, True), (3, False)):
        monkeypatch.setitem(DN.DIRECT_SPLIT, "glare", apart)
        desc = build_scene("night_road", 0, 0)
        desc.max_depth = depth
        seen.clear()
        fr = render_description(desc, 48, 27, 8, 1, 0, v, denoiser="oidn",
                                groups_to_render=("glare",))
        assert fr.meta["denoise"]["direct_split"] == {"glare": apart}
        out[depth, apart] = seen[0]
    (c2, d2), (c3, d3), (c3_alone, _) = out[2, True], out[3, True], out[3, False]
    scale = float(c3.max())
    np.testing.assert_allclose(d2, c2, rtol=1e-5, atol=1e-6 * scale)
    np.testing.assert_allclose(d3, d2, rtol=1e-4, atol=1e-6 * scale)
    np.testing.assert_allclose(c3, c3_alone, rtol=1e-5, atol=1e-6 * scale)
    assert (c3 - d3).sum() > 1e-3 * c3.sum()


def test_match_part_means_restores_each_parts_noisy_sum():
    """Independent data: two parts with a known noisy sum, a 'denoised' copy biased by -6 % on
    one and +3 % on the other, restored to the noisy sums; a small part
    and the sky left alone; a firefly's part rescaled by at most the clip, and, where it is one
    of ``outlier_parts`` (the renderer's glossy parts: noisy sum more than MAX_PART_SCALE above
    the denoised one), left as denoised, its other pixels not brightened; a denoised part far
    too bright scaled down by at most the clip."""
    rng = np.random.default_rng(3)
    H, W = 40, 60
    part = np.zeros((H, W), np.int32)
    part[:, 30:] = 1
    part[:4, :4] = 2          # 16 pixels: under MIN_PART_PIXELS
    part[-2:, :] = -1         # nothing hit
    base = np.where(part == 1, 5.0, 2.0)[..., None] * np.array([1.0, 0.8, 0.5])
    den = (base * np.where(part == 0, 0.94, 1.03)[..., None]).astype(np.float32)
    for sigma in (0.01, 0.3):   # per-pixel relative noise of the 'noisy' render
        noisy = (base * (1 + sigma * rng.standard_normal((H, W, 1)))).astype(np.float32)
        out = DN.match_part_means(noisy, den, part)
        for p in (0, 1):
            m = part == p
            yn = noisy[m] @ YW
            assert (out[m] @ YW).sum() == pytest.approx(yn.sum(), rel=1e-5)
            # one factor per part: the denoised chromaticity is kept
            np.testing.assert_allclose(out[m][:, 1] / out[m][:, 0], 0.8, rtol=1e-5)
        for p in (2, -1):
            np.testing.assert_array_equal(out[part == p], den[part == p])
    # a firefly that makes the noisy sum 3x the denoised one: the factor stops at the clip
    spike = (base * (1 + 0.01 * rng.standard_normal((H, W, 1)))).astype(np.float32)
    spike[10, 10] = 2.0 * (den[part == 0] @ YW).sum()
    out = DN.match_part_means(spike, den, part)
    ratio = (out[part == 0] @ YW).sum() / (den[part == 0] @ YW).sum()
    assert ratio == pytest.approx(DN.MAX_PART_SCALE, rel=1e-5)
    # on a part of outlier_parts: an outlier, the part keeps the denoised values (a whole-part
    # factor would brighten its other pixels); part 1, not an outlier, matched
    glossy = np.array([True, True, False])
    out = DN.match_part_means(spike, den, part, outlier_parts=glossy)
    np.testing.assert_array_equal(out[part == 0], den[part == 0])
    assert (out[part == 1] @ YW).sum() == pytest.approx((spike[part == 1] @ YW).sum(), rel=1e-5)
    # just within the range: matched (noisy sum 1.08x the denoised one)
    near = (den * np.float32(1.08)).astype(np.float32)
    out = DN.match_part_means(near, den, part, outlier_parts=glossy)
    assert (out[part == 0] @ YW).sum() == pytest.approx((near[part == 0] @ YW).sum(), rel=1e-5)
    # the denoised part 3x too bright: scaled down by the clip, 1 / MAX_PART_SCALE
    out = DN.match_part_means(den, (3 * den).astype(np.float32), part)
    ratio = (out[part == 0] @ YW).sum() / (3 * den[part == 0] @ YW).sum()
    assert ratio == pytest.approx(1 / DN.MAX_PART_SCALE, rel=1e-5)
    assert DN.match_part_means(spike, den, None) is den


def test_spot_intensity_matches_mitsubas_spot_emitter():
    """The selection grid's model of a headlamp beam (lights.spot_intensity: peak x pattern
    texel x fall-off) against Mitsuba's own spot emitter (independent code: its
    sample_direction weight x distance^2) at random points around the beam."""
    import drjit as dr
    import mitsuba as mi

    from simgen.render.convert import build_mitsuba

    mi.set_variant(select_variant())
    desc = build_scene("night_road", 0, 0)
    scene, _, _ = build_mitsuba(mi, desc, False)
    spots = {f"spot_{s.name}": s for s in desc.spots}
    rng = np.random.default_rng(0)
    checked = 0
    for e in scene.emitters():
        if e.id() not in spots:
            continue
        sp = spots[e.id()]
        pts = (np.asarray(sp.position) + 8.0 * np.asarray(sp.direction)
               + rng.normal(size=(4000, 3)) * [10.0, 4.0, 1.0])
        it = dr.zeros(mi.Interaction3f, len(pts))
        it.p = mi.Point3f(*(mi.Float(pts[:, k].astype(np.float32)) for k in range(3)))
        ds, spec = e.sample_direction(it, mi.Point2f(0.5, 0.5))
        ref = (np.stack([np.asarray(spec[k]) for k in range(3)], -1) @ YW) \
            * np.asarray(ds.dist) ** 2
        mine = LS.spot_intensity(sp, pts)
        assert ref.max() > 0.5 * sp.intensity_cd
        lit = ref > 0.01 * ref.max()
        # nearest texel vs Mitsuba's bilinear lookup: equal to a few % where the beam is lit
        assert np.median(np.abs(mine[lit] - ref[lit]) / ref[lit]) < 0.05
        assert np.corrcoef(mine, ref)[0, 1] > 0.97
        assert np.all(mine[ref == 0] <= 0.05 * sp.intensity_cd)
        checked += 1
    assert checked >= 2


def test_emitter_components_split_separate_lenses_only():
    """Independent data: a part of two quads 1.2 m apart (a vehicle's two lenses) becomes two
    emitters with their own vertices, faces and areas; a single quad stays as it is."""
    from simgen.render.convert import emitter_components, part_of_key
    from simgen.render.scenes.model import Emission, Material, Part

    quad = np.array([[0, 0, 0], [0, 0.1, 0], [0, 0.1, 0.1], [0, 0, 0.1]], float)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    two = Part("lenses", np.vstack([quad, quad + [0, 1.2, 0]]), np.vstack([faces, faces + 4]),
               Material(), emission=Emission("glare", 1e6, "LED"))
    comps = emitter_components(two)
    assert len(comps) == 2
    for c, y0 in zip(sorted(comps, key=lambda c: c.vertices[:, 1].min()), (0.0, 1.2)):
        assert c.vertices.shape == (4, 3) and c.faces.shape == (2, 3)
        assert c.vertices[:, 1].min() == pytest.approx(y0)
        assert c.faces.max() == 3 and c.emission is two.emission and c.name == "lenses"
    one = Part("lens", quad, faces, Material(), emission=Emission("glare", 1e6, "LED"))
    assert emitter_components(one) == [one]
    assert part_of_key("s0012") == 12 and part_of_key("s0012_1") == 12


def test_selection_grid_probabilities():
    """A synthetic table (independent of any scene): two lamps 40 m apart and a sky. Every cell's
    probabilities sum to 1; an emitter that is on gets at least EPS of its global share
    everywhere (the unbiasedness guarantee), one that is off gets 0; the cell at a lamp picks
    that lamp with more than 80 %."""
    table = {
        "keys": ["a", "b", "sky"],
        "kind": np.array([LS.KIND_AREA, LS.KIND_AREA, LS.KIND_ENV]),
        "centre": np.array([[0.0, 0.0, 5.0], [40.0, 0.0, 5.0], [0.0, 0.0, 0.0]]),
        "r2": np.array([0.01, 0.01, 1.0]),
        "intensity": np.array([3000.0, 3000.0, 0.1]),
        "axis": np.array([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0]]),
        "cutoff": np.array([np.pi, np.pi, np.pi]),
        "sampling_weight": np.array([1.0, 1.0, 0.5]),
        "bounds": (np.array([-10.0, -5.0, 0.0]), np.array([50.0, 5.0, 6.0])),
    }
    LS.build_grid(build_scene("tunnel", 0, 0), table)
    grid = table["grid"]
    pmf, cdf = LS.grid_pmf(table, [True, True, True])
    np.testing.assert_allclose(pmf.sum(1), 1.0, rtol=1e-9)
    np.testing.assert_allclose(cdf[:, -1], 1.0, rtol=1e-12)
    g = np.array([1.0, 1.0, 0.5]) / 2.5
    assert np.all(pmf >= LS.EPS * g[None] * (1 - 1e-9))

    def cell(p):
        i = np.clip(((np.asarray(p) - grid["lo"]) / grid["size"]).astype(int), 0,
                    grid["dims"] - 1)
        return (i[0] * grid["dims"][1] + i[1]) * grid["dims"][2] + i[2]

    assert pmf[cell([0.0, 0.0, 1.0]), 0] > 0.8 and pmf[cell([40.0, 0.0, 1.0]), 1] > 0.8
    pmf_off, _ = LS.grid_pmf(table, [True, False, True])
    assert np.all(pmf_off[:, 1] == 0) and np.allclose(pmf_off.sum(1), 1.0)
    # above the downward-facing lamps (behind their emitting side): only the global share
    assert pmf[cell([0.0, 0.0, 5.9]), 0] < pmf[cell([0.0, 0.0, 1.0]), 0]


def test_part_filter_smooths_illumination_within_parts_only():
    """Independent data (no renderer): two parts side by side, a textured albedo (checker 0.2 /
    0.6) under an illumination with a linear gradient, 3 % multiplicative noise, and in part 1 a
    step of x3 (a light-pool boundary). The filter (a) lowers the noise of the illumination on
    part 0 by at least half, (b) keeps the texture and the gradient (no bias: the noise-free
    input comes out within 0.5 %), (c) keeps each part's core luminance sum to 1e-5, (d) leaves
    edge pixels and unlabelled pixels as they were, (e) never mixes parts: changing part 1
    leaves part 0's output unchanged, (f) keeps the step (the pixels 2 px beside it within 2 %
    of the noise-free value)."""
    rng = np.random.default_rng(7)
    H, W = 48, 80
    yy, xx = np.mgrid[0:H, 0:W]
    part = np.where(xx < 40, 0, 1).astype(np.int32)
    part[:, 78:] = -1
    alb = np.where((xx // 3 + yy // 3) % 2 == 0, 0.2, 0.6)[..., None] * np.array([1.0, 0.9, 0.7])
    ill = (10.0 + 0.1 * xx + 0.05 * yy) * np.where((part == 1) & (xx >= 60), 3.0, 1.0)
    clean = (alb * ill[..., None]).astype(np.float32)
    noisy = (clean * (1 + 0.03 * rng.standard_normal((H, W, 1)))).astype(np.float32)
    nrm = np.zeros((H, W, 3), np.float32)
    nrm[..., 2] = 1.0
    out = DN.part_filter(noisy, alb, nrm, part)
    core = DN.part_core(part)
    m0 = core & (part == 0)
    err_in = np.std(noisy[m0] / clean[m0] - 1)
    err_out = np.std(out[m0] / clean[m0] - 1)
    assert err_out < 0.5 * err_in, (err_in, err_out)
    out_clean = DN.part_filter(clean, alb, nrm, part)
    np.testing.assert_allclose(out_clean[core], clean[core], rtol=5e-3)
    for p in (0, 1):
        m = core & (part == p)
        assert (out[m] @ YW).sum() == pytest.approx((noisy[m] @ YW).sum(), rel=1e-5)
    np.testing.assert_array_equal(out[~core], noisy[~core])
    other = noisy.copy()
    other[part == 1] *= 1.7
    np.testing.assert_array_equal(DN.part_filter(other, alb, nrm, part)[part == 0],
                                  out[part == 0])
    beside = core & ((xx == 58) | (xx == 62))
    np.testing.assert_allclose(out_clean[beside], clean[beside], rtol=0.02)


def test_part_filter_takes_pixels_with_degenerate_normals():
    """Independent data: core pixels whose normal AOV is zero or NaN (an anti-aliased pixel
    whose samples' normals cancel; a generated detector set hit one, and the normal equations
    were singular) are filtered from themselves alone: no error, finite output, and such a
    pixel keeps its value (up to the part-sum rescale)."""
    H, W = 30, 40
    part = np.zeros((H, W), np.int32)
    alb = np.full((H, W, 3), 0.5, np.float32)
    nrm = np.zeros((H, W, 3), np.float32)
    nrm[..., 2] = 1.0
    nrm[15, 20] = 0.0
    nrm[10, 10] = np.nan
    col = np.full((H, W, 3), 4.0, np.float32)
    col[15, 20] = 6.0
    out = DN.part_filter(col, alb, nrm, part)
    assert np.all(np.isfinite(out))
    assert out[15, 20] @ YW == pytest.approx(6.0, rel=2e-3)
    assert out[10, 10] @ YW == pytest.approx(4.0, rel=2e-3)


def test_part_filter_keeps_the_mean_beside_a_moderate_step():
    """Independent data (no renderer): one part, uniform albedo, an illumination plateau beside
    a step down to 0.7 or 0.75 of it (a light-pool boundary of 25-30 %: the range term must
    not average across it), 3 % multiplicative noise. The filter is mean-neutral there: the
    6 px of the plateau beside the step keep the input's mean within 0.5 % (measured -0.2 to
    0.0 %; -1.1 to -1.4 % with the former range term, ``sigma_r_log`` 0.2)."""
    rng = np.random.default_rng(11)
    H, W = 48, 80
    xx = np.mgrid[0:H, 0:W][1]
    part = np.zeros((H, W), np.int32)
    alb = np.full((H, W, 3), 0.4)
    nrm = np.zeros((H, W, 3), np.float32)
    nrm[..., 2] = 1.0
    beside = DN.part_core(part) & (xx >= 34) & (xx < 40)
    for step in (0.7, 0.75):
        clean = (alb * np.where(xx < 40, 10.0, 10.0 * step)[..., None]).astype(np.float32)
        for _ in range(3):
            noisy = (clean * (1 + 0.03 * rng.standard_normal((H, W, 1)))).astype(np.float32)
            out = DN.part_filter(noisy, alb, nrm, part)
            assert (out[beside] @ YW).mean() == pytest.approx((noisy[beside] @ YW).mean(),
                                                              rel=5e-3), step


def test_reference_stats_and_the_mean_rule():
    """Independent data: K renders of a region with a known mean 2.0 and per-pixel noise;
    the SE from the spread of the K region means matches the known sigma / sqrt(N K) within
    its own sampling error; the rule judges only where that SE is <= 0.25 % (n/a, None,
    elsewhere; never a pass from nothing: one render or an empty region gives nan and n/a)."""
    rng = np.random.default_rng(5)
    K, n, sigma = 64, 400, 0.2
    ys = 2.0 + sigma * rng.standard_normal((K, 20, 20))
    m = np.ones((20, 20), bool)
    mean, se = RG.reference_stats(ys, m)
    assert mean == pytest.approx(2.0, abs=4 * sigma / np.sqrt(n * K))
    assert se == pytest.approx(sigma / np.sqrt(n * K) / 2.0, rel=0.3)
    assert RG.judge_mean(2.0 * 1.009, 2.0, 0.002) is True
    assert RG.judge_mean(2.0 * 1.011, 2.0, 0.002) is False
    assert RG.judge_mean(2.0 * 0.989, 2.0, 0.002) is False
    assert RG.judge_mean(2.0, 2.0, 0.003) is None
    assert all(np.isnan(RG.reference_stats(ys[:1], m)))
    assert all(np.isnan(RG.reference_stats(ys, np.zeros_like(m))))
    assert RG.judge_mean(2.0, *RG.reference_stats(ys[:1], m)) is None


def test_noise_interval_covers_the_true_noise_also_when_pixels_are_correlated():
    """Independent data (no renderer): pairs of 64 x 64 'renders' with a known relative noise
    of 5 % per render, white or correlated over a few pixels (white noise blurred with a
    Gaussian of 2 px, rescaled to unit variance: the denoiser's residual is like that). The
    estimate is the rule's statistic (rel_noise); the 95 % block-bootstrap interval
    (RG.noise_interval, 8 px tiles) covers the true 5 % in at least 80 % of 40 seeded trials
    in both cases (measured 38 / 37 of 40), where a per-pixel bootstrap (1 px tiles) covers it
    in at most 60 % of the correlated ones (measured 6 of 40: too narrow). No interval from
    nothing: an empty mask gives nan, one tile the estimate with (nan, nan)."""
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(13)
    n, sigma, full = 64, 0.05, np.ones((64, 64), bool)
    for corr in (0.0, 2.0):
        hits = {1: 0, 8: 0}
        for t in range(40):
            e = rng.standard_normal((2, n, n))
            if corr:   # a unit-variance white field blurred: variance 1 / (4 pi corr^2)
                e = np.stack([gaussian_filter(x, corr, mode="wrap") for x in e]) \
                    * np.sqrt(4 * np.pi * corr ** 2)
            ya, yb = 3.0 * (1 + sigma * e[0]), 3.0 * (1 + sigma * e[1])
            for block in hits:
                est, lo, hi = RG.noise_interval(ya, yb, full, block=block, n_boot=500, seed=t)
                assert est == pytest.approx(rel_noise(ya, yb, full), rel=1e-9)
                hits[block] += lo <= sigma <= hi
        assert hits[8] >= 0.8 * 40, (corr, hits)
        if corr:
            assert hits[1] <= 0.6 * 40, hits
    assert all(np.isnan(RG.noise_interval(ya, yb, np.zeros_like(full))))
    one = np.zeros_like(full)
    one[:4, :4] = True
    est, lo, hi = RG.noise_interval(ya, yb, one)
    assert np.isfinite(est) and np.isnan(lo) and np.isnan(hi)


def test_noise_interval_pools_independent_pairs_of_renders():
    """Independent data (no renderer): a small region (16 x 12 px, 6 tiles: like a car body at
    the demo size) with firefly-like noise per render (1.5 % Gaussian plus, with probability
    0.02, a +25 % outlier: relative noise sqrt(0.015^2 + 0.25^2 * 0.02 * 0.98) = 3.81 %).
    Given K = 4 pairs stacked, the estimate is the pooled statistic (written here), the 95 %
    interval over the (pair, tile) cells covers the true noise in at least 80 % of 40 seeded
    trials, and its median width is at most 0.75 of one pair's (measured: 36 / 40 covered, one
    pair's interval 31 / 40; width ratio 0.69); the stacks must agree in shape."""
    rng = np.random.default_rng(5)
    m = np.zeros((24, 32), bool)
    m[4:16, 8:24] = True
    p, a, g = 0.02, 0.25, 0.015
    true = np.sqrt(g ** 2 + a ** 2 * p * (1 - p))

    def renders(k):
        e = g * rng.standard_normal((2, k) + m.shape) + a * (rng.random((2, k) + m.shape) < p)
        return 2.0 * (1 + e[0] - a * p), 2.0 * (1 + e[1] - a * p)

    hits, widths = 0, []
    for t in range(40):
        ya, yb = renders(4)
        est, lo, hi = RG.noise_interval(ya, yb, m, n_boot=500, seed=t)
        d2 = np.mean([np.mean((x[m] - y[m]) ** 2) / 2 for x, y in zip(ya, yb)])
        sm = np.mean([np.mean((x[m] + y[m]) / 2) for x, y in zip(ya, yb)])
        assert est == pytest.approx(np.sqrt(d2) / sm, rel=1e-9)
        hits += lo <= true <= hi
        _, lo1, hi1 = RG.noise_interval(ya[0], yb[0], m, n_boot=500, seed=t)
        widths.append((hi - lo) / (hi1 - lo1))
    assert hits >= 0.8 * 40, hits
    assert np.median(widths) <= 0.75, np.median(widths)
    with pytest.raises(ValueError, match="renders"):
        RG.noise_interval(ya, yb[:2], m)
