"""The camera model: scene radiance -> the image a camera records (DESIGN.md, "Order of the
camera model").

radiance -> [radiance effects] -> optics (full-size GSF convolution, :mod:`simgen.camera.convolve`)
-> [irradiance effects, e.g. vignetting, ghosts] -> exposure (photons, :mod:`simgen.camera.sensor`)
-> electrons (spectral QE x CFA over the upsampled spectrum, PRNU; optional Bayer mosaic) ->
shot noise, dark current -> [electron effects, e.g. blooming] -> full-well clip (charge) -> DSNU,
read noise -> [readout effects, e.g. row/column offsets, extra read noise, gain mismatch] -> K,
black level, ADC -> black-level subtraction -> white-level clip -> (demosaic, white balance,
colour-correction matrix) -> transfer function -> quantisation.

Glare happens before saturation. One exposure sweep = one convolution (:meth:`Camera.sweep`).

``ideal=True`` gives exactly ``min(M (L conv g), saturation_dn)`` per camera channel, with
``M = raw_response`` (DN per unit Rec.709 radiance, :mod:`simgen.camera.spectral`; diagonal
``k_c`` for the narrow-band model) -- no noise, fixed pattern, CFA, white balance, CCM,
quantisation or effect; a mono sensor has one row (its channels' contributions add up).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

from simgen.camera.cfa import demosaic_rows, mosaic
from simgen.camera.convolve import Convolver
from simgen.camera.effects import EffectContext, resolve
from simgen.camera.gsf import GSF, ParametricGSF
from simgen.camera.memory import small_pages
from simgen.camera.profile import CameraProfile
from simgen.camera.sensor import electrons_to_dn, fixed_patterns, read_dn, read_out, simulate_charge
from simgen.camera.spectral import electrons_per_unit_radiance
from simgen.camera.transfer import check_bits, encode_dn, quantise
from simgen.errors import InputError
from simgen.io.exr import validate_radiance
from simgen.versions import package_versions


@dataclass
class CameraCapture:
    """The result of one camera exposure (a dataset's capture on disk is
    :class:`simgen.dataset.reader.Capture`).

    ``linear``: float32 DN above black (H x W x 3); ``encoded``: float32 in [0, 1] after the TF
    (quantised unless ideal); ``code``: integer codes (uint8 / uint16); ``raw``: uint16 DN with
    black level (H x W mosaic for CFA sensors, else H x W x C); ``saturated``: H x W bool;
    ``meta``: the sidecar dictionary.

    For a quantised capture ``encoded`` is ``code / (2**bits - 1)`` (float32), made from
    ``code`` when first read (pass None): a sweep that keeps only codes or linear values (the
    dataset writer reads ``linear``) does not hold a second float copy of every frame."""

    linear: np.ndarray
    _encoded: np.ndarray | None
    code: np.ndarray | None
    raw: np.ndarray
    saturated: np.ndarray
    meta: dict

    @property
    def encoded(self) -> np.ndarray:
        if self._encoded is None:
            enc = self.code.astype(np.float32)
            enc *= np.float32(1.0 / (2 ** int(self.meta["bits"]) - 1))
            self._encoded = enc
        return self._encoded


PROCESS_ROWS = 256  # rows per band of :meth:`Camera._process_bands` (even: the Bayer phase)
SWEEP_THREADS = int(os.environ.get("SIMGEN_SWEEP_THREADS", min(2, os.cpu_count() or 1)))


def _seed_for(seed: int, exposure_ms: float) -> np.random.SeedSequence:
    return np.random.SeedSequence([int(seed), int(round(exposure_ms * 1e6))])


RADIANCE_INPUTS = ("rec709", "camera")


class Camera:
    """A camera instance: a profile, a GSF (default the profile's) and effects (default the
    profile's ``[[effects]]``; pass ``effects=[]`` for none).

    ``radiance_input``: what the radiance images given to it are. ``"rec709"`` (default):
    linear Rec.709 in the cd/m^2 scale, upsampled to a spectrum (:mod:`simgen.camera.spectral`).
    ``"camera"``: **camera-native radiance**, one plane per sensor channel, ``n_k = e_k / w_k``
    with ``e_k`` the electrons of channel ``k`` and ``w_k`` those of a neutral (D65, ``Y = 1``)
    radiance: made from a multispectral render by :meth:`native_from_bands` (the true spectra
    integrated against the curves, no upsampling) or from Rec.709 by :meth:`native_from_rgb`
    (the upsampling, as the default mode). Then ``raw_response`` is diagonal (``K w_k``) and
    everything after it (noise, CFA, white balance, CCM) is the same. :meth:`for_bands` gives
    that camera.

    Where the GSF acts then: on the camera channels, after the band projection. Both are
    linear, so for an achromatic GSF the order is exact (``Q (L conv g) = (Q L) conv g``, per
    pixel ``Q``); a chromatic GSF (one per R, G, B channel) is the PSF of each camera channel,
    so applying it to camera channel ``k`` is its definition (the Rec.709 mode applies it to
    the Rec.709 channels, an approximation)."""

    def __init__(self, profile: CameraProfile, gsf: GSF | None = None, effects=None,
                 convolver: Convolver | None = None, radiance_input: str = "rec709"):
        if radiance_input not in RADIANCE_INPUTS:
            raise InputError(f"radiance_input = {radiance_input!r} (one of "
                             f"{', '.join(RADIANCE_INPUTS)})")
        if radiance_input == "camera" and profile.sensor.spectral is None:
            raise InputError(f"camera {profile.id}: camera-native radiance (from multispectral "
                             "bands) needs the profile's [sensor.spectral] curves")
        self.radiance_input = radiance_input
        self.profile = profile
        self.gsf = profile.gsf if gsf is None else gsf
        specs = profile.effects if effects is None else effects
        self.effects = []
        for spec in specs:
            name, values = (spec, {}) if isinstance(spec, str) else spec
            eff, params = resolve(name, values)
            self.effects.append((eff, params))
        self.convolver = convolver or Convolver()
        self._fpn: dict = {}

    # -- helpers ---------------------------------------------------------------------------
    @property
    def white_level_dn(self) -> float:
        """The white level of this camera's captures (DN above black): the sensor's
        :attr:`~simgen.camera.sensor.SensorParams.saturation_dn` with the spread and gain of its
        readout effects (row / column offsets, extra read noise and gain mismatch act after
        the full-well clip, so a pixel at full well reads ``g K (FW + n)`` with their spread in
        ``n``): without readout effects exactly the sensor's."""
        sig2, gain = 0.0, 1.0
        for eff, params in self.effects:
            if eff.stage == "readout" and eff.margin is not None:
                sd, g = eff.margin(**params)
                sig2 += float(sd) ** 2
                gain *= float(g)
        s = self.profile.sensor
        return s.saturation_dn if sig2 == 0.0 and gain == 1.0 else \
            s.white_level_dn(math.sqrt(sig2), gain)

    def context(self, height: int, width: int) -> EffectContext:
        p = self.profile
        return EffectContext(width=width, height=height, focal_length_px=p.focal_length_px(width),
                             wavelength_nm=p.sensor.wavelength_nm, full_well_e=p.sensor.full_well_e,
                             pixel_scale=self.gsf.pixel_scale(width))

    def raw_response(self, exposure_ms: float) -> np.ndarray:
        """Noise-free mean DN of each sensor channel per unit Rec.709 channel radiance, on axis
        (channels x 3: 3 x 3, or 1 x 3 for a mono sensor): ``K P`` with ``P`` from
        :func:`simgen.camera.spectral.electrons_per_unit_radiance` (diagonal for the
        narrow-band model)."""
        s = self.profile.sensor
        p = electrons_per_unit_radiance(s, self.profile.f_number, exposure_ms * 1e-3)
        if self.radiance_input == "camera":  # camera-native input: n_k = e_k / w_k
            w = p.sum(axis=1)
            p = np.full((1, 3), w[0] / 3.0) if s.mono else np.diag(w)
        return s.conversion_gain_dn_per_e * p

    # -- camera-native radiance (multispectral input) --------------------------------------
    def for_bands(self) -> Camera:
        """This camera (same profile, GSF, effects and convolver) taking camera-native radiance
        (:meth:`native_from_bands`, :meth:`native_from_rgb`)."""
        return Camera(self.profile, gsf=self.gsf,
                      effects=[(e.name, dict(p)) for e, p in self.effects],
                      convolver=self.convolver, radiance_input="camera")

    def _native_weights(self) -> tuple[np.ndarray, np.ndarray]:
        """``(P_1, w)``: electrons per unit Rec.709 radiance at 1 s and their row sums."""
        p1 = electrons_per_unit_radiance(self.profile.sensor, self.profile.f_number, 1.0)
        return p1, p1.sum(axis=1)

    def native_from_bands(self, bands: np.ndarray, centres_nm) -> np.ndarray:
        """Camera-native radiance (float32 H x W x 3) of a multispectral radiance ``bands``
        (H x W x N, the band values of :mod:`simgen.render.bands` at ``centres_nm``): ``n_k =
        sum_j Q_kj b_j / w_k`` (:func:`simgen.camera.spectral.electrons_per_unit_band`). A mono
        sensor's one plane is replicated (its three inputs add up to it in :meth:`capture`)."""
        from simgen.camera.spectral import electrons_per_unit_band

        b = np.asarray(bands)
        if b.ndim != 3 or b.shape[2] != len(centres_nm):
            raise InputError(f"bands: expected H x W x {len(centres_nm)}, got {b.shape}")
        _, w = self._native_weights()
        q = electrons_per_unit_band(self.profile.sensor, self.profile.f_number, 1.0,
                                    centres_nm) / w[:, None]
        out = b.reshape(-1, b.shape[2]).astype(np.float64) @ q.T
        return self._native_planes(out.reshape(b.shape[0], b.shape[1], -1))

    def native_from_rgb(self, rgb: np.ndarray) -> np.ndarray:
        """Camera-native radiance (float32 H x W x 3) of a Rec.709 radiance, through the
        spectral upsampling (the same electrons as the ``rec709`` mode gives it)."""
        p1, w = self._native_weights()
        a = np.asarray(rgb, np.float64)
        out = a.reshape(-1, 3) @ (p1 / w[:, None]).T
        return self._native_planes(out.reshape(a.shape[0], a.shape[1], -1))

    def _native_planes(self, n: np.ndarray) -> np.ndarray:
        if self.profile.sensor.mono:
            n = np.repeat(n[:, :, :1], 3, axis=2)
        return n.astype(np.float32)

    def dn_per_unit_radiance(self, exposure_ms: float) -> np.ndarray:
        """Noise-free mean DN per unit radiance, on axis, per channel (R, G, B): for spectral
        sensitivities the response of each sensor channel to a neutral (D65-white, ``Y = 1``)
        radiance (the row sums of :meth:`raw_response`); for the narrow-band model the
        response to each channel's own radiance; for a mono sensor the contribution of each
        Rec.709 channel (they add up)."""
        m = self.raw_response(exposure_ms)
        if self.profile.sensor.mono:
            return m[0]
        return m.sum(axis=1) if self.profile.sensor.spectral is not None else np.diag(m).copy()

    def raw_mean(self, optical: np.ndarray, exposure_ms: float) -> np.ndarray:
        """Noise-free mean DN of each sensor channel, before any clip (H x W x channels)."""
        return optical @ self.raw_response(exposure_ms).T

    def _active(self, stage, ideal, glare_free):
        if ideal:
            return []
        return [(e, p) for e, p in self.effects if e.stage == stage
                and not (glare_free and e.is_glare)]

    def effective_gsf(self, height: int, width: int, glare_free=False, ideal=False) -> GSF:
        if glare_free:
            return ParametricGSF.delta()
        g = self.gsf
        ctx = self.context(height, width)
        for eff, params in self._active("gsf", ideal, glare_free):
            g = eff.apply(g, ctx, **params)
        return g

    # -- stages ----------------------------------------------------------------------------
    @small_pages()
    def optical_image(self, radiance: np.ndarray, glare_free: bool = False, ideal: bool = False
                      ) -> np.ndarray:
        """Sensor-plane image in radiance units: ``L conv g`` plus optical effects (float64)."""
        validate_radiance(radiance, "radiance", channels=3)
        H, W, _ = radiance.shape
        ctx = self.context(H, W)
        effects = self._active("radiance", ideal, glare_free)
        # without radiance effects the convolver converts to float64 band by band (exact)
        img = radiance.astype(np.float64, copy=False) if effects else radiance
        for eff, params in effects:
            img = eff.apply(img, ctx, **params)
        img = self.convolver(img, self.effective_gsf(H, W, glare_free, ideal))  # a new array
        for eff, params in self._active("irradiance", ideal, glare_free):
            img = eff.apply(img, ctx, **params)
        return np.clip(img, 0.0, None, out=img)  # FFT round-off can give -1e-12 next to zeros

    @small_pages()
    def capture(self, optical: np.ndarray, exposure_ms: float, *, tf: str | None = None,
                bits: int | None = None, seed: int = 0, ideal: bool = False,
                glare_free: bool = False, white_balance=None, tf_params: dict | None = None,
                frame: int = 0) -> CameraCapture:
        """Expose a sensor-plane image (from :meth:`optical_image`) for ``exposure_ms``.

        ``white_balance``: None (the profile's gains and CCM), "none" (the demosaiced camera
        RGB: no gains, no CCM), or 3 gains (with the profile's CCM). ``frame``: the index in a
        sequence (electron-stage effects that vary in time read it, e.g. PWM flicker).
        """
        p, s = self.profile, self.profile.sensor
        if not (exposure_ms > 0 and np.isfinite(exposure_ms)):
            raise InputError(f"exposure_ms = {exposure_ms} must be a positive number")
        tf = p.tf if tf is None else tf
        bits = check_bits(p.bits if bits is None else bits, "bits")
        tfp = dict(p.tf_params_for(tf), **(tf_params or {}))
        H, W, _ = optical.shape
        m_dn = self.raw_response(exposure_ms)
        k = self.dn_per_unit_radiance(exposure_ms)
        sat = self.white_level_dn
        t_s = exposure_ms * 1e-3

        ccm = None
        if ideal:
            lin = self.raw_mean(optical, exposure_ms)
            if s.mono:
                lin = np.repeat(lin, 3, axis=2)
            lin = np.minimum(lin, sat)
            saturated = (lin >= sat).any(axis=2)
            raw = np.rint(lin + s.black_level_dn).clip(0, s.max_dn).astype(np.uint16)
            gains = np.ones(3)
            white = sat
        else:
            p_e = (m_dn / s.conversion_gain_dn_per_e).astype(np.float32)

            def mean_rows(r0: int, r1: int) -> np.ndarray:  # mean photo-electrons of rows
                if s.cfa:  # from an even row: the mosaic's phase
                    return mosaic(optical[r0 - r0 % 2:r1], s.cfa, matrix=p_e,
                                  dtype=np.float32)[r0 % 2:]
                if s.mono:
                    return (optical[r0:r1] @ p_e[0].astype(np.float64)).astype(np.float32)
                return (optical[r0:r1] @ p_e.T.astype(np.float64)).astype(np.float32)

            key = (H, W) if s.cfa or s.mono else (H, W, p_e.shape[0])
            if key not in self._fpn:
                self._fpn = {key: fixed_patterns(s, key)}
            rng = np.random.default_rng(_seed_for(seed, exposure_ms))
            effects = self._active("electrons", ideal, glare_free)
            readout = self._active("readout", ideal, glare_free)
            if not effects and not readout:  # the noise drawn a few rows at a time (same values)
                dn = read_dn(mean_rows, key, s, t_s, rng, self._fpn[key])
            else:
                e = simulate_charge(mean_rows(0, H), s, t_s, rng, self._fpn[key])
                ctx = self.context(H, W)
                ctx.extra.update(exposure_ms=float(exposure_ms), noisy=True, seed=int(seed),
                                 frame=int(frame))
                for eff, params in effects:
                    e = eff.apply(e, ctx, **params)
                e = read_out(e, s, rng, self._fpn[key])  # full-well clip, then DSNU + read noise
                for eff, params in readout:  # offsets and noise of the readout chain
                    e = eff.apply(e, ctx, **params)
                dn = electrons_to_dn(np.asarray(e, np.float32), s)
                del e
            raw = dn.astype(np.uint16)
            above = dn
            above -= np.float32(s.black_level_dn)
            # the white level: every sample at or above it is saturated and clipped to it
            sat_sites = above >= sat
            np.clip(above, 0.0, sat, out=above)
            saturated = sat_sites.any(axis=2) if above.ndim == 3 else sat_sites
            gains, ccm = self._colour(white_balance)
            lin, code, white = self._process_bands(above, gains, ccm, tf, tfp, bits)

        if ideal:
            lin32 = lin.astype(np.float32, copy=False)
            enc = encode_dn(lin32, sat, tf, **tfp)
            code = quantise(enc, bits)
        else:
            lin32, enc = lin, None  # encoded: from the codes when read (CameraCapture)
        meta = {
            "camera": p.id,
            "camera_name": p.name,
            "profile": p.path,
            "exposure_ms": float(exposure_ms),
            "seed": int(seed),
            "fpn_seed": int(s.fpn_seed),
            "ideal": bool(ideal),
            "glare_free": bool(glare_free),
            "gsf": self.effective_gsf(H, W, glare_free, ideal).to_table()
            if not self.gsf.model == "kernel" else self.gsf.to_table(),
            "effects": [] if ideal else [{"name": e.name, **prm} for e, prm in self.effects
                                         if not (glare_free and e.is_glare)],
            "tf": tf,
            "tf_params": tfp,
            "bits": bits,
            "dn_per_unit_radiance": [float(v) for v in k],
            "saturation_dn": float(sat),
            "black_level_dn": float(s.black_level_dn),
            "white_balance_gains": [float(v) for v in gains],
            "ccm": None if ccm is None else np.asarray(ccm).tolist(),
            "linear_white_dn": [float(white)] * 3,
            "raw_response_dn": [[float(v) for v in r] for r in m_dn],
            "radiance_input": self.radiance_input,
            "saturated_fraction": float(saturated.mean()),
            "shape": [H, W, 3],
            "versions": package_versions(),
        }
        return CameraCapture(lin32, None if enc is None else enc.astype(np.float32, copy=False),
                             code, raw, saturated, meta)

    def _process_bands(self, above: np.ndarray, gains, ccm, tf: str, tfp: dict, bits: int):
        """The samples above black (clipped to the white level) -> (linear float32 H x W x 3,
        integer codes, linear white level): demosaicing (CFA sensors; then clipped to the white
        level: interpolation over- and undershoots next to clipped sources, Menon down to -4e3
        DN, which an ISP clips, and so do we), white balance and CCM
        (:func:`colour_process`), the transfer function and quantisation.

        Done in bands of :data:`PROCESS_ROWS` rows (:func:`simgen.camera.cfa.demosaic_rows` for
        the CFA), every step per pixel, so the values equal the whole frame's while each
        band's temporaries stay in cache (and in memory the allocator reuses: no page faults
        for a frame's worth of temporaries per step)."""
        p, s = self.profile, self.profile.sensor
        sat = self.white_level_dn
        H, W = above.shape[:2]
        lin = np.empty((H, W, 3), np.float32)
        code = np.empty((H, W, 3), np.uint8 if bits == 8 else np.uint16)
        white = float(sat)
        for y0 in range(0, H, PROCESS_ROWS):
            y1 = min(H, y0 + PROCESS_ROWS)
            if s.cfa:
                part = demosaic_rows(above, y0, y1, s.cfa, p.demosaic)
                np.clip(part, 0.0, sat, out=part)
            elif s.mono:
                part = np.repeat(above[y0:y1, :, None], 3, axis=2)
            else:
                part = above[y0:y1]
            part, white = colour_process(part, gains, ccm, sat)
            lin[y0:y1] = part
            code[y0:y1] = quantise(encode_dn(lin[y0:y1], sat, tf, **tfp), bits, overwrite=True)
        return lin, code, white

    @small_pages()
    def mean_linear(self, optical: np.ndarray, exposure_ms: float, glare_free: bool = False,
                    frame: int = 0) -> np.ndarray:
        """Noise-free expected DN above black (float64, H x W x 3): the camera model with its
        effects (electron stage, full-well clip, then the readout stage's fixed offsets and gain;
        its temporal noise has mean 0) and the white-level clip, but without noise, fixed
        patterns, CFA, white balance or quantisation. A mono sensor's sum is replicated."""
        s = self.profile.sensor
        e = self.raw_mean(optical, exposure_ms) / s.conversion_gain_dn_per_e
        if s.mono:
            e = e[:, :, 0]
        e = e + s.dark_current_e_per_s * exposure_ms * 1e-3
        ctx = self.context(optical.shape[0], optical.shape[1])
        ctx.extra.update(exposure_ms=float(exposure_ms), noisy=False, frame=int(frame))
        for eff, params in self._active("electrons", False, glare_free):
            e = eff.apply(e, ctx, **params)
        e = np.clip(e, None, s.full_well_e)
        for eff, params in self._active("readout", False, glare_free):
            e = eff.apply(e, ctx, **params)
        dn = np.minimum(e * s.conversion_gain_dn_per_e, self.white_level_dn)
        return np.repeat(dn[:, :, None], 3, axis=2) if s.mono else dn

    def expected_linear(self, optical: np.ndarray, exposure_ms: float, glare_free: bool = False,
                        white_balance=None) -> np.ndarray:
        """The expected linear capture (float32 DN above black, H x W x 3) in the colour space
        of :meth:`capture`'s ``linear``: :meth:`mean_linear` (no shot/dark/read noise, no fixed
        pattern, no CFA, no quantisation; dark-current mean, electron effects and clips kept)
        processed as a capture is (:func:`colour_process`: white balance, white clip, CCM). The
        noise-free counterpart of a capture."""
        gains, ccm = self._colour(white_balance)
        mean = self.mean_linear(optical, exposure_ms, glare_free=glare_free)
        lin, _ = colour_process(mean.astype(np.float32), gains, ccm,
                                self.white_level_dn)
        return lin.astype(np.float32, copy=False)

    def unclipped_linear(self, optical: np.ndarray, exposure_ms: float) -> np.ndarray:
        """The radiance part of :meth:`expected_linear` without any clip (float64 H x W x 3, DN
        in the capture's linear colour space): the noise-free raw response (:meth:`raw_mean`;
        a mono sensor's sum replicated), white balance and CCM, but no dark-current mean, no
        electron or readout effects and no full-well, white or output clip. What a clipped
        pixel would have read on an unbounded sensor: the true radiance of saturated sources in
        DN."""
        raw = self.raw_mean(optical, exposure_ms).astype(np.float64)
        if self.profile.sensor.mono:
            return np.repeat(raw[:, :, :1], 3, axis=2)
        gains, ccm = self._colour(None)
        out = raw * gains[None, None, :]
        return out if ccm is None else out @ ccm.T

    def _colour(self, white_balance) -> tuple[np.ndarray, np.ndarray | None]:
        """White-balance gains and CCM: None gives the profile's; "none" the demosaiced camera
        RGB (no gains, no CCM); 3 gains replace the profile's gains (its CCM kept)."""
        ccm = None if self.profile.ccm is None else np.asarray(self.profile.ccm, np.float64)
        if white_balance is None:
            wb = self.profile.white_balance
            if wb != "given":
                return np.ones(3), None
            return np.asarray(self.profile.wb_gains, float), ccm
        if isinstance(white_balance, str):
            if white_balance != "none":
                raise InputError(f"white_balance = {white_balance!r} (none or 3 gains)")
            return np.ones(3), None
        g = np.asarray(white_balance, dtype=np.float64)
        if g.shape != (3,) or not np.all(np.isfinite(g)) or np.any(g <= 0):
            raise InputError(f"white_balance gains {white_balance!r} must be 3 positive numbers")
        return g, ccm

    # -- conveniences ----------------------------------------------------------------------
    def expose(self, radiance: np.ndarray, exposure_ms: float, *, glare_free: bool = False,
               ideal: bool = False, **kw) -> CameraCapture:
        optical = self.optical_image(radiance, glare_free=glare_free, ideal=ideal)
        return self.capture(optical, exposure_ms, ideal=ideal, glare_free=glare_free, **kw)

    @small_pages()
    def sweep(self, radiance: np.ndarray, exposures_ms, *, glare_free: bool = False,
              ideal: bool = False, threads: int | None = None, **kw) -> list[CameraCapture]:
        """Many exposures of one radiance map with a single optics pass.

        The captures after the first run ``threads`` at a time (default ``SIMGEN_SWEEP_THREADS``,
        else 2; numpy, OpenCV and the noise draw release the GIL). Each capture is seeded by
        (seed, exposure) and only reads the optical image and the fixed patterns the first one
        builds, so the captures do not depend on the thread count."""
        optical = self.optical_image(radiance, glare_free=glare_free, ideal=ideal)
        times = list(exposures_ms)

        def one(t):
            return self.capture(optical, t, ideal=ideal, glare_free=glare_free, **kw)

        n = SWEEP_THREADS if threads is None else int(threads)
        if n <= 1 or len(times) <= 2:
            return [one(t) for t in times]
        from concurrent.futures import ThreadPoolExecutor

        first = one(times[0])  # builds the fixed-pattern cache before the threads read it
        with ThreadPoolExecutor(n) as pool:
            return [first, *pool.map(one, times[1:])]


def colour_process(lin: np.ndarray, gains, ccm, sat: float) -> tuple[np.ndarray, float]:
    """White balance, white clip, colour correction of demosaiced camera RGB (DN, clipped to
    ``[0, sat]``) -> (linear output, its white level in DN).

    The gains multiply each channel; the result is clipped at ``min(gains) * sat``, the level
    every channel of a pixel saturated in all channels reaches, so saturated highlights stay
    neutral (dcraw's highlight clipping, ``-H 0``: D. Coffin, dcraw.c, ``scale_colors``); then
    the CCM (white preserving: ``ccm @ 1 = 1``) maps to linear Rec.709 and the result is clipped
    to ``[0, white]`` (the output range). Without gains and CCM the input is returned."""
    gains = np.asarray(gains, np.float64)
    if ccm is None and np.all(gains == 1.0):
        return lin, float(sat)
    import cv2

    white = float(sat * gains.min())
    # per-channel gains with OpenCV (bit-equal to the float32 product; numpy's broadcast over
    # a last axis of 3 is ~4x slower)
    out = cv2.multiply(np.ascontiguousarray(lin, np.float32),
                       tuple(float(v) for v in gains.astype(np.float32)) + (0.0,))
    np.minimum(out, np.float32(white), out=out)
    if ccm is not None:
        out = out @ np.asarray(ccm, np.float32).T
        np.clip(out, 0.0, white, out=out)
    return out, white


def expose(radiance: np.ndarray, profile: CameraProfile, exposure_ms: float, *,
           gsf: GSF | None = None, tf: str | None = None, bits: int | None = None, effects=None,
           ideal: bool = False, glare_free: bool = False, seed: int = 0, white_balance=None,
           tf_params: dict | None = None) -> CameraCapture:
    """One capture of ``radiance`` (H x W x 3, cd/m^2-scaled linear Rec.709) by ``profile``."""
    cam = Camera(profile, gsf=gsf, effects=effects)
    return cam.expose(radiance, exposure_ms, glare_free=glare_free, ideal=ideal, tf=tf, bits=bits,
                      seed=seed, white_balance=white_balance, tf_params=tf_params)
