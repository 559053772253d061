"""spa keeps the hue of coloured lights that clip, and the hue metric.

The synthetic capture is built here with independent code: a numpy point-spread function (a
Gaussian core plus a Lorentzian-like tail, normalised), scipy's direct FFT convolution and the
clip; the hue is computed with the standard library's ``colorsys``.
"""

import colorsys

import numpy as np
import pytest
from scipy import ndimage
from scipy.signal import fftconvolve

from deglare.methods.spa import spa_estimate
from deglare.methods.wiener import wiener
from deglare.metrics.hue import MAX_HUE_DEG, hue_deg, hue_difference, source_hues
from simgen.camera.gsf import KernelGSF

H, W = 96, 128
SAT = 1.0


def psf(h=2 * H + 1, w=2 * W + 1):
    """Gaussian core (sigma 0.7 px) with 90 % of the light plus a (1 + (r/3)^2)^-1.5 tail."""
    yy, xx = np.mgrid[:h, :w]
    r2 = (yy - h // 2) ** 2 + (xx - w // 2) ** 2
    core = np.exp(-r2 / (2 * 0.7 ** 2))
    tail = (1.0 + r2 / 9.0) ** -1.5
    k = 0.9 * core / core.sum() + 0.1 * tail / tail.sum()
    return k / k.sum()


def capture(X, k):
    out = np.stack([fftconvolve(X[:, :, c], k, mode="same") for c in range(3)], axis=-1)
    return np.minimum(np.maximum(out, 0.0), SAT)


def scene():
    """Dim grey blocks (the dark-channel prior holds in the black ones) and two lights: a red
    traffic light clipping in red and green, an amber one clipping in red only."""
    rng = np.random.default_rng(3)
    base = rng.uniform(0, 1, (H // 8, W // 8))
    base[base < 0.4] = 0.0
    X = np.repeat(np.kron(base, np.ones((8, 8)))[:, :, None] * 0.02, 3, axis=2)
    yy, xx = np.mgrid[:H, :W]
    lights = {"red": ((30, 40), (400.0, 40.0, 0.3)), "amber": ((64, 92), (60.0, 0.8, 0.05))}
    for (cy, cx), rgb in lights.values():
        X[(yy - cy) ** 2 + (xx - cx) ** 2 <= 4] = rgb
    return X, lights


def hsv_hue(rgb):
    return 360.0 * colorsys.rgb_to_hsv(*(float(v) for v in rgb))[0]


def test_hue_metric_matches_colorsys():
    rng = np.random.default_rng(0)
    for rgb in rng.uniform(0, 1, (50, 3)):
        assert hue_deg(rgb) == pytest.approx(hsv_hue(rgb), abs=1e-9)
    assert np.isnan(hue_deg((0.3, 0.3, 0.3)))
    assert hue_difference(350.0, 10.0) == pytest.approx(20.0)


def test_clipped_coloured_lights_keep_their_hue():
    X, lights = scene()
    k = psf()
    Y = capture(X, k)
    gsf = KernelGSF(array=k[:, :, None])
    res = spa_estimate(Y, gsf, saturation=SAT)
    anyc = (Y >= SAT).any(axis=2)
    labels, _ = ndimage.label(anyc, structure=np.ones((3, 3), bool))
    dist = ndimage.distance_transform_edt(~anyc)
    for name, ((cy, cx), _rgb) in lights.items():
        lab = labels[cy, cx]
        assert lab > 0, name
        core = labels == lab
        clipped = (Y[core] >= SAT).any(axis=0)
        assert clipped[0] and not clipped[2], (name, clipped)  # red clips, blue does not
        near = ndimage.binary_dilation(core, iterations=7)
        fringe = near & ~anyc & (dist >= 2) & (dist <= 6)
        f = Y[fringe].mean(axis=0)
        c = np.asarray(res.output, np.float64)[core].mean(axis=0)
        assert np.argmax(f) == 0, (name, f)  # the light is red-dominant in its fringe
        assert np.argmax(c) == np.argmax(f), (name, c, f)
        assert hue_difference(hsv_hue(c / c.max()), hsv_hue(f / f.max())) <= MAX_HUE_DEG, \
            (name, c, f)
    # Wiener on the clipped capture turns the red light's core yellow (red and green clipped
    # alike): the failure this guards against
    wi = wiener(Y, gsf)
    core = labels == labels[lights["red"][0]]
    near = ndimage.binary_dilation(core, iterations=7)
    f = Y[near & ~anyc & (dist >= 2) & (dist <= 6)].mean(axis=0)
    cw = np.asarray(wi, np.float64)[core].mean(axis=0)
    assert hue_difference(hsv_hue(cw / cw.max()), hsv_hue(f / f.max())) > MAX_HUE_DEG
    # and the library's metric agrees on spa's output
    hs = source_hues(res.output, Y, SAT)
    assert len(hs) >= 2 and all(h.kept for h in hs)


def test_clipped_surfaces_without_a_source_stay_at_the_clip_level():
    """A broad barely-clipping orange surface: no source, each clipped channel at its clip level
    (not recoloured), so the output never exceeds the clip level there."""
    X, _ = scene()
    X[:, :, :] = np.minimum(X, 0.05)
    X[40:70, 20:60] = (1.3, 1.1, 0.4)
    k = psf()
    Y = capture(X, k)
    gsf = KernelGSF(array=k[:, :, None])
    res = spa_estimate(Y, gsf, saturation=SAT)
    sat = Y >= SAT
    assert sat.any()
    assert res.info["output_on_s"]["recoloured_components"] == 0
    assert np.all(np.asarray(res.output)[sat] <= SAT * (1 + 1e-6))


@pytest.mark.slow
def test_real_night_photos_keep_the_hue_of_their_lights(shared_data):
    """The Flare7K test photos (real night scenes with clipped amber and red lamps), read as the
    real-photo scoring reads them (sRGB decoded, saturation 1, the GoPro profile's GSF)."""
    from deglare.real import _read_photo
    from simgen.camera.profile import load_profile
    from simgen.camera.transfer import decode

    folder = shared_data("real/flare7k_test")
    gsf = load_profile("gopro_hero5").gsf
    photos = sorted(folder.glob("input*.png"))
    assert photos
    n_coloured = 0
    for p in photos:
        lin = decode(_read_photo(p, 512).astype(np.float64), "srgb")
        out = spa_estimate(lin, gsf, saturation=1.0).output
        hs = source_hues(out, lin, 1.0, min_area=4)
        n_coloured += len(hs)
        bad = [(h.centroid_yx, h.fringe_hue, h.core_hue, h.fringe_dominant, h.core_dominant)
               for h in hs if not h.kept]
        assert not bad, (p.name, bad)
    assert n_coloured >= 10  # the photos do hold coloured clipped lights
