"""Emitter spectral power distributions and reflectances, scaled to photometric units.

Conventions (see ``simgen/__init__.py``): scene radiance is linear Rec.709 RGB scaled so that
luminance ``Y = 0.2126 R + 0.7152 G + 0.0722 B`` is in cd/m^2. An emitter of luminance ``L``
(cd/m^2) is therefore given the linear Rec.709 RGB ``L * rgb1`` where ``rgb1`` is the chromaticity
of its SPD with ``Y = 1``. In spectral rendering the SPD ``S(lambda)`` is scaled so that
``∫ S ybar dlambda / ∫ ybar dlambda = L``: Mitsuba 3 normalises its CIE 1931 Y response so that a
constant spectrum of value 1 has ``Y = 1`` (``MI_CIE_Y_NORMALIZATION``), hence a spectrum scaled
that way renders with ``Y = L`` — the same cd/m^2 scale as the RGB mode (checked by
``tests/test_render_spectral.py``).

Sources of the data (all from colour-science, ``colour`` package):

* high-pressure sodium tunnel/street lamps: ``colour.SDS_LIGHT_SOURCES['HPS']`` (NIST/Ohno
  measured lamp spectra, as distributed with colour-science);
* white LED: ``colour.SDS_LIGHT_SOURCES['Phosphor LED YAG']`` (blue die + YAG phosphor);
* halogen headlamps: CIE standard illuminant A (Planckian 2856 K), ``colour.SDS_ILLUMINANTS['A']``;
* daylight at the tunnel exit: CIE standard illuminant D65, ``colour.SDS_ILLUMINANTS['D65']``;
* narrow-band signal LEDs (tail lights, traffic lights): Gaussian emission lines with the peak
  wavelengths/FWHM of typical AlInGaP/InGaN signal LEDs (red 625 nm / 18 nm, amber 590 nm /
  15 nm, green 505 nm / 30 nm); a Gaussian line shape is the usual first-order LED model
  (Schubert, *Light-Emitting Diodes*, 2nd ed., ch. 5);
* colour-checker reflectances: ``colour.SDS_COLOURCHECKERS['ColorChecker N Ohta']`` (spectral
  reflectances of the 24 Macbeth ColorChecker patches, N. Ohta), converted to linear Rec.709
  reflectance under D65 with the CIE 1931 2-degree observer.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from simgen.photometry import REC709_Y

#: Rec.709 / sRGB luminance weights (ITU-R BT.709-6, item 3.3).
Y_WEIGHTS = np.array(REC709_Y)

#: SPD names accepted by recipes, with what each models.
SPD_NAMES = {
    "HPS": "high-pressure sodium lamp (colour SDS_LIGHT_SOURCES['HPS'])",
    "LED": "white phosphor LED (colour SDS_LIGHT_SOURCES['Phosphor LED YAG'])",
    "A": "CIE illuminant A, halogen / incandescent 2856 K",
    "D65": "CIE illuminant D65, daylight",
    "LED_red": "red signal LED, Gaussian 625 nm, FWHM 18 nm",
    "LED_amber": "amber signal LED, Gaussian 590 nm, FWHM 15 nm",
    "LED_green": "green signal LED, Gaussian 505 nm, FWHM 30 nm",
}

_WL = np.arange(360.0, 831.0, 5.0)  # nm, the common sampling of every SPD returned here
_GAUSS = {"LED_red": (625.0, 18.0), "LED_amber": (590.0, 15.0), "LED_green": (505.0, 30.0)}


def wavelengths_nm() -> np.ndarray:
    """The wavelength grid (nm, 360..830 in 5 nm steps) every SPD here is sampled on."""
    return _WL.copy()


def build_tables() -> dict:
    """Recompute the spectral tables from colour-science (CIE 1931 2-degree CMFs, the lamp /
    illuminant SPDs and the ColorChecker reflectances, all on :func:`wavelengths_nm`). The
    result is stored in :mod:`simgen.render.scenes.spectral_tables` so that rendering does not import
    colour (a multi-second import); ``tests/test_scenes_recipe.py`` checks it against this."""
    import colour

    def on_grid(sd):
        return np.interp(_WL, sd.wavelengths, sd.values, left=0.0, right=0.0)

    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    spds = {"HPS": colour.SDS_LIGHT_SOURCES["HPS"],
            "LED": colour.SDS_LIGHT_SOURCES["Phosphor LED YAG"],
            "A": colour.SDS_ILLUMINANTS["A"], "D65": colour.SDS_ILLUMINANTS["D65"]}
    cc = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    return {
        "source": f"colour-science {colour.__version__}: MSDS_CMFS['CIE 1931 2 Degree Standard "
                  "Observer'], SDS_LIGHT_SOURCES['HPS'], SDS_LIGHT_SOURCES['Phosphor LED YAG'], "
                  "SDS_ILLUMINANTS['A'], SDS_ILLUMINANTS['D65'], "
                  "SDS_COLOURCHECKERS['ColorChecker N Ohta'] (edge values held outside the "
                  "measured range)",
        "wavelengths_nm": _WL.tolist(),
        "cmfs_xyz": np.stack([np.interp(_WL, cmfs.wavelengths, cmfs.values[:, i])
                              for i in range(3)], 1).tolist(),
        "spds": {k: on_grid(v).tolist() for k, v in spds.items()},
        "checker": [np.interp(_WL, cc[n].wavelengths, cc[n].values).tolist()
                    for n in CHECKER_NAMES],
    }


@cache
def _tables() -> dict:
    from simgen.render.scenes.spectral_tables import TABLES as t

    return {"cmfs": np.array(t["cmfs_xyz"]),
            "spds": {k: np.array(v) for k, v in t["spds"].items()},
            "checker": np.array(t["checker"])}


def _cmfs() -> np.ndarray:
    return _tables()["cmfs"]


@cache
def _relative_spd(name: str) -> np.ndarray:
    if name in _GAUSS:
        peak, fwhm = _GAUSS[name]
        sigma = fwhm / (2.0 * np.sqrt(2.0 * np.log(2.0)))
        return np.exp(-0.5 * ((_WL - peak) / sigma) ** 2)
    return _tables()["spds"][name]


def spd_luminance_scaled(name: str, luminance_cd_m2: float) -> np.ndarray:
    """SPD ``name`` sampled on :func:`wavelengths_nm`, scaled so that its Mitsuba-normalised
    luminance ``∫ S ybar / ∫ ybar`` equals ``luminance_cd_m2`` (cd/m^2; or cd for intensities).

    CIE 1931 colour-matching functions from colour-science (CIE 015:2018, Table 1)."""
    s = _relative_spd(name)
    ybar = _cmfs()[:, 1]
    y = float(np.sum(s * ybar) / np.sum(ybar))
    return s * (float(luminance_cd_m2) / y)


@cache
def _xyz_to_rec709() -> np.ndarray:
    # IEC 61966-2-1 (sRGB) / ITU-R BT.709 primaries, D65 white: XYZ -> linear RGB
    return np.array(
        [
            [3.2404542, -1.5371385, -0.4985314],
            [-0.9692660, 1.8760108, 0.0415560],
            [0.0556434, -0.2040259, 1.0572252],
        ]
    )


def spd_rgb(name: str) -> tuple[float, float, float]:
    """Linear Rec.709 RGB of SPD ``name`` normalised to luminance ``Y = 1``.

    XYZ from the CIE 1931 2-degree observer, converted with the IEC 61966-2-1 matrix; negative
    (out-of-gamut) components of narrow-band sources are clipped to 0 and the result is rescaled
    to ``Y = 1`` so that ``L * spd_rgb(name)`` has luminance ``L`` exactly."""
    s = _relative_spd(name)
    xyz = s @ _cmfs()
    rgb = np.clip(_xyz_to_rec709() @ (xyz / xyz[1]), 0.0, None)
    rgb = rgb / float(Y_WEIGHTS @ rgb)
    return tuple(float(v) for v in rgb)


def emitter_rgb(name: str, luminance_cd_m2: float) -> tuple[float, float, float]:
    """Linear Rec.709 RGB radiance (cd/m^2 scale) of an emitter of SPD ``name`` and luminance
    ``luminance_cd_m2``: ``Y`` of the result equals ``luminance_cd_m2``."""
    r, g, b = spd_rgb(name)
    L = float(luminance_cd_m2)
    return (r * L, g * L, b * L)


CHECKER_NAMES = (
    "dark skin", "light skin", "blue sky", "foliage", "blue flower", "bluish green",
    "orange", "purplish blue", "moderate red", "purple", "yellow green", "orange yellow",
    "blue", "green", "red", "yellow", "magenta", "cyan",
    "white 9.5 (.05 D)", "neutral 8 (.23 D)", "neutral 6.5 (.44 D)", "neutral 5 (.70 D)",
    "neutral 3.5 (1.05 D)", "black 2 (1.5 D)",
)  # fmt: skip
#: index (row-major, 4 rows x 6 columns) of the white and the neutral patches
CHECKER_WHITE_INDEX = 18
CHECKER_GREY_INDICES = (19, 20, 21, 22)


def checker_reflectance_spectra() -> np.ndarray:
    """24 x len(wavelengths) spectral reflectances (0..1) of the ColorChecker patches, row-major
    (N. Ohta's measurements via ``colour.SDS_COLOURCHECKERS['ColorChecker N Ohta']``)."""
    return _tables()["checker"]


@cache
def checker_rgb() -> np.ndarray:
    """24 x 3 linear Rec.709 reflectances of the ColorChecker patches under D65 (CIE 1931
    2-degree observer): ``RGB = M_709 * XYZ / Y_white`` with ``XYZ = ∫ R(l) D65(l) cmf(l) dl``.
    A perfect white reflector maps to (1, 1, 1) (D65 is the Rec.709 white point)."""
    refl = checker_reflectance_spectra()
    d65 = _relative_spd("D65")
    cmf = _cmfs()
    white = (d65[:, None] * cmf).sum(0)
    xyz = (refl * d65[None, :]) @ cmf / white[1]
    rgb = xyz @ _xyz_to_rec709().T
    return np.clip(rgb, 0.0, 1.0)


def write_tables_module(path=None) -> str:
    """Regenerate ``spectral_tables.py`` from colour-science (values rounded to 1e-9)."""
    import pprint
    from pathlib import Path

    t = build_tables()
    t["cmfs_xyz"] = [[round(x, 9) for x in r] for r in t["cmfs_xyz"]]
    t["checker"] = [[round(x, 9) for x in r] for r in t["checker"]]
    t["spds"] = {k: [round(x, 9) for x in v] for k, v in t["spds"].items()}
    path = Path(path) if path else Path(__file__).with_name("spectral_tables.py")
    head = Path(__file__).with_name("spectral_tables.py").read_text().split("# fmt: off")[0]
    path.write_text(head + "# fmt: off\nTABLES = " +
                    pprint.pformat(t, width=99, compact=True, sort_dicts=False) + "\n")
    return str(path)


if __name__ == "__main__":
    print(write_tables_module())
