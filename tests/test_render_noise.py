"""Render noise with the OIDN denoiser: relative std between two independent renders (same
layout, sampler seeds 1 and 2) on flat regions, and the mean against a high-spp reference
without denoiser; the sources (directly seen emitters) keep their luminance."""

import numpy as np
import pytest
from conftest import interior

from simgen.render import denoise as DN
from simgen.render.renderer import render_description, select_variant
from simgen.render.scenes import build_scene

YW = np.array([0.2126, 0.7152, 0.0722])
W, H = 160, 90
SPP = 144  # the demo's samples per frame (480 x 270 x 16 spp) at this size


@pytest.mark.slow
@pytest.mark.skipif(not DN.available(), reason="pyoidn not importable")
def test_denoised_noise_and_mean_on_flat_regions_and_sources():
    v = select_variant()
    desc = build_scene("tunnel", 0, 0)
    a = render_description(desc, W, H, SPP, 1, 0, v, denoiser="oidn")
    b = render_description(desc, W, H, SPP, 2, 0, v, denoiser="oidn")
    n1 = render_description(desc, W, H, SPP, 1, 0, v, denoiser="none")
    n2 = render_description(desc, W, H, SPP, 2, 0, v, denoiser="none")
    ref = render_description(desc, W, H, 512, 3, 0, v, denoiser="none")
    names = np.array(a.part_names + ["<none>"])[a.part_index]
    Ya, Yb, Y1, Y2, Yr = (f.glare_scene() @ YW for f in (a, b, n1, n2, ref))

    def rel(x, y, m):
        return np.sqrt(np.mean((x[m] - y[m]) ** 2) / 2) / (0.5 * (x[m] + y[m]).mean())

    for part, max_noise in (("road", 0.03), ("walkway_r", 0.03), ("wall_r_lower", 0.045)):
        m = interior(names == part)
        assert m.sum() > 300
        assert rel(Ya, Yb, m) <= max_noise
        print(part, rel(Ya, Yb, m), rel(Y1, Y2, m), 0.5 * (Ya[m] + Yb[m]).mean() / Yr[m].mean())
        assert rel(Ya, Yb, m) < 0.3 * rel(Y1, Y2, m)
        assert 0.5 * (Ya[m] + Yb[m]).mean() == pytest.approx(Yr[m].mean(), rel=0.01)
    # sources: the luminaires (small: all their pixels, edges included) and the exit sky
    lamps = (np.char.startswith(names.astype(str), "tunnel_lamp_")
             & ~np.char.startswith(names.astype(str), "tunnel_lamp_housing"))
    sky = interior(names == "exit_portal_sky")
    for m in (lamps, sky):
        assert m.sum() >= 2
        assert Ya[m].sum() == pytest.approx(Yr[m].sum(), rel=0.01)
    assert a.meta["denoise"]["method"] == "oidn"
