"""Sensor colour from spectra: per-channel spectral sensitivities, Rec.709 -> camera RGB, white
balance and the colour-correction matrix.

* **Spectral sensitivity** ``eta_k(lambda)`` of channel ``k`` (quantum efficiency x CFA
  transmittance, electrons per photon), from the profile's ``[sensor.spectral]`` table:
  ``model = "gaussian"`` (``eta_k = peak_qe_k exp(-(lambda - peak_nm_k)^2 / (2 sigma_nm_k^2))``,
  the usual generic CFA model, e.g. Jiang, Liu, Gu and Suesstrunk, "What is the space of
  spectral sensitivity functions for digital color cameras?", WACV 2013) or ``model = "table"``
  (published curves: ``wavelengths_nm`` and one ``qe`` row per wavelength, linearly
  interpolated, zero outside). A profile without the table keeps the narrow-band model: channel
  ``c`` of the radiance is one lumen-equivalent at ``wavelength_nm[c]`` times ``qe[c]``.
* **Spectral upsampling** of the Rec.709 radiance (the renders are Rec.709 RGB): the spectrum of
  a pixel is ``L(lambda) = sum_c rgb_c B_c(lambda)`` with ``B_c = D65(lambda) rho_c(lambda) /
  (683 int D65 ybar)``, ``rho_c`` the three spectral primaries of Mallett and Yuksel, "Spectral
  Primary Decomposition for Rendering with sRGB Reflectance", EGSR 2019 (smooth, non-negative,
  ``rho_R + rho_G + rho_B = 1``; colour-science's ``MSDS_BASIS_FUNCTIONS_sRGB_MALLETT2019``).
  So Rec.709 white (1, 1, 1) is the D65 spectrum, the CIE 1931 XYZ of ``B_c`` is column ``c``
  of the Rec.709 RGB -> XYZ matrix (to 1e-4), and ``683 int L ybar = Y`` in cd/m^2: the
  photometry of ``simgen.photometry`` is kept. The map is linear, so camera electrons are
  ``e = P @ rgb`` with ``P[k, c] = pi/(4 N^2) A t int B_c eta_k lambda / (h c) dlambda``
  (the camera equation of :mod:`simgen.camera.sensor`, integrated over wavelength).
* **White balance**: the gains that make a grey patch neutral (green gain 1),
  ``g_k = w_G / w_k`` with ``w_k = int S(lambda) eta_k lambda dlambda`` for the illuminant
  ``S``; the profiles' gains are those of D65 (the Rec.709 white).
* **Colour-correction matrix** (white balanced camera RGB -> linear Rec.709): the 3x3 matrix
  minimising the squared Rec.709 error over the 24 ColorChecker patches under D65 (N. Ohta's
  reflectances) subject to ``C @ (1, 1, 1) = (1, 1, 1)`` (white preserved), the
  white-point-preserving least squares of Finlayson and Drew, "Constrained least-squares
  regression in color spaces", J. Electronic Imaging 6(4), 1997.

Spectra are sampled on 380-780 nm in 5 nm steps (the range of the Mallett-Yuksel basis);
sums times 5 nm stand for the integrals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache

import numpy as np

from simgen.camera.spectral_data import DATA
from simgen.errors import ProfileError

H_PLANCK = 6.62607015e-34  # J s (exact, SI 2019)
C_LIGHT = 299792458.0  # m/s (exact)
K_M = 683.0  # lm/W, SI definition of the candela
STEP_NM = 5.0
WL_NM = np.arange(380.0, 781.0, STEP_NM)
MODELS = ("gaussian", "table")


@dataclass(frozen=True)
class SpectralResponse:
    """Spectral sensitivities of a sensor's channels (R, G, B; or one for a mono sensor)."""

    model: str
    peak_qe: tuple
    peak_nm: tuple = ()
    sigma_nm: tuple = ()
    wavelengths_nm: tuple = ()
    table: tuple = ()  # one row per wavelength: relative response per channel (times peak_qe)

    @property
    def channels(self) -> int:
        return len(self.peak_qe)

    def curves(self) -> np.ndarray:
        """``eta_k`` on :data:`WL_NM` (len(WL_NM) x channels, electrons per photon)."""
        return _curves(self)


@cache
def _curves(r: SpectralResponse) -> np.ndarray:
    out = _eval_curves(r, WL_NM)
    out.setflags(write=False)
    return out


def _eval_curves(r: SpectralResponse, wl: np.ndarray) -> np.ndarray:
    """``eta_k`` at wavelengths ``wl`` (len(wl) x channels): the Gaussians evaluated there, a
    table interpolated (0 outside it)."""
    qe = np.asarray(r.peak_qe, np.float64)
    if r.model == "gaussian":
        mu = np.asarray(r.peak_nm, np.float64)
        sig = np.asarray(r.sigma_nm, np.float64)
        out = np.exp(-0.5 * ((wl[:, None] - mu[None, :]) / sig[None, :]) ** 2)
    else:
        tw = np.asarray(r.wavelengths_nm, np.float64)
        tab = np.asarray(r.table, np.float64)
        out = np.stack([np.interp(wl, tw, tab[:, k], left=0.0, right=0.0)
                        for k in range(tab.shape[1])], 1)
    return out * qe[None, :]


def response_from_table(t: dict, src: str, n_channels: int, default_qe) -> SpectralResponse:
    """Validate a ``[sensor.spectral]`` table (``src`` names it in errors)."""
    model = t.get("model")
    if model not in MODELS:
        raise ProfileError(f"{src} field 'model' = {model!r} (one of {', '.join(MODELS)})")

    def vec(key, lo, hi, default=None):
        v = t.get(key, default)
        if v is None:
            raise ProfileError(f"{src} field {key!r} missing")
        if (not isinstance(v, list | tuple) or len(v) != n_channels
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)):
            raise ProfileError(f"{src} field {key!r} = {v!r}: expected {n_channels} numbers")
        if not all(lo < float(x) <= hi for x in v):
            raise ProfileError(f"{src} field {key!r} = {v!r}: each in ({lo}, {hi}]")
        return tuple(float(x) for x in v)

    qe = vec("peak_qe", 0.0, 1.0, default_qe)
    if model == "gaussian":
        return SpectralResponse(model, qe, peak_nm=vec("peak_nm", 200.0, 1200.0),
                                sigma_nm=vec("sigma_nm", 0.0, 1000.0))
    wl, tab = t.get("wavelengths_nm"), t.get("qe")
    if not isinstance(wl, list) or len(wl) < 2 or not isinstance(tab, list) or len(tab) != len(wl):
        raise ProfileError(f"{src} model 'table' needs 'wavelengths_nm' (>= 2 values) and 'qe' "
                           "(one row per wavelength)")
    if any(not isinstance(r, list) or len(r) != n_channels for r in tab):
        raise ProfileError(f"{src} field 'qe': every row needs {n_channels} values")
    arr = np.asarray(tab, np.float64)
    w = np.asarray(wl, np.float64)
    if not (np.all(np.isfinite(arr)) and np.all(arr >= 0) and np.all(np.diff(w) > 0)):
        raise ProfileError(f"{src} 'qe' must be finite and >= 0, 'wavelengths_nm' increasing")
    return SpectralResponse(model, qe, wavelengths_nm=tuple(w.tolist()),
                            table=tuple(tuple(r) for r in arr.tolist()))


def emission_basis() -> np.ndarray:
    """``B_c(lambda)`` (len(WL_NM) x 3, W sr^-1 m^-2 nm^-1 per unit Rec.709 channel value in the
    cd/m^2 scale): D65 times the Mallett-Yuksel primaries, photometrically normalised."""
    return np.asarray(DATA["emission_basis"], np.float64)


def electrons_per_unit_radiance(sensor, f_number: float, exposure_s: float) -> np.ndarray:
    """``P`` (channels x 3): mean electrons of each sensor channel per unit Rec.709 channel
    radiance, on axis. Narrow-band model (a diagonal; one row of the per-channel values for a
    mono sensor) for a sensor without spectral sensitivities."""
    area_m2 = (sensor.pixel_pitch_um * 1e-6) ** 2
    geo = math.pi / (4.0 * f_number**2) * area_m2 * exposure_s
    spec = getattr(sensor, "spectral", None)
    if spec is None:
        lam = np.asarray(sensor.wavelength_nm, np.float64) * 1e-9
        v = geo * np.asarray(sensor.qe, np.float64) * lam / (K_M * H_PLANCK * C_LIGHT)
        return v[None, :] if sensor.mono else np.diag(v)
    photons = emission_basis() * (WL_NM * 1e-9 / (H_PLANCK * C_LIGHT))[:, None]
    return geo * STEP_NM * (spec.curves().T @ photons)


def electrons_per_unit_band(sensor, f_number: float, exposure_s: float, centres_nm) -> np.ndarray:
    """``Q`` (channels x bands): mean electrons of each sensor channel per unit band value
    ``b_j`` of the multispectral radiance (:mod:`simgen.render.bands`), on axis: ``Q_kj = geo /
    (683 Ybar) int w_j eta_k l / (h c) dl / int w_j`` with ``w_j`` the band's hat, ``geo = pi /
    (4 N^2) A t`` (the camera equation, as in :func:`electrons_per_unit_radiance`) and ``Ybar =
    int ybar dl`` (Mitsuba's Y normalisation of spectral units, CIE 1931 over 360-830 nm): the
    true spectrum's electrons, up to the piecewise-linear reconstruction between the band
    centres. Needs the sensor's spectral sensitivities (``[sensor.spectral]``)."""
    from simgen.render import bands as BD

    spec = getattr(sensor, "spectral", None)
    if spec is None:
        raise ProfileError("multispectral radiance needs the profile's [sensor.spectral] curves "
                           "(a narrow-band profile takes Rec.709 radiance only)")
    area_m2 = (sensor.pixel_pitch_um * 1e-6) ** 2
    geo = math.pi / (4.0 * f_number**2) * area_m2 * exposure_s
    c = np.asarray(centres_nm, np.float64)
    wl, w = BD.fine_grid(c)
    hats = BD.hat_basis(wl, c)
    eta = _eval_curves(spec, wl)
    photons = (wl * 1e-9 / (H_PLANCK * C_LIGHT)) * w
    num = (hats * photons[:, None]).T @ eta  # bands x channels
    norm = (hats * w[:, None]).sum(0)
    return geo / (K_M * _ybar_integral()) * (num / norm[:, None]).T


@cache
def _ybar_integral() -> float:
    """``int ybar dl`` (nm) of the CIE 1931 table of the renderer (360-830 nm, 5 nm steps;
    106.86 nm, Mitsuba's ``MI_CIE_Y_NORMALIZATION`` is 1 / 106.856895)."""
    from simgen.render.scenes.spectral_tables import TABLES as t

    wl = np.asarray(t["wavelengths_nm"], np.float64)
    return float(np.trapezoid(np.asarray(t["cmfs_xyz"])[:, 1], wl))


# -- characterisation (true spectra; imports the CIE tables of the renderer) -----------------

def _cie() -> dict:
    """CMFs, D65, A and the ColorChecker reflectances on :data:`WL_NM` (from the renderer's
    colour-science tables, :mod:`simgen.render.scenes.spectral_tables`)."""
    from simgen.render.scenes.spectral_tables import TABLES as t

    wl = np.asarray(t["wavelengths_nm"])
    idx = np.searchsorted(wl, WL_NM)
    return {"cmfs": np.asarray(t["cmfs_xyz"])[idx], "D65": np.asarray(t["spds"]["D65"])[idx],
            "A": np.asarray(t["spds"]["A"])[idx], "checker": np.asarray(t["checker"])[:, idx]}


def camera_rgb_of_spectra(sensor, spectra: np.ndarray) -> np.ndarray:
    """Relative camera responses ``int S eta_k lambda dlambda`` (N x channels) of spectral
    radiances ``spectra`` (N x len(WL_NM)) -- photon counts up to a constant."""
    return (np.atleast_2d(spectra) * WL_NM[None, :]) @ sensor.spectral.curves()


def white_balance_gains(sensor, illuminant: str = "D65") -> np.ndarray:
    """Gains ``(w_G / w_R, 1, w_G / w_B)`` that make a grey patch under CIE illuminant
    ``illuminant`` ("D65" or "A", the true SPD) neutral."""
    if illuminant not in ("D65", "A"):
        raise ProfileError(f"illuminant {illuminant!r} (D65 or A)")
    w = camera_rgb_of_spectra(sensor, _cie()[illuminant])[0]
    return w[1] / w


def checker_camera_and_target(sensor) -> tuple[np.ndarray, np.ndarray]:
    """White-balanced camera RGB of the 24 ColorChecker patches under D65 (white -> 1) and their
    linear Rec.709 values (unclipped; D65 white -> 1)."""
    from simgen.render.scenes.spectra import _xyz_to_rec709

    c = _cie()
    lit = c["checker"] * c["D65"][None, :]
    white = camera_rgb_of_spectra(sensor, c["D65"])[0]
    cam = camera_rgb_of_spectra(sensor, lit) / white[None, :]
    xyz = lit @ c["cmfs"] / float(c["D65"] @ c["cmfs"][:, 1])
    return cam, xyz @ _xyz_to_rec709().T


def fit_ccm(sensor) -> np.ndarray:
    """The white-preserving least-squares CCM (3 x 3) of the module docstring."""
    X, T = checker_camera_and_target(sensor)
    kkt = np.zeros((4, 4))
    kkt[:3, :3] = 2.0 * X.T @ X
    kkt[:3, 3] = kkt[3, :3] = 1.0
    rows = [np.linalg.solve(kkt, np.concatenate([2.0 * X.T @ T[:, i], [1.0]]))[:3]
            for i in range(3)]
    return np.array(rows)


# -- the data module ----------------------------------------------------------------------------

def build_data() -> dict:
    """Recompute :mod:`simgen.camera.spectral_data` from colour-science (``python -m
    simgen.camera.spectral`` rewrites it; ``tests/test_sensor_colour.py`` checks it)."""
    import colour

    def grid(sd, k=None):
        v = sd.values if k is None else sd.values[:, k]
        return np.interp(WL_NM, sd.wavelengths, v, left=0.0, right=0.0)

    basis = colour.recovery.MSDS_BASIS_FUNCTIONS_sRGB_MALLETT2019
    d65 = grid(colour.SDS_ILLUMINANTS["D65"])
    ybar = grid(colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"], 1)
    rho = np.stack([grid(basis, k) for k in range(3)], 1)
    em = d65[:, None] * rho / (K_M * STEP_NM * float(d65 @ ybar))
    nikon = colour.MSDS_CAMERA_SENSITIVITIES["Nikon 5100 (NPL)"]
    return {
        "source": f"colour-science {colour.__version__}: recovery."
                  "MSDS_BASIS_FUNCTIONS_sRGB_MALLETT2019 x SDS_ILLUMINANTS['D65'] / (683 x 5 nm x "
                  "sum D65 ybar) (CIE 1931 2 degree ybar); MSDS_CAMERA_SENSITIVITIES['Nikon 5100 "
                  "(NPL)'] (Darrodi et al., JOSA A 32(3):381, 2015; relative, each peak 1)",
        "wavelengths_nm": WL_NM.tolist(),
        "emission_basis": [[float(f"{x:.9e}") for x in r] for r in em.tolist()],
        "nikon_d5100_npl": np.round(np.stack([grid(nikon, k) for k in range(3)], 1), 6).tolist(),
    }


def write_data_module(path=None) -> str:
    import pprint
    from pathlib import Path

    path = Path(path) if path else Path(__file__).with_name("spectral_data.py")
    head = ('"""Spectral data generated from colour-science by '
            '``simgen.camera.spectral.build_data()``.\nRegenerate with ``python -m '
            'simgen.camera.spectral``; the test suite checks this file against\ncolour-science. '
            'Kept as Python so that a capture does not import colour."""\n\n')
    path.write_text(head + "# fmt: off\nDATA = " +
                    pprint.pformat(build_data(), width=99, compact=True, sort_dicts=False) + "\n")
    return str(path)


if __name__ == "__main__":
    print(write_data_module())
