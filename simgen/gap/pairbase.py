"""The gap problem of real LDR photo pairs (:class:`PairGapProblem`, :func:`load_pair`; the
entry points are in :mod:`simgen.gap.pairs`, the robust steps in :mod:`simgen.gap.photo`):
a glare ("flare") shot against a clear shot of the
same view, e.g. ``../shared/data/real/flare7kpp_fork_pairs`` (smartphone JPEGs, sRGB, clipped
sources).

The clear shot, linearised (IEC 61966-2-1 sRGB decoding), registered to the flare shot (phase
correlation) and scaled by the exposure ratio (median ratio over unclipped pixels), stands in for
the scene radiance; its clipped pixels are the light sources, set to ``SOURCE_LEVEL`` = 100 times
the clip level (their true radiance is unknown; street lamps and headlamps in an 8-bit night shot
are typically 10-1000 times the clip level, so every glare amplitude fitted here is relative to a
source at 100x clip). The simulator starts glare-free (``g = delta``: the clear shot's camera) and the
diagnosis of :mod:`simgen.gap.diagnose` asks which registry effect explains the flare shot. Noise model:
8-bit quantisation plus about one code value of JPEG/processing noise, propagated through the
sRGB decoding; pixels clipped in either shot are excluded.
"""

from __future__ import annotations

import numpy as np

from simgen.camera.model import Camera
from simgen.camera.profile import profile_from_dict
from simgen.camera.transfer import decode
from simgen.errors import InputError
from simgen.gap.diagnose import GapProblem
from simgen.io.png import read_png

CLIP = 0.97  # linear level treated as clipped (sRGB code ~ 250)
SOURCE_LEVEL = 100.0  # assumed radiance of clipped sources, in units of the clip level


def _generic_profile(width: int, height: int, hfov_deg: float = 55.0):
    """Optics-only stand-in for an unknown phone camera (the sensor part is not used)."""
    pitch_um = 1.0
    f_px = (width / 2) / np.tan(np.deg2rad(hfov_deg / 2))
    return profile_from_dict({
        "camera": {"id": "ldr_pair", "name": "unknown camera (LDR photo pair)",
                   "width": width, "height": height},
        "optics": {"f_number": 1.8, "focal_length_mm": float(f_px * pitch_um * 1e-3)},
        "sensor": {"pixel_pitch_um": pitch_um, "qe": [0.5, 0.5, 0.5],
                   "wavelength_nm": [610.0, 540.0, 465.0], "full_well_e": 1e4,
                   "conversion_gain_dn_per_e": 0.1, "read_noise_e": 0.0,
                   "dark_current_e_per_s": 0.0, "dsnu_e": 0.0, "prnu": 0.0,
                   "black_level_dn": 0, "adc_bits": 12},
        "gsf": {"model": "exp", "p1": 1.0, "p2": 0.0, "p3": 1.0, "p4": 1.0},
    }, "ldr_pair")


def _linear(path, width: int | None) -> np.ndarray:
    import cv2

    code = read_png(path)
    if code.ndim != 3 or code.dtype != np.uint8:
        raise InputError(f"{path}: expected an 8-bit RGB photo, got {code.dtype} {code.shape}")
    v = decode(code / 255.0, "srgb")
    if width and width < v.shape[1]:
        h = int(round(v.shape[0] * width / v.shape[1]))
        v = cv2.resize(v, (width, h), interpolation=cv2.INTER_AREA)
    return v.astype(np.float64)


def load_pair(flare_path, clear_path, width: int | None = 310) -> tuple[np.ndarray, np.ndarray, dict]:
    """Linear, registered, exposure-matched (flare, clear) arrays and what was done to them."""
    import cv2

    F = _linear(flare_path, width)
    C = _linear(clear_path, None)
    if C.shape[:2] != F.shape[:2]:
        C = cv2.resize(C, (F.shape[1], F.shape[0]), interpolation=cv2.INTER_AREA)
    g1 = np.log(F.mean(axis=2) + 1e-3).astype(np.float32)
    g2 = np.log(C.mean(axis=2) + 1e-3).astype(np.float32)
    (dx, dy), response = cv2.phaseCorrelate(g2, g1)
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    C = cv2.warpAffine(C, M, (C.shape[1], C.shape[0]), flags=cv2.INTER_LINEAR,
                       borderMode=cv2.BORDER_REFLECT)
    ok = (C.max(axis=2) < CLIP) & (F.max(axis=2) < CLIP) & (C.min(axis=2) > 0.01) & \
        (F.min(axis=2) > 0.01)
    if ok.sum() < 100:
        raise InputError(f"{flare_path}: fewer than 100 usable pixels against {clear_path}")
    ratio = float(np.median(F[ok] / C[ok]))
    sources = (C >= CLIP).any(axis=2)
    C = C * ratio
    C[sources] = SOURCE_LEVEL
    info = {"shift_px": [float(dx), float(dy)], "registration_response": float(response),
            "exposure_ratio": ratio, "source_fraction": float(sources.mean()),
            "size": [F.shape[1], F.shape[0]]}
    return F, C, info


def edge_gradient(clear_linear: np.ndarray) -> np.ndarray:
    """The clear shot's edge strength: the Sobel gradient magnitude of its log luminance,
    dilated by 3 x 3 (H x W, float32)."""
    import cv2

    logc = np.log(clear_linear.mean(axis=2) + 1e-3).astype(np.float32)
    grad = np.hypot(cv2.Sobel(logc, cv2.CV_32F, 1, 0), cv2.Sobel(logc, cv2.CV_32F, 0, 1))
    return cv2.dilate(grad, np.ones((3, 3), np.uint8))


def _split_options(prob, cross_fit: bool | None, polar: bool | None) -> None:
    """Set a pair problem's split (``None``: leave the class default)."""
    if cross_fit is not None:
        prob.CROSS_FIT = bool(cross_fit)
    if polar is not None:
        prob.POLAR_SPLIT = bool(polar)


class PairGapProblem(GapProblem):
    """:class:`GapProblem` for an LDR photo pair (see the module docstring)."""

    fit_sweeps, fit_grid = 2, 7
    # small images: keep every optics result of a diagnosis (a few hundred kB each; the
    # combination refits revisit them), up to this many bytes per cache
    OPT_CACHE_BYTES = 128 * 2**20
    FIT_THREADS = 2  # the candidates' independent fits in two threads (GapProblem._map_fits)
    CROSS_FIT = True  # each fit made on both colours of the tiles (simgen.gap.crossfit)
    POLAR_SPLIT = True  # the tiles polar about the sources (simgen.gap.polar)

    def __init__(self, flare_linear: np.ndarray, clear_linear: np.ndarray, snr_floor: float = 3.0,
                 jpeg_noise_codes: float = 1.0, edge_quantile: float = 0.7,
                 edge_grad_max: float | None = None):
        H, W = flare_linear.shape[:2]
        self.radiance = clear_linear
        self.real = flare_linear
        self.camera = Camera(_generic_profile(W, H), gsf=None, effects=[])
        self.exposure_ms = 1.0
        self.snr_floor = snr_floor
        self.sat = 1.0
        self.jpeg_noise_codes = jpeg_noise_codes
        self.sources = (clear_linear >= 1.0).any(axis=2)
        if not self.sources.any():
            raise InputError("gap pair: the clear shot has no clipped light source")
        self.base_sim = self.simulate(self.camera)
        self.mask = self._valid(self.base_sim)
        self.mask &= (clear_linear < 1.0) & (flare_linear < CLIP)
        # edges: where sub-pixel misregistration and the phone's sharpening differ between the
        # two shots (an alignment gap, not glare); keep the smooth (1 - edge_quantile) share,
        # or the pixels of gradient up to edge_grad_max when given (simgen.gap.photo's rule)
        grad = edge_gradient(clear_linear)
        lim = np.quantile(grad, 1 - edge_quantile) if edge_grad_max is None else edge_grad_max
        self.mask &= (grad <= lim)[:, :, None]
        if self.mask.sum() < 100:
            raise InputError(f"gap pair: only {int(self.mask.sum())} valid pixels")

    def simulate(self, camera: Camera) -> np.ndarray:
        return np.clip(self.optical(camera), 0.0, self.sat)

    def _polar(self) -> tuple:
        """:func:`simgen.gap.polar.polar_tiles` of the current sources (cached)."""
        from simgen.gap.polar import polar_tiles

        hit = self.__dict__.get("_polar_of")
        if hit is None or hit[0] is not self.sources:
            hit = self._polar_of = (self.sources, *polar_tiles(self.sources))
        return hit[1], hit[2]

    def tiles(self) -> np.ndarray:
        """With ``POLAR_SPLIT``: the polar tiles about the sources (:mod:`simgen.gap.polar`)."""
        return self._polar()[0] if self.POLAR_SPLIT else super().tiles()

    def tile_colour(self) -> np.ndarray:
        """With ``POLAR_SPLIT``: the colours of the polar tiles (:mod:`simgen.gap.polar`)."""
        return self._polar()[1] if self.POLAR_SPLIT else super().tile_colour()

    def noise_draws(self) -> list:
        """Noisy "flare shots" of the simulator: quantisation and JPEG noise in code values
        (:meth:`noise_sigma`), through the sRGB decoding."""
        if getattr(self, "_draws", None) is None:
            rng = np.random.default_rng(2**20)
            sig = self.noise_sigma(self.base_sim)
            self._draws = [np.clip(self.base_sim + sig * rng.standard_normal(sig.shape), 0, 1)
                           for _ in range(self.noise_draw_count)]
        return self._draws

    def noise_sigma(self, mean: np.ndarray) -> np.ndarray:
        """Quantisation (1/sqrt(12) code) plus JPEG noise, through d(decode)/dE of sRGB."""
        from simgen.camera.transfer import encode

        e = encode(np.clip(mean, 0, 1), "srgb")
        dv_de = np.where(e <= 0.04045, 1 / 12.92,
                         2.4 / 1.055 * ((e + 0.055) / 1.055) ** 1.4)
        sigma_e = np.hypot(1 / np.sqrt(12), self.jpeg_noise_codes) / 255.0
        return dv_de * sigma_e

    def spike_directions(self) -> dict:
        """Orientation and count of streaks from the angular distribution of the excess light
        (flare - clear) around the sources: the best comb of ``n`` equally spaced spikes."""
        from scipy import ndimage

        d = np.clip(self.real - self.base_sim, 0, None).mean(axis=2)
        dist = ndimage.distance_transform_edt(~self.sources)
        lab, n = ndimage.label(self.sources)
        H, W = d.shape
        yy, xx = np.mgrid[:H, :W]
        hist = np.zeros(360)
        sizes = ndimage.sum(np.ones_like(d), lab, index=np.arange(1, n + 1))
        for i in np.argsort(sizes)[::-1][:5]:  # the five largest sources
            cy, cx = ndimage.center_of_mass(lab == i + 1)
            r = np.hypot(yy - cy, xx - cx)
            ring = (dist > 6) & (r < 0.5 * max(H, W))
            phi = (np.degrees(np.arctan2(yy - cy, xx - cx)) % 360).astype(int)
            hist += np.bincount(phi[ring], weights=(d * r)[ring], minlength=360)[:360]
        hist = hist - np.median(hist)
        best = {"spikes": 0, "rotation_deg": 0.0, "contrast": 0.0}
        for spikes in (4, 6, 8, 10, 12):
            period = 360 // spikes
            comb = [sum(hist[(rot + k * period) % 360] for k in range(spikes)) / spikes
                    for rot in range(period)]
            rot = int(np.argmax(comb))
            contrast = float(comb[rot] / (np.abs(hist).mean() + 1e-12))
            if contrast > best["contrast"] * 1.15:
                best = {"spikes": spikes, "rotation_deg": float(rot), "contrast": contrast}
        return best

    def initial_guess(self, name: str):
        if name != "starburst":
            return super().initial_guess(name)
        sd = self.spike_directions()
        if sd["spikes"] == 0:
            return {}, set()
        # even blade counts give one spike per blade (starburst_kernel)
        return ({"blades": sd["spikes"], "rotation_deg": sd["rotation_deg"], "falloff": 1.0},
                {"blades"})
