"""Multispectral radiance of the spectral variant: the band definition shared by the renderer
(which records the bands) and the camera (which integrates its curves over them).

The spectral variant (recipe ``render.spectral = true``, Mitsuba ``*_spectral``) also renders
each light group through Mitsuba 3's ``specfilm`` (the spectral film: one channel per sensor
response function ``w_j``, each channel the radiance weighted by it, ``b_j = int L(l) w_j(l)
dl``, its wavelengths importance-sampled from ``sum_j w_j``; Mitsuba 3 documentation, "Films:
specfilm", ``src/films/specfilm.cpp``). The response functions here are **triangles** ("hats")
centred on :data:`BAND_CENTRES_NM` (380, 390, ..., 780 nm), each falling to 0 at the next
centres (half triangles at 380 and 780 nm). The hats sum to 1 over 380-780 nm, so
``L~(l) = sum_j b_j / (int w_j) w_j(l)`` is the piecewise-linear reconstruction of the
spectrum (exact for a spectrum linear between the centres), and a camera channel of spectral
sensitivity ``eta_k`` integrates to ``int L~ eta_k l / (h c) dl = sum_j b_j q_kj`` with ``q_kj =
int w_j eta_k l / (h c) dl / int w_j`` (:func:`simgen.camera.spectral.electrons_per_unit_band`)
-- for any camera, from the same bands.

Why hats every 10 nm (not boxes, not 25 nm): for a spectral line at ``l0`` a box band keeps
only which band the line fell in (first-order error in ``l0``), a hat keeps its position
between two centres (linear interpolation: second order). Measured with the shipped generic
curves (``ids_ui3860cp``; a 1 nm wide line at every nm of 420-680 nm; L1 distance of the
camera chromaticity ``c / sum c`` from the true one): Mallett-Yuksel upsampling of the line's
Rec.709 colour median 0.19, max 0.59; 16 boxes of 25 nm median 0.057, max 0.37; 17 hats of
25 nm median 0.059, max 0.13; 41 boxes of 10 nm median 0.021, max 0.13; **41 hats of 10 nm
median 0.010, max 0.029**. Smooth spectra (D65, A) are within 1e-3 with any of them.

Units: Mitsuba's spectral units of the renders (a spectrum ``S`` with ``int S ybar / int ybar
= Y`` in cd/m^2, :mod:`simgen.render.scenes.spectra`), so ``b_j`` is in cd/m^2 x nm of that
scale; the physical spectral radiance is ``S / (683 int ybar dl)`` W sr^-1 m^-2 nm^-1.
"""

from __future__ import annotations

import numpy as np

BAND_STEP_NM = 10.0
BAND_CENTRES_NM = np.arange(380.0, 780.0 + 0.5 * BAND_STEP_NM, BAND_STEP_NM)
BAND_CENTRES_NM.setflags(write=False)
#: EXR channel names of the bands in a group file (``render/<group>.exr``), next to R, G, B
BAND_CHANNEL_PREFIX = "bands."
FINE_STEP_NM = 0.5  # grid of the integrals over the hats (the hats are exact on it)


def band_names(centres=BAND_CENTRES_NM, prefix: str = BAND_CHANNEL_PREFIX) -> list[str]:
    """Channel names of the bands (``bands.0380`` ... ``bands.0780``: an EXR layer ``bands``),
    in wavelength order (zero-padded: Mitsuba's ``specfilm`` orders its channels by name, and
    so does an EXR file). ``prefix="band_"`` gives the ``specfilm`` keys (no '.' there)."""
    return [f"{prefix}{int(round(c)):04d}" for c in np.asarray(centres, float)]


def centres_from_names(names) -> np.ndarray:
    """The band centres (nm) of channel names made by :func:`band_names`."""
    return np.array([float(n[len(BAND_CHANNEL_PREFIX):]) for n in names], np.float64)


def hat_basis(wl_nm, centres=BAND_CENTRES_NM) -> np.ndarray:
    """The response functions ``w_j`` at wavelengths ``wl_nm`` (len(wl) x bands): triangles of
    peak 1 at each centre reaching 0 at the neighbouring centres, 0 outside the first and last
    centre."""
    c = np.asarray(centres, np.float64)
    wl = np.asarray(wl_nm, np.float64)
    out = np.zeros((wl.size, c.size))
    for j in range(c.size):
        lo = c[j - 1] if j > 0 else c[j]
        hi = c[j + 1] if j + 1 < c.size else c[j]
        up = (wl >= lo) & (wl <= c[j]) & (c[j] > lo)
        dn = (wl >= c[j]) & (wl <= hi) & (hi > c[j])
        out[up, j] = (wl[up] - lo) / (c[j] - lo)
        out[dn, j] = (hi - wl[dn]) / (hi - c[j])
        out[wl == c[j], j] = 1.0
    return out


def fine_grid(centres=BAND_CENTRES_NM) -> tuple[np.ndarray, np.ndarray]:
    """The fine wavelength grid over the bands and its trapezoid weights (nm): integrals of
    piecewise-linear functions with knots on the grid are exact."""
    c = np.asarray(centres, np.float64)
    wl = np.arange(c[0], c[-1] + 0.5 * FINE_STEP_NM, FINE_STEP_NM)
    w = np.full(wl.size, FINE_STEP_NM)
    w[[0, -1]] *= 0.5
    return wl, w


def srf_spectra(centres=BAND_CENTRES_NM) -> dict:
    """``{channel name: Mitsuba regular spectrum}`` of the hats (for ``specfilm``)."""
    c = np.asarray(centres, np.float64)
    out = {}
    for j, name in enumerate(band_names(c, prefix="band_")):
        lo = c[j - 1] if j > 0 else c[j]
        hi = c[j + 1] if j + 1 < c.size else c[j]
        if j == 0:  # half triangles: a regular spectrum from the centre down to the next one
            d = {"wavelength_min": float(c[j]), "wavelength_max": float(hi), "values": "1, 0"}
        elif j + 1 == c.size:
            d = {"wavelength_min": float(lo), "wavelength_max": float(c[j]), "values": "0, 1"}
        else:
            d = {"wavelength_min": float(lo), "wavelength_max": float(hi), "values": "0, 1, 0"}
        out[name] = dict(type="regular", **d)
    return out


def band_film(width: int, height: int, centres=BAND_CENTRES_NM) -> dict:
    """A Mitsuba ``specfilm`` recording the bands (box pixel filter, float32), like the RGB
    film of :func:`simgen.render.convert.make_sensor`."""
    return dict({"type": "specfilm", "width": int(width), "height": int(height),
                 "rfilter": {"type": "box"}, "component_format": "float32"},
                **srf_spectra(centres=centres))


def bands_of_spectrum(wl_nm, spectrum, centres=BAND_CENTRES_NM) -> np.ndarray:
    """``b_j = int S w_j dl`` of a spectrum sampled at ``wl_nm`` (linearly interpolated on the
    fine grid): what the band film records for a surface of that spectral radiance."""
    wl, w = fine_grid(centres)
    s = np.interp(wl, np.asarray(wl_nm, float), np.asarray(spectrum, float), left=0.0, right=0.0)
    return (s * w) @ hat_basis(wl, centres)
