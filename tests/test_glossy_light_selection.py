"""The BSDF-weighted emitter choice at glossy vertices (simgen/render/lights.py, "Glossy
vertices"): on a glossy floor (the windows' coat: plastic, alpha 0.05, and the car paint's
0.15) that mirrors a small bright lamp far away while two large lamps near it give most of its
illuminance (the night road's oncoming-car windows: the bus's headlamps at 47 m, selection
probability 0.009 against the street lamp's 0.85), the spatial choice alone picks the
mirrored lamp rarely and each pick is a firefly; weighting the choice by the BSDF cuts the
noise, and the mean stays that of an independent estimate: the sum, over the emitters, of
Mitsuba's own path integrator with that emitter alone (one emitter: no choice to make)."""

import numpy as np
import pytest

from simgen.render import lights as LS
from simgen.render.regions import interior
from simgen.render.renderer import render_description, select_variant
from simgen.render.scenes import geometry as G
from simgen.render.scenes.model import CameraPose, Emission, Material, Part, SceneDescription, SpotLight

YW = np.array([0.2126, 0.7152, 0.0722])
W, H = 64, 36
LAMPS = ("far_lamp", "near_lamp0", "near_lamp1", "spot_down", "spot_away")


def glossy_floor(alpha: float, only: str | None = None) -> SceneDescription:
    """The test scene (module docstring); ``only``: that emitter alone emits (the geometry is
    the same)."""
    desc = SceneDescription(scene="test", max_depth=2, glossy_selection=True)  # direct light
    desc.camera = CameraPose(np.array([0.0, 0.0, 1.5]), np.array([1.0, 0.0, -0.15]),
                             np.array([0.0, 0.0, 1.0]), 40.0)
    v, f, _ = G.quad([(0, -10, 0), (40, -10, 0), (40, 10, 0), (0, 10, 0)])
    desc.add_part(Part("floor", v, f, Material("plastic", (0.015, 0.017, 0.02), alpha=alpha),
                       stuff="road"))

    def em(name, lum):
        return Emission("glare", lum, "D65") if only in (None, name) else None

    # a 6 cm disk of 1e6 cd/m^2 at 60 m, where the camera's rays mirrored at x = 12 m go
    c = np.array([60.0, 0.0, 6.0])
    v, f = G.disk(0.06, c, np.array([12.0, 0.0, 0.0]) - c)
    desc.add_part(Part("far_lamp", v, f, Material(), emission=em("far_lamp", 1e6)))
    for k, y in enumerate((4.0, -4.0)):  # 1 x 0.4 m luminaires facing down, 5 m up
        v, f, _ = G.quad([(7.5, y - 0.2, 5), (7.5, y + 0.2, 5), (8.5, y + 0.2, 5),
                          (8.5, y - 0.2, 5)])
        desc.add_part(Part(f"near_lamp{k}", v, f, Material(),
                           emission=em(f"near_lamp{k}", 3e4)))
    for name, pos, d in (("spot_down", (16.0, -3.0, 4.0), (0.3, 0.0, -1.0)),
                         ("spot_away", (13.0, 0.0, 0.5), (1.0, 0.0, 0.1))):
        if only in (None, name):
            desc.spots.append(SpotLight(name, np.array(pos), np.array(d), np.array([0, 0, 1.0]),
                                        2e4, "D65", "glare", 35.0))
    return desc


def _lum(fr):
    return fr.groups["glare"] @ YW


def _noise(a, b, m):
    return np.sqrt(np.mean((a[m] - b[m]) ** 2) / 2) / (0.5 * (a[m] + b[m]).mean())


@pytest.mark.parametrize("alpha", [0.05, 0.15])
def test_glossy_selection_cuts_the_noise_of_a_small_lamps_highlight(alpha):
    """Relative noise between two renders (16 spp, no denoiser) on the floor: with the
    BSDF-weighted choice at most a quarter of the spatial choice's (measured 0.21 against
    13.9 at alpha 0.05, 0.059 against 3.29 at 0.15: the spot near the highlight takes most
    of the cell's spatial choice), and the default in the glare group of a scene that turns it
    on. Fails without the glossy choice (the two are then the same renders)."""
    v = select_variant()
    desc = glossy_floor(alpha)
    kw = dict(denoiser="none", groups_to_render=("glare",))
    on = [render_description(desc, W, H, 16, s, 0, v, **kw) for s in (1, 2)]
    off = [render_description(desc, W, H, 16, s, 0, v, glossy_selection=False, **kw)
           for s in (1, 2)]
    assert on[0].meta["denoise"]["glossy_selection"] == {"glare": LS.GLOSSY_SELECTION["glare"]}
    assert off[0].meta["denoise"]["glossy_selection"] == {"glare": False}
    names = np.array(on[0].part_names + ["<none>"])[on[0].part_index]
    m = interior(names == "floor")
    assert m.sum() > 1000
    n_on, n_off = _noise(*map(_lum, on), m), _noise(*map(_lum, off), m)
    assert n_on <= 0.25 * n_off, (n_on, n_off)


@pytest.mark.slow
@pytest.mark.parametrize("alpha", [0.05, 0.15])
def test_glossy_selection_keeps_the_mean_of_each_emitter_alone(alpha):
    """The floor's mean with the BSDF-weighted choice (2 x 128 spp) against the sum over the
    five emitters of Mitsuba's path integrator with that emitter alone (1024 spp each): within
    3 combined standard errors and 1 %, on the whole floor and on its highlight (the pixels
    where the far lamp gives more than half the light); the combined SE is at most 0.4 %, so
    the check can fail (measured: SE 0.25 / 0.29 % at alpha 0.05, 0.05 / 0.07 % at 0.15; the
    means -0.04 / -0.05 % and +0.01 / +0.00 %)."""
    v = select_variant()
    kw = dict(denoiser="none", groups_to_render=("glare",))
    on = [_lum(render_description(glossy_floor(alpha), W, H, 128, s, 0, v, **kw))
          for s in (1, 2)]
    alone = {e: render_description(glossy_floor(alpha, e), W, H, 1024, 7, 0, v,
                                   light_sampling="global", **kw) for e in LAMPS}
    ref = sum(_lum(fr) for fr in alone.values())
    fr = alone["far_lamp"]
    names = np.array(fr.part_names + ["<none>"])[fr.part_index]
    floor = interior(names == "floor")
    high = floor & (_lum(fr) > 0.5 * ref)
    assert high.sum() >= 50
    mean = 0.5 * (on[0] + on[1])
    for m in (floor, high):
        rm = ref[m].mean()
        se_on = np.std(0.5 * (on[0][m] - on[1][m]), ddof=1) / np.sqrt(m.sum()) / rm
        se_ref = np.std(ref[m] - mean[m], ddof=1) / np.sqrt(m.sum()) / rm
        comb = float(np.hypot(se_on, se_ref))
        assert comb <= 0.004, comb
        assert abs(mean[m].mean() / rm - 1) <= min(3 * comb, 0.01), (mean[m].mean() / rm, comb)


def strip_floor(only: str | None = None) -> SceneDescription:
    """The glossy floor (alpha 0.05) mirroring the far lamp of :func:`glossy_floor`, beside a
    long ceiling strip (16 x 0.1 m along the view, 3 m to the side, 5 m up: a tunnel's
    luminaire row) that gives nearly all of the floor's illuminance. The strip's bounding
    sphere (radius 8 m, 12 m away) holds the highlight's mirror direction, although the strip
    itself lies 10-15 degrees from it."""
    desc = SceneDescription(scene="test", max_depth=2, glossy_selection=True)
    desc.camera = CameraPose(np.array([0.0, 0.0, 1.5]), np.array([1.0, 0.0, -0.15]),
                             np.array([0.0, 0.0, 1.0]), 40.0)
    v, f, _ = G.quad([(0, -10, 0), (40, -10, 0), (40, 10, 0), (0, 10, 0)])
    desc.add_part(Part("floor", v, f, Material("plastic", (0.015, 0.017, 0.02), alpha=0.05),
                       stuff="road"))
    c = np.array([60.0, 0.0, 6.0])
    v, f = G.disk(0.06, c, np.array([12.0, 0.0, 0.0]) - c)
    desc.add_part(Part("far_lamp", v, f, Material(),
                       emission=Emission("glare", 1e6, "D65") if only in (None, "far_lamp")
                       else None))
    v, f, _ = G.quad([(14, 2.95, 5), (14, 3.05, 5), (30, 3.05, 5), (30, 2.95, 5)])
    desc.add_part(Part("strip", v, f, Material(),
                       emission=Emission("glare", 3e4, "D65") if only in (None, "strip")
                       else None))
    return desc


def test_a_long_strip_is_weighted_by_its_box_not_its_bounding_cone(monkeypatch):
    """On the floor of :func:`strip_floor` (16 spp, no denoiser), the glossy choice with the
    strip's BSDF weight taken at the point of its box nearest the mirror ray
    (``glossy.BOX_BOUND``) has at most half the noise of the same choice with the weight
    taken over its bounding cone (which holds the mirror direction, so the strip keeps its
    spatial share and the far lamp's highlight stays a firefly), on the highlight (the
    pixels where the far lamp gives more than half of the light, from Mitsuba's path
    integrator with each emitter alone)."""
    from simgen.render import glossy as GL

    v = select_variant()
    kw = dict(denoiser="none", groups_to_render=("glare",))
    alone = {e: _lum(render_description(strip_floor(e), W, H, 256, 7, 0, v,
                                        light_sampling="global", **kw))
             for e in ("far_lamp", "strip")}
    fr = render_description(strip_floor(), W, H, 16, 1, 0, v, **kw)
    names = np.array(fr.part_names + ["<none>"])[fr.part_index]
    high = interior(names == "floor") & (alone["far_lamp"] > alone["strip"])
    assert high.sum() >= 30
    runs = {}
    for box in (True, False):
        monkeypatch.setattr(GL, "BOX_BOUND", box)
        runs[box] = [_lum(render_description(strip_floor(), W, H, 16, s, 0, v, **kw))
                     for s in (1, 2)]
    n_box, n_cone = _noise(*runs[True], high), _noise(*runs[False], high)
    assert n_box <= 0.5 * n_cone, (n_box, n_cone)
    # and the mean stays the emitters' sum (the weight is any q_j >= 0: unbiased)
    ref = alone["far_lamp"] + alone["strip"]
    monkeypatch.setattr(GL, "BOX_BOUND", True)
    on = [_lum(render_description(strip_floor(), W, H, 64, s, 0, v, **kw)) for s in (3, 4)]
    mean = 0.5 * (on[0] + on[1])
    for m in (interior(names == "floor"), high):
        rm = ref[m].mean()
        se_on = np.std(0.5 * (on[0][m] - on[1][m]), ddof=1) / np.sqrt(m.sum()) / rm
        se_ref = np.std(ref[m] - mean[m], ddof=1) / np.sqrt(m.sum()) / rm
        comb = float(np.hypot(se_on, se_ref))
        print(n_box, n_cone, high.sum(), comb, mean[m].mean() / rm - 1)
        assert comb <= 0.01, comb
        assert abs(mean[m].mean() / rm - 1) <= max(3 * comb, 0.005), (mean[m].mean() / rm, comb)
