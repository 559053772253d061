"""A built-in analytic HDR radiance map: bright sources on a textured dark scene.

Used where a render is not needed (camera checks, the gap-diagnosis validation, benchmarks):
a night scene of about 0.5-3 cd/m^2 (smooth band-limited texture plus a few flat patches),
a pair of headlamps (~1e6 cd/m^2 discs), street lamps (~5e4 cd/m^2) and a lit sign (~200
cd/m^2). Luminances follow DESIGN.md's realistic magnitudes. Linear Rec.709, float32 H x W x 3.
"""

from __future__ import annotations

import numpy as np

from simgen.errors import InputError


def _disc(img, cx, cy, radius, rgb):
    h, w = img.shape[:2]
    y, x = np.ogrid[:h, :w]
    # area coverage by 4x4 supersampling of the disc edge
    acc = np.zeros((h, w))
    for oy in (-0.375, -0.125, 0.125, 0.375):
        for ox in (-0.375, -0.125, 0.125, 0.375):
            acc += ((x + ox - cx) ** 2 + (y + oy - cy) ** 2) <= radius**2
    cov = acc / 16.0
    img += cov[:, :, None] * np.asarray(rgb, dtype=np.float64)[None, None, :]


def night_scene(width: int = 480, height: int = 270, seed: int = 0,
                headlamp_cd_m2: float = 1e6, lamp_cd_m2: float = 5e4, sign_cd_m2: float = 200.0
                ) -> np.ndarray:
    """The analytic night scene (see module docstring)."""
    if width < 16 or height < 16:
        raise InputError(f"analytic scene: size {width}x{height} too small (min 16x16)")
    rng = np.random.default_rng(seed)
    h, w = height, width
    # band-limited texture: low-pass filtered noise in the Fourier domain
    noise = rng.standard_normal((h, w))
    fy = np.fft.fftfreq(h)[:, None]
    fx = np.fft.rfftfreq(w)[None, :]
    lp = np.exp(-(fx**2 + fy**2) / (2 * 0.03**2))
    tex = np.fft.irfft2(np.fft.rfft2(noise) * lp, s=(h, w))
    tex = (tex - tex.mean()) / (tex.std() + 1e-12)
    base = np.exp(0.35 * tex)  # log-normal texture around 1 cd/m^2
    img = np.empty((h, w, 3))
    tint = np.array([1.05, 1.0, 0.92])
    img[:] = base[:, :, None] * tint[None, None, :]
    # road (lower half) darker, sky darker still
    yy = np.arange(h)[:, None] / h
    img *= np.where(yy > 0.55, 0.8, 0.4)[:, :, None]
    # a few flat patches (buildings, a sign)
    for _ in range(4):
        x0, y0 = rng.integers(0, w - w // 6), rng.integers(h // 6, h // 2)
        img[y0:y0 + h // 8, x0:x0 + w // 10] = rng.uniform(0.5, 3.0) * tint
    sx, sy = int(0.78 * w), int(0.3 * h)
    img[sy:sy + max(2, h // 20), sx:sx + max(3, w // 16)] = \
        sign_cd_m2 * np.array([0.9, 1.0, 1.15])
    # street lamps and a headlamp pair
    for fx_, fy_ in ((0.12, 0.18), (0.3, 0.25)):
        _disc(img, fx_ * w, fy_ * h, max(1.0, w / 240), (lamp_cd_m2 * 1.1, lamp_cd_m2, lamp_cd_m2 * 0.7))
    r = max(1.0, w / 320)
    for fx_ in (0.46, 0.54):
        _disc(img, fx_ * w, 0.62 * h, r, (headlamp_cd_m2, headlamp_cd_m2, headlamp_cd_m2 * 1.05))
    return img.astype(np.float32)
