"""Optical effects of the registry (:mod:`simgen.camera.effects`): vignetting, chromatic GSF,
ghosts, defocus, an extra glare term, diffraction starbursts (plain and chromatic) and the lens
contamination veil."""

from __future__ import annotations

import functools
import math

import numpy as np

from simgen.camera.effects.core import Effect, EffectContext, Param, register
from simgen.camera.gsf import GSF, ExpTerm, ParametricGSF
from simgen.errors import InputError

# ---------------------------------------------------------------------------------------------
# vignetting


def vignetting_falloff(height: int, width: int, focal_length_px: float, strength: float = 1.0
                       ) -> np.ndarray:
    """Relative illumination ``cos(theta)**(4*strength)`` (the cos^4 law of natural vignetting;
    e.g. Ray, *Applied Photographic Optics*, 2002, sec. 12.3; Kerr, "Derivation of the cosine
    fourth law", 2007), ``theta = atan(r / f)`` with ``r`` from the image centre in pixels."""
    y = np.arange(height) - (height - 1) / 2.0
    x = np.arange(width) - (width - 1) / 2.0
    r2 = y[:, None] ** 2 + x[None, :] ** 2
    cos2 = focal_length_px**2 / (focal_length_px**2 + r2)
    return cos2 ** (2.0 * strength)


def _vignetting(img, ctx: EffectContext, strength):
    if ctx.focal_length_px is None:
        raise InputError("effect vignetting: the camera profile gives no focal length")
    f = vignetting_falloff(ctx.height, ctx.width, ctx.focal_length_px, strength)
    return img * f[:, :, None] if img.ndim == 3 else img * f


register(Effect("vignetting", "irradiance",
                {"strength": Param(1.0, 0.0, 4.0, "exponent multiplier of cos^4")},
                _vignetting, "natural (cos^4) vignetting"))


# ---------------------------------------------------------------------------------------------
# chromatic GSF


def _chromatic_gsf(gsf: GSF, ctx: EffectContext, exponent, spread):
    """Per-channel glare: scattered amplitude ``b_c = b * (lambda_G / lambda_c)**exponent`` and
    decay ``a_c = a * (lambda_G / lambda_c)**(-spread)``. Smooth-surface scatter scales with
    ``1/lambda^2`` (total integrated scatter, Bennett & Porteus 1961; Stover, *Optical
    Scattering*, 1995, eq. 2.4), hence the default exponent 2."""
    if not isinstance(gsf, ParametricGSF):
        raise InputError(f"effect chromatic_gsf: needs a parametric GSF, got model {gsf.model!r}")
    lam = np.asarray(ctx.wavelength_nm, dtype=np.float64)
    ratio = lam[1] / lam
    p1s, terms = [], []
    for c in range(3):
        p1, ts = gsf.channel(c)
        s_b, s_a = ratio[c] ** exponent, ratio[c] ** (-spread)
        p1s.append(p1)
        terms.append(tuple(ExpTerm(t.b * s_b, t.a * s_a, t.c) for t in ts))
    return ParametricGSF(tuple(p1s), tuple(terms), gsf.reference_width_px, gsf.model)


register(Effect("chromatic_gsf", "gsf",
                {"exponent": Param(2.0, -6.0, 6.0, "amplitude ~ lambda^-exponent"),
                 "spread": Param(0.0, -4.0, 4.0, "decay rate ~ lambda^spread")},
                _chromatic_gsf, "wavelength-dependent glare (per-channel GSF)"))


# ---------------------------------------------------------------------------------------------
# ghost reflections


def _ghosts(img, ctx: EffectContext, reflectance, blur_px, magnification, shape=0.0):
    """Ghost images from double reflections between lens surfaces: a copy of the image mirrored
    through the optical centre with magnification ``m`` (``m = -1``: point reflection), blurred
    (defocused) and scaled by the double-bounce reflectance (product of two surface
    reflectances, ~1e-4 for 1 % AR coatings). After Hullin et al., "Physically-based real-time
    lens flare rendering", ACM TOG 30(4), 2011 (paraxial ghost model).

    ``shape`` sets the blur's form from a Gaussian of standard deviation ``blur_px`` (0, the
    default) to a uniform disk of the same rms radius (``R = 2 blur_px``; 1): a defocused ghost
    is the image of the aperture, a disk in geometric optics (Hullin et al. 2011, sec. 4), and
    softer where aberrations and diffraction round it off."""
    import cv2

    if reflectance == 0:
        return img
    h, w = img.shape[:2]
    cx, cy = (w - 1) / 2.0, (h - 1) / 2.0
    m = magnification
    # output(x) = input(c + (x - c)/m): a ghost of magnification m centred on the axis
    A = np.array([[1.0 / m, 0.0, cx - cx / m], [0.0, 1.0 / m, cy - cy / m]])
    src = img if img.ndim == 3 else img[:, :, None]
    out = np.empty_like(src, dtype=np.float64)
    for c in range(src.shape[2]):
        g = cv2.warpAffine(src[:, :, c].astype(np.float64), A, (w, h), flags=cv2.INTER_LINEAR
                           | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        # energy conservation: a magnified ghost spreads its flux over m^2 the area
        g /= m * m
        if blur_px > 0:
            gb = cv2.GaussianBlur(g, (0, 0), blur_px) if shape < 1 else 0.0
            if shape > 0:
                disk = cv2.filter2D(g, -1, pillbox_kernel(min(2.0 * blur_px, 0.5 * max(h, w))),
                                    borderType=cv2.BORDER_CONSTANT)
                g = (1.0 - shape) * gb + shape * disk
            else:
                g = gb
        out[:, :, c] = g
    out = src + reflectance * out
    return out if img.ndim == 3 else out[:, :, 0]


register(Effect("ghosts", "irradiance",
                {"reflectance": Param(1e-4, 0.0, 0.05, "double-bounce reflectance", amplitude=True),
                 "blur_px": Param(8.0, 0.0, 200.0, "Gaussian defocus of the ghost (pixels)", px=True),
                 "magnification": Param(-1.0, -4.0, -0.05, "ghost magnification (negative)"),
                 "shape": Param(0.0, 0.0, 1.0, "blur shape: 0 Gaussian ... 1 uniform disk")},
                _ghosts, "ghost reflections", is_glare=True))


# ---------------------------------------------------------------------------------------------
# defocus


def pillbox_kernel(radius_px: float) -> np.ndarray:
    """Uniform disk (geometric circle of confusion), area-sampled, sums to 1."""
    n = int(math.ceil(radius_px))
    sub = 8
    u = (np.arange(-n * sub, (n + 1) * sub) + 0.5) / sub - 0.5
    inside = (u[:, None] ** 2 + u[None, :] ** 2) <= radius_px**2
    k = inside.reshape(2 * n + 1, sub, 2 * n + 1, sub).mean(axis=(1, 3))
    if k.sum() == 0.0:  # a disk smaller than one sub-sample: all its light in its own pixel
        return np.ones((1, 1))
    return k / k.sum()


def _defocus(img, ctx: EffectContext, radius_px):
    """Defocus blur: convolution with the geometric circle of confusion (a uniform disk of
    radius ``radius_px`` image pixels; Hecht, *Optics*, 5th ed., sec. 5.2)."""
    import cv2

    if radius_px < 0.5:
        return img
    k = pillbox_kernel(radius_px)
    src = img if img.ndim == 3 else img[:, :, None]
    out = np.stack([cv2.filter2D(src[:, :, c].astype(np.float64), -1, k,
                                 borderType=cv2.BORDER_CONSTANT) for c in range(src.shape[2])], 2)
    return out if img.ndim == 3 else out[:, :, 0]


register(Effect("defocus", "radiance",
                {"radius_px": Param(1.5, 0.0, 64.0, "circle-of-confusion radius (pixels)", px=True)},
                _defocus, "defocus blur"))


# ---------------------------------------------------------------------------------------------
# extra glare term (an under-estimated GSF tail)


def _extra_glare(gsf: GSF, ctx: EffectContext, b, a, c):
    """Adds one term ``b * exp(-a * r**c)`` to every channel of a parametric GSF: stray light the
    GSF in use misses (e.g. veiling glare from a dirty or ageing front element; veiling glare
    index, ISO 9358:1994). The form is the GSF term of Alam, Kaleem and Kelouwani (2024)."""
    if not isinstance(gsf, ParametricGSF):
        raise InputError(f"effect extra_glare: needs a parametric GSF, got model {gsf.model!r}")
    add = ExpTerm(b, a, c)
    n = gsf.n_channels
    return ParametricGSF(gsf.p1, tuple(tuple(gsf.channel(i)[1]) + (add,) for i in range(n)),
                         gsf.reference_width_px, "exp-sum")


register(Effect("extra_glare", "gsf",
                {"b": Param(1e-4, 0.0, 1.0, "amplitude at r = 0", amplitude=True),
                 "a": Param(2.0, 0.0, 50.0, "decay rate"),
                 "c": Param(0.3, 0.01, 2.0, "decay exponent")},
                _extra_glare, "an additional exp glare term", is_glare=True))


# ---------------------------------------------------------------------------------------------
# diffraction starburst


@functools.lru_cache(maxsize=2)
def _polar_offsets(height: int, width: int):
    """Offsets ``dy`` (column), ``dx`` (row) of the (2H-1) x (2W-1) kernel grid and their polar
    form ``r``, ``phi`` (cached: a fit evaluates many kernels of one size; read-only)."""
    dy = np.arange(-(height - 1), height)[:, None].astype(np.float64)
    dx = np.arange(-(width - 1), width)[None, :].astype(np.float64)
    r, phi = np.hypot(dy, dx), np.arctan2(dy, dx)
    for a in (dy, dx, r, phi):
        a.flags.writeable = False
    return dy, dx, r, phi


def starburst_kernel(height: int, width: int, strength: float, blades: int, width_px: float,
                     rotation_deg: float = 0.0, falloff: float = 2.0) -> np.ndarray:
    """Diffraction spikes of a ``blades``-sided polygonal aperture on the (2H-1) x (2W-1) grid.

    Fraunhofer diffraction by a straight aperture edge spreads light perpendicular to the edge
    with intensity ~ 1/r^2 along the spike (Born & Wolf, *Principles of Optics*, sec. 8.5;
    Hecht, *Optics*, sec. 10.2); a polygon with N edges gives N spikes for even N and 2N for odd
    N (opposite edges coincide for even N). Each spike has a Gaussian cross-section of constant
    FWHM ``width_px`` and decays as ``r**-falloff`` (2 for a clean edge; smaller for the long
    streaks of scratches or a smeared filter, which act as many parallel edges). The kernel sums
    to ``strength`` (the share of the flux sent into spikes); its centre is 0.
    """
    n_spikes = blades if blades % 2 == 0 else 2 * blades
    dy, dx, r, phi = _polar_offsets(height, width)
    sigma = width_px / 2.3548
    prof = np.zeros(np.broadcast(dy, dx).shape)
    reach = 9.0 * sigma + 1e-6  # beyond 9 sigma across a spike (< 3e-18) the kernel is 0
    for k in range(n_spikes):
        t = np.deg2rad(rotation_deg) + 2 * np.pi * k / n_spikes
        # a cheap superset of the pixels near the spike's line, then the exact terms there
        near = np.flatnonzero(np.abs(dy * math.cos(t) - dx * math.sin(t)) < reach)
        d = phi.flat[near] - np.deg2rad(rotation_deg) - 2 * np.pi * k / n_spikes
        rn = r.flat[near]
        along, across = rn * np.cos(d), rn * np.sin(d)
        prof.flat[near] += np.where(along > 0, np.exp(-0.5 * (across / sigma) ** 2), 0.0)
    k = prof * np.maximum(r, 1.0) ** (-falloff)
    k[height - 1, width - 1] = 0.0
    total = k.sum()
    return k * (strength / total) if total > 0 else k


_STARBURST: dict = {}  # one cached spike kernel (and its spectrum) at a time


def _starburst(img, ctx: EffectContext, strength, blades, width_px, rotation_deg, falloff):
    from simgen.camera.convolve import Convolver
    from simgen.camera.gsf import KernelGSF

    if strength == 0:
        return img
    H, W = img.shape[:2]
    key = ("starburst", H, W, strength, int(blades), width_px, rotation_deg, falloff)
    if key not in _STARBURST:
        _STARBURST.clear()
        kern = starburst_kernel(H, W, strength, int(blades), width_px, rotation_deg, falloff)
        _STARBURST[key] = (KernelGSF(kern[:, :, None], file=f"starburst{key[1:]}"),
                           Convolver(max_cached=1))
    gsf, conv = _STARBURST[key]
    spikes = conv(img, gsf)
    return img + np.clip(spikes, 0.0, None)


register(Effect("starburst", "irradiance",
                {"strength": Param(1e-3, 0.0, 0.1, "share of flux diffracted into spikes",
                                   amplitude=True),
                 "blades": Param(6, 3, 18, "aperture blades"),
                 "width_px": Param(1.5, 0.3, 12.0, "FWHM of a spike's cross-section (pixels)",
                                   px=True),
                 "rotation_deg": Param(0.0, 0.0, 180.0, "spike orientation"),
                 "falloff": Param(2.0, 0.0, 3.0, "decay exponent along a spike")},
                _starburst, "aperture diffraction spikes", is_glare=True))


# ---------------------------------------------------------------------------------------------
# chromatic starburst


def _chromatic_starburst(img, ctx: EffectContext, strength, blades, width_px, rotation_deg,
                         falloff, length_px):
    """Diffraction spikes whose length and width grow with wavelength: the Fraunhofer pattern
    of an aperture scales as ``lambda / D`` (Born & Wolf, *Principles of Optics*, sec. 8.5;
    Goodman, *Introduction to Fourier Optics*, 3rd ed., sec. 4.2), so channel ``c``'s spikes are
    those of green stretched by ``lambda_c / lambda_G``: FWHM ``width_px * s_c`` and an
    exponential length envelope ``exp(-r / (length_px * s_c))``. Each channel's kernel sums to
    ``strength`` (the share of the flux in spikes)."""
    from simgen.camera.convolve import Convolver
    from simgen.camera.gsf import KernelGSF

    if strength == 0:
        return img
    H, W = img.shape[:2]
    lam = np.asarray(ctx.wavelength_nm, dtype=np.float64)
    key = ("chromatic_starburst", H, W, strength, int(blades), width_px, rotation_deg, falloff,
           length_px, tuple(lam))
    if key not in _STARBURST:
        _STARBURST.clear()
        r = _polar_offsets(H, W)[2]
        ks = []
        for c in range(3):
            sc = lam[c] / lam[1]
            k = starburst_kernel(H, W, 1.0, int(blades), width_px * sc, rotation_deg, falloff)
            k = k * np.exp(-r / (length_px * sc))
            ks.append(k * (strength / max(k.sum(), 1e-300)))
        _STARBURST[key] = (KernelGSF(np.stack(ks, 2), file=f"chromatic_starburst{key[1:9]}"),
                           Convolver(max_cached=1))
    gsf, conv = _STARBURST[key]
    return img + np.clip(conv(img, gsf), 0.0, None)


register(Effect("chromatic_starburst", "irradiance",
                {"strength": Param(1e-3, 0.0, 0.1, "share of flux diffracted into spikes",
                                   amplitude=True),
                 "blades": Param(6, 3, 18, "aperture blades"),
                 "width_px": Param(1.5, 0.3, 12.0, "FWHM of a green spike (pixels)", px=True),
                 "rotation_deg": Param(0.0, 0.0, 180.0, "spike orientation"),
                 "falloff": Param(1.0, 0.0, 3.0, "decay exponent along a spike"),
                 "length_px": Param(40.0, 2.0, 2000.0, "green spike length (1/e, pixels)",
                                    px=True)},
                _chromatic_starburst, "diffraction spikes scaling with wavelength",
                is_glare=True))


# ---------------------------------------------------------------------------------------------
# lens contamination veil


def _smooth_field(h: int, w: int, scale_px: float, seed: int) -> np.ndarray:
    """Zero-mean, unit-std random field low-passed at ``scale_px`` (seeded)."""
    import cv2

    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 9358]))
    f = cv2.GaussianBlur(rng.standard_normal((h, w)), (0, 0), max(scale_px, 0.5))
    return (f - f.mean()) / (f.std() + 1e-12)


def _contamination(img, ctx: EffectContext, amount, radius_px, irregularity, seed):
    """Scatter by dust, grease or dirt on the front element: a wide veil, the image blurred by a
    broad kernel (Gaussian, ``radius_px``) scaled by ``amount`` and modulated by a smooth
    irregular transmission pattern (contrast ``irregularity``): dirt on a lens scatters light
    over large angles and is out of focus, so it adds a low-frequency, spatially uneven haze (Gu,
    Ramamoorthi, Belhumeur & Nayar, "Removing image artifacts due to dirty camera lenses and
    thin occluders", ACM TOG 28(5), 2009; veiling glare, ISO 9358:1994)."""
    import cv2

    if amount == 0:
        return img
    h, w = img.shape[:2]
    mod = 1.0 + irregularity * _smooth_field(h, w, max(h, w) / 8, seed)
    mod = np.clip(mod, 0.0, None)
    src = img if img.ndim == 3 else img[:, :, None]
    veil = np.stack([cv2.GaussianBlur(src[:, :, c].astype(np.float64), (0, 0), radius_px,
                                      borderType=cv2.BORDER_CONSTANT)
                     for c in range(src.shape[2])], 2) * mod[:, :, None]
    out = src + amount * veil
    return out if img.ndim == 3 else out[:, :, 0]


register(Effect("contamination", "irradiance",
                {"amount": Param(0.02, 0.0, 1.0, "share of the flux scattered into the veil",
                                 amplitude=True),
                 "radius_px": Param(40.0, 2.0, 400.0, "veil width (Gaussian sigma, pixels)",
                                   px=True),
                 "irregularity": Param(0.5, 0.0, 1.0, "contrast of the dirt pattern"),
                 "seed": Param(0, 0, 1e6, "seed of the dirt pattern (not fitted)")},
                _contamination, "lens contamination veil (dust, dirt)", is_glare=True))
