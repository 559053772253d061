"""Image sensor after the EMVA 1288 linear camera model (EMVA Standard 1288, Release 4.0, 2021).

Per pixel and exposure (EMVA 1288 eqs. (1)-(9)):

* photons ``mu_p`` from sensor-plane irradiance (:func:`photons_per_pixel`);
* photo-electrons ``mu_e = eta * mu_p`` (quantum efficiency ``eta``, times the PRNU gain pattern);
* dark signal ``mu_d = dark_current_e_per_s * t + DSNU offset pattern`` (electrons);
* shot noise: the electron count is Poisson-distributed, applied **once** to photo-electrons plus
  dark-current electrons;
* full-well clip of the collected charge (before readout: full well is a charge limit), then
  DSNU offset and read noise; digital number ``y = K * electrons + black_level``; ADC rounding
  to integers (quantisation noise ``sigma_q^2 = 1/12`` DN^2) and clip to ``[0, 2**bits - 1]``.

So ``mu_y = K (mu_d + eta mu_p) + black`` and ``sigma_y^2 = K^2 (sigma_d^2 + mu_e) + 1/12``, the
photon-transfer relation that :mod:`tests` recover with the EMVA 1288 reference implementation.

Photometry (the luminance-to-photon conversion, :func:`photons_per_pixel`): image-plane
illuminance of a distant object ``E_v = pi * L / (4 N^2)`` times the optics (the GSF carries the
lens transmission, its sum; vignetting is an effect), the camera equation of ISO 12232:2019 /
Ray, *Applied Photographic Optics* (3rd ed., 2002, eq. 12.6) without the ``cos^4`` term. One
lumen at 555 nm is 1/683 W (SI definition of the candela, BIPM SI Brochure 9th ed., 2019); a
photon carries ``h c / lambda``. Each channel of the Rec.709 radiance is converted at the
channel's effective wavelength ``lambda_c`` (an approximation that ignores the shape of V(lambda)
across the band; the channel's quantum efficiency absorbs the rest).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass

import numpy as np

H_PLANCK = 6.62607015e-34  # J s (exact, SI 2019)
C_LIGHT = 299792458.0  # m/s (exact)
K_M = 683.0  # lm/W at 540 THz (~555 nm), SI definition of the candela
NOISE_BANDS = 4  # row bands of the noise draw (fixed: part of the noise stream's definition)
WHITE_LEVEL_SIGMAS = 6.0  # white level this many readout sigmas below the full-well reading
NOISE_THREADS = int(os.environ.get("SIMGEN_NOISE_THREADS", os.cpu_count() or 1))


@dataclass(frozen=True)
class SensorParams:
    """EMVA 1288 parameters of one sensor (units in the names)."""

    pixel_pitch_um: float
    qe: tuple  # quantum efficiency per channel (R, G, B) at the effective wavelengths
    wavelength_nm: tuple  # effective wavelength per channel (R, G, B)
    full_well_e: float
    conversion_gain_dn_per_e: float  # K
    read_noise_e: float  # sigma_d (temporal dark noise)
    dark_current_e_per_s: float
    dsnu_e: float  # spatial std of the dark offset pattern
    prnu: float  # spatial relative std of the gain pattern (0.01 = 1 %)
    black_level_dn: float
    adc_bits: int
    cfa: str | None = None  # None/"none" (one full-resolution sample per channel) or "RGGB" etc.
    mono: bool = False
    fpn_seed: int = 0  # seeds the DSNU/PRNU patterns of this camera instance
    spectral: object = None  # simgen.camera.spectral.SpectralResponse, or None: narrow-band qe

    @property
    def max_dn(self) -> int:
        return 2 ** int(self.adc_bits) - 1

    @property
    def saturation_dn(self) -> float:
        """The white level: the largest signal above black (DN) a capture keeps; every sample at
        or above it is saturated and clipped to it.

        Rule: ``min(K (FW - z sigma), max_dn - black)`` with ``sigma = hypot(sigma_d, DSNU)`` and
        ``z = WHITE_LEVEL_SIGMAS`` (6). A pixel at full well reads ``K (FW + n)`` with ``n`` the
        readout noise and offset (std ``sigma``, after the full-well clip), so it stays at or
        above the white level with probability ``Phi(6) = 1 - 1e-9`` (0.02 misses in a 24 MP
        frame saturated all over; ``z = 4`` would leave ~800): the saturated reading lies above
        it and the mask stays right, for 0.1-0.2 % of the range. Raw converters likewise clip
        at a white level below the sensor's maximum (the DNG ``WhiteLevel`` tag, Adobe DNG
        Specification 1.6, 2021; dcraw's ``maximum``, lowered to where saturated pixels
        really reach)."""
        return self.white_level_dn()

    def white_level_dn(self, extra_sigma_e: float = 0.0, gain: float = 1.0) -> float:
        """:attr:`saturation_dn` for a readout with ``extra_sigma_e`` electrons rms more spread
        (row / column offsets, extra read noise: added in quadrature) and its conversion gain
        times ``gain``: ``min(gain K (FW - z hypot(sigma_d, DSNU, extra)), max_dn - black)``,
        the same ``Phi(z)`` guarantee for the saturated reading."""
        sigma = math.hypot(self.read_noise_e, self.dsnu_e, extra_sigma_e)
        fw = gain * self.conversion_gain_dn_per_e * max(
            self.full_well_e - WHITE_LEVEL_SIGMAS * sigma, 0.0)
        return float(min(fw, self.max_dn - self.black_level_dn))


def photons_per_unit_radiance(pixel_pitch_um: float, f_number: float, exposure_s: float,
                              wavelength_nm) -> np.ndarray:
    """Photons per pixel per unit channel radiance (1 cd/m^2-equivalent) on the optical axis.

    ``mu_p = (pi / (4 N^2)) * L * A_pixel * t * lambda / (K_m h c)``; see the module docstring for
    the sources. ``wavelength_nm`` may be a sequence (one value per channel).
    """
    area_m2 = (pixel_pitch_um * 1e-6) ** 2
    lam = np.asarray(wavelength_nm, dtype=np.float64) * 1e-9
    photons_per_lumen_s = lam / (K_M * H_PLANCK * C_LIGHT)
    return math.pi / (4.0 * f_number**2) * area_m2 * exposure_s * photons_per_lumen_s


def fixed_patterns(params: SensorParams, shape: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """DSNU offset (electrons) and PRNU gain (around 1) patterns, seeded per camera instance
    (float32)."""
    rng = np.random.default_rng(np.random.SeedSequence([int(params.fpn_seed), 1288]))
    dsnu = params.dsnu_e * rng.standard_normal(shape)
    prnu = 1.0 + params.prnu * rng.standard_normal(shape)
    return dsnu.astype(np.float32), np.clip(prnu, 0.0, None).astype(np.float32)


def _bands(shape) -> tuple[int, np.ndarray]:
    """Row bands of a noise draw: the count depends on the shape only, never on the machine, so
    the same seed gives the same bytes everywhere."""
    n = max(1, min(NOISE_BANDS, shape[0] // 64)) if len(shape) >= 2 else 1
    return n, np.linspace(0, shape[0], n + 1).astype(int)


def _run_bands(n: int, band) -> None:
    if n == 1:
        band(0)
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(min(n, NOISE_THREADS)) as pool:
        list(pool.map(band, range(n)))


CHUNK_SAMPLES = 1 << 16  # samples per step within a band (whole rows): temporaries in cache


def chunk_rows(shape) -> int:
    """Rows per step of a band of an array of ``shape`` (at least one)."""
    return max(1, CHUNK_SAMPLES // max(1, int(np.prod(shape[1:], dtype=np.int64))))


def _chunks(start: int, stop: int, shape):
    step = chunk_rows(shape)
    for r in range(start, stop, step):
        yield slice(r, min(stop, r + step))


def _charge_rows(mean: np.ndarray, prnu: np.ndarray, dark_e, stream, out: np.ndarray) -> None:
    """Shot noise of some rows: ``out = Poisson(mean * prnu + dark)`` (float32)."""
    lam = mean * prnu
    lam += dark_e
    out[...] = stream.poisson(lam)


def _readout_rows(e: np.ndarray, params: SensorParams, dsnu: np.ndarray, stream) -> None:
    """Readout of some rows, in place: full-well clip, DSNU offset, Gaussian read noise."""
    np.minimum(e, np.float32(params.full_well_e), out=e)
    e += dsnu
    if params.read_noise_e > 0:
        read = stream.standard_normal(e.shape, dtype=np.float32)
        read *= np.float32(params.read_noise_e)
        e += read


def simulate_charge(mean_photoelectrons: np.ndarray, params: SensorParams, exposure_s: float,
                    rng: np.random.Generator, fpn: tuple | None = None,
                    noise: bool = True) -> np.ndarray:
    """Charge collected in each pixel (electrons, float32), before the full-well clip.

    ``mean_photoelectrons`` is ``eta * mu_p`` per sample (the mosaic or per-channel planes).
    With ``noise``: PRNU scales the photo-electrons and Poisson shot noise is drawn once on
    photo-electrons plus dark-current electrons (EMVA 1288 eqs. (4)-(5)). Without noise the mean
    is returned. float32 holds every electron count exactly (integers below 2**24).
    """
    mean = np.asarray(mean_photoelectrons, dtype=np.float32)
    dark_e = np.float32(params.dark_current_e_per_s * exposure_s)
    if not noise:
        return mean + dark_e
    if fpn is None:
        fpn = fixed_patterns(params, mean.shape)
    prnu = fpn[1]
    out = np.empty(mean.shape, dtype=np.float32)
    # row bands drawn in parallel threads (numpy's generators release the GIL), each from its own
    # child stream of ``rng`` (drawn in chunks of rows: the same values as one draw per band)
    n, edges = _bands(mean.shape)
    streams = rng.spawn(n)

    def band(i):
        for sl in _chunks(edges[i], edges[i + 1], mean.shape):
            _charge_rows(mean[sl], prnu[sl], dark_e, streams[i], out[sl])

    _run_bands(n, band)
    return out


def read_out(charge: np.ndarray, params: SensorParams, rng: np.random.Generator | None = None,
             fpn: tuple | None = None, noise: bool = True) -> np.ndarray:
    """Readout of the collected charge (electrons-equivalent, float32, in place for float32
    input): the **full-well clip first** -- full well is a charge limit of the pixel, reached
    before readout (Janesick, *Photon Transfer*, SPIE 2007, ch. 9; EMVA 1288 Release 4.0,
    sec. 2.2: the saturation capacity is a property of the charge well) -- then the DSNU offset
    pattern and Gaussian read noise ``sigma_d`` of the readout chain (EMVA 1288 eq. (6)). A
    saturated pixel therefore keeps the temporal variance ``sigma_d^2`` of the readout. Without
    ``noise`` only the clip is applied."""
    e = np.asarray(charge, dtype=np.float32)
    if not noise:
        return np.minimum(e, np.float32(params.full_well_e), out=e if e is charge else None)
    if fpn is None:
        fpn = fixed_patterns(params, e.shape)
    dsnu = fpn[0]
    n, edges = _bands(e.shape)
    streams = rng.spawn(n)

    def band(i):
        for sl in _chunks(edges[i], edges[i + 1], e.shape):
            _readout_rows(e[sl], params, dsnu[sl], streams[i])

    _run_bands(n, band)
    return e


def read_dn(mean_rows, shape: tuple[int, ...], params: SensorParams, exposure_s: float,
            rng: np.random.Generator, fpn: tuple) -> np.ndarray:
    """Digital numbers of one noisy exposure (float32, ``shape``): ``electrons_to_dn(read_out(
    simulate_charge(mean, ...), ...))`` with the same streams and values, bit for bit
    (``tests/test_sensor_emva1288.py``), but computed a few rows at a time within each band, so
    that no frame-sized temporary (mean, charge, Poisson counts, read noise) is made.

    ``mean_rows(r0, r1)``: the mean photo-electrons of rows ``r0:r1`` (float32), made when those
    rows are drawn. For a sensor without electron-stage effects (those need the whole charge
    image between the two noise draws)."""
    dark_e = np.float32(params.dark_current_e_per_s * exposure_s)
    dsnu, prnu = fpn
    out = np.empty(shape, dtype=np.float32)
    n, edges = _bands(shape)
    charge_streams, read_streams = rng.spawn(n), rng.spawn(n)  # as simulate_charge, read_out

    def band(i):
        for sl in _chunks(edges[i], edges[i + 1], shape):
            e = out[sl]
            _charge_rows(mean_rows(sl.start, sl.stop), prnu[sl], dark_e, charge_streams[i], e)
            _readout_rows(e, params, dsnu[sl], read_streams[i])
            _to_dn(e, params)

    _run_bands(n, band)
    return out


def _to_dn(y: np.ndarray, params: SensorParams, quantise: bool = True) -> np.ndarray:
    """:func:`electrons_to_dn` in place."""
    y *= y.dtype.type(params.conversion_gain_dn_per_e)
    y += y.dtype.type(params.black_level_dn)
    if quantise:
        np.rint(y, out=y)
    return np.clip(y, 0.0, params.max_dn, out=y)


def simulate_electrons(mean_photoelectrons: np.ndarray, params: SensorParams, exposure_s: float,
                       rng: np.random.Generator, fpn: tuple | None = None,
                       noise: bool = True) -> np.ndarray:
    """Electrons-equivalent signal per pixel at the ADC input (float32): :func:`simulate_charge`
    then :func:`read_out` (full-well clip, DSNU, read noise)."""
    if noise and fpn is None:
        fpn = fixed_patterns(params, np.shape(mean_photoelectrons))
    q = simulate_charge(mean_photoelectrons, params, exposure_s, rng, fpn, noise)
    return read_out(q, params, rng, fpn, noise)


def electrons_to_dn(electrons: np.ndarray, params: SensorParams, quantise: bool = True
                    ) -> np.ndarray:
    """Conversion gain K, black level, ADC rounding and range clip (DN; float32 for float32
    input, computed on a copy). The full-well clip happens before, in :func:`read_out`."""
    y = np.array(electrons, dtype=np.result_type(np.asarray(electrons).dtype, np.float32))
    return _to_dn(y, params, quantise)
