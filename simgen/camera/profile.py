"""Camera profiles (TOML files in ``cameras/``): sensor, optics, GSF, processing, provenance.

Schema (every numeric field also has an entry in ``[provenance]`` keyed by its dotted path,
saying where the number comes from: datasheet, published measurement or "synthetic default")::

    [camera]      id, name, width, height
    [optics]      f_number, focal_length_mm, [fov_deg = [h, v]]
    [sensor]      pixel_pitch_um, qe = [R, G, B], wavelength_nm = [R, G, B], full_well_e,
                  conversion_gain_dn_per_e, read_noise_e, dark_current_e_per_s, dsnu_e, prnu,
                  black_level_dn, adc_bits, cfa = "RGGB" | "none", mono = false, fpn_seed
    [sensor.spectral]  model = "gaussian" (peak_nm, sigma_nm, [peak_qe] = qe) | "table"
                  (wavelengths_nm, qe = [[R, G, B], ...], [peak_qe] = qe): spectral
                  sensitivities (simgen.camera.spectral; one value per list for a mono sensor)
    [processing]  demosaic = "menon2007" | "bilinear", white_balance = "given" | "none",
                  wb_gains = [R, G, B], [ccm = [[...], [...], [...]]], tf, bits, [tf_params]
    [gsf]         see simgen.camera.gsf
    [[effects]]   name = "...", plus parameters
    [provenance]  "sensor.full_well_e" = "..."
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from simgen import schema
from simgen.camera.cfa import DEMOSAIC, PATTERNS
from simgen.camera.effects import resolve
from simgen.camera.gsf import GSF, gsf_from_table
from simgen.camera.sensor import SensorParams
from simgen.camera.spectral import response_from_table
from simgen.camera.transfer import ALLOWED_BITS, TF_NAMES
from simgen.errors import ProfileError
from simgen.paths import CAMERAS_DIR


@dataclass(frozen=True, eq=False)
class CameraProfile:
    id: str
    name: str
    width: int
    height: int
    f_number: float
    focal_length_mm: float
    sensor: SensorParams
    gsf: GSF
    demosaic: str = "menon2007"
    white_balance: str = "given"
    wb_gains: tuple = (1.0, 1.0, 1.0)
    ccm: tuple | None = None  # 3 x 3, white-balanced camera RGB -> linear Rec.709 (None: identity)
    tf: str = "gamma"
    tf_params: dict = field(default_factory=dict)
    bits: int = 8
    effects: tuple = ()  # ((name, params), ...)
    fov_deg: tuple | None = None
    provenance: dict = field(default_factory=dict)
    path: str = ""

    def tf_params_for(self, tf: str) -> dict:
        """The TF parameters a capture under ``tf`` uses: the profile's own when ``tf`` is its
        TF, else the defaults of :mod:`simgen.camera.transfer`."""
        return dict(self.tf_params) if tf == self.tf else {}

    def focal_length_px(self, image_width: int | None = None) -> float:
        """Focal length in pixels of an image ``image_width`` wide covering the sensor width."""
        f_px = self.focal_length_mm * 1e3 / self.sensor.pixel_pitch_um
        if image_width is not None:
            f_px *= image_width / self.width
        return f_px

    def summary(self) -> dict:
        s = self.sensor
        return {"id": self.id, "name": self.name, "resolution": [self.width, self.height],
                "f_number": self.f_number, "pixel_pitch_um": s.pixel_pitch_um,
                "full_well_e": s.full_well_e, "K_dn_per_e": s.conversion_gain_dn_per_e,
                "adc_bits": s.adc_bits, "cfa": s.cfa or "none", "gsf_model": self.gsf.model}


def list_profiles(directory: Path | None = None) -> list[Path]:
    return sorted(Path(directory or CAMERAS_DIR).glob("*.toml"))


def _find(name_or_path) -> Path:
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        if not p.is_file():
            raise ProfileError(f"{p}: no such camera profile")
        return p
    cand = CAMERAS_DIR / f"{name_or_path}.toml"
    if cand.is_file():
        return cand
    known = ", ".join(q.stem for q in list_profiles())
    raise ProfileError(f"camera {name_or_path!r} unknown (profiles: {known})")


def _num(d, key, src, lo=None, hi=None, lo_open=False):
    """A number (or a per-channel list of 1 or 3, as the GSF parameters)."""
    return schema.number(d, key, src, lo=lo, hi=hi, lo_open=lo_open, per_channel=True)


def _int(d, key, src, lo, hi=None):
    return schema.integer(d, key, src, lo=lo, hi=hi, integral_floats=True)


def load_profile(name_or_path) -> CameraProfile:
    """Load and validate a camera profile by id (``cameras/<id>.toml``) or path."""
    path = _find(name_or_path)
    data = schema.read_toml(path)
    return profile_from_dict(data, str(path), path.parent)


def profile_from_dict(data: dict, src: str = "profile", base_dir: Path | None = None
                      ) -> CameraProfile:
    cam = schema.table(data, "camera", src)
    opt = schema.table(data, "optics", src)
    sen = schema.table(data, "sensor", src)
    proc = data.get("processing", {})
    s = f"{src}: [sensor]"
    cfa = sen.get("cfa", "none")
    if cfa not in ("none",) + PATTERNS:
        raise ProfileError(f"{s} field 'cfa' = {cfa!r} (one of none, {', '.join(PATTERNS)})")
    sensor = SensorParams(
        pixel_pitch_um=_num(sen, "pixel_pitch_um", s, lo=0, lo_open=True),
        qe=schema.triple(sen, "qe", s, lo=0, hi=1),
        wavelength_nm=schema.triple(sen, "wavelength_nm", s, lo=200, hi=1200, lo_open=False),
        full_well_e=_num(sen, "full_well_e", s, lo=0, lo_open=True),
        conversion_gain_dn_per_e=_num(sen, "conversion_gain_dn_per_e", s, lo=0, lo_open=True),
        read_noise_e=_num(sen, "read_noise_e", s, lo=0),
        dark_current_e_per_s=_num(sen, "dark_current_e_per_s", s, lo=0),
        dsnu_e=_num(sen, "dsnu_e", s, lo=0),
        prnu=_num(sen, "prnu", s, lo=0, hi=0.5),
        black_level_dn=_num(sen, "black_level_dn", s, lo=0),
        adc_bits=_int(sen, "adc_bits", s, lo=1, hi=16),
        cfa=None if cfa == "none" else cfa,
        mono=bool(sen.get("mono", False)),
        fpn_seed=_int(sen, "fpn_seed", s, lo=0) if "fpn_seed" in sen else 0,
    )
    if "spectral" in sen:
        if not isinstance(sen["spectral"], dict):
            raise ProfileError(f"{s} field 'spectral' must be a table")
        mono = bool(sen.get("mono", False))
        spec = response_from_table(sen["spectral"], f"{src}: [sensor.spectral]",
                                   1 if mono else 3, None if mono else list(sensor.qe))
        sensor = dataclasses.replace(sensor, spectral=spec)
    if sensor.black_level_dn >= sensor.max_dn:
        raise ProfileError(f"{s} field 'black_level_dn' = {sensor.black_level_dn} >= ADC range")
    if sensor.mono and sensor.cfa:
        raise ProfileError(f"{s} a mono sensor cannot have cfa = {cfa!r}")
    p = f"{src}: [processing]"
    demosaic = proc.get("demosaic", "menon2007")
    if demosaic not in DEMOSAIC:
        raise ProfileError(f"{p} field 'demosaic' = {demosaic!r} (one of {', '.join(DEMOSAIC)})")
    wb = proc.get("white_balance", "given")
    if wb not in ("given", "none"):
        raise ProfileError(f"{p} field 'white_balance' = {wb!r} (one of given, none)")
    ccm = proc.get("ccm")
    if ccm is not None:
        ok = (isinstance(ccm, list) and len(ccm) == 3 and all(
            isinstance(r, list) and len(r) == 3 and all(
                isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                for x in r) for r in ccm))
        if not ok:
            raise ProfileError(f"{p} field 'ccm' = {ccm!r}: expected 3 rows of 3 numbers")
        if sensor.mono:
            raise ProfileError(f"{p} field 'ccm': a mono sensor has no colour correction")
        ccm = tuple(tuple(float(x) for x in r) for r in ccm)
    tf = proc.get("tf", "gamma")
    if tf not in TF_NAMES:
        raise ProfileError(f"{p} field 'tf' = {tf!r} (one of {', '.join(TF_NAMES)})")
    bits = proc.get("bits", 8)
    if bits not in ALLOWED_BITS:
        raise ProfileError(f"{p} field 'bits' = {bits!r} (one of {ALLOWED_BITS})")
    effects = []
    for i, e in enumerate(data.get("effects", [])):
        if not isinstance(e, dict) or "name" not in e:
            raise ProfileError(f"{src}: effects[{i}] needs a 'name'")
        vals = {k: v for k, v in e.items() if k != "name"}
        try:
            resolve(e["name"], vals)
        except ProfileError:
            raise
        except Exception as exc:
            raise ProfileError(f"{src}: effects[{i}]: {exc}") from None
        effects.append((e["name"], vals))
    fov = opt.get("fov_deg")
    return CameraProfile(
        id=str(cam.get("id", Path(src).stem)),
        name=str(cam.get("name", cam.get("id", Path(src).stem))),
        width=_int(cam, "width", f"{src}: [camera]", lo=1),
        height=_int(cam, "height", f"{src}: [camera]", lo=1),
        f_number=_num(opt, "f_number", f"{src}: [optics]", lo=0, lo_open=True),
        focal_length_mm=_num(opt, "focal_length_mm", f"{src}: [optics]", lo=0, lo_open=True),
        sensor=sensor,
        gsf=gsf_from_table(schema.table(data, "gsf", src), f"{src}: [gsf]", base_dir),
        demosaic=demosaic,
        white_balance=wb,
        wb_gains=schema.triple(proc, "wb_gains", p) if "wb_gains" in proc else (1.0, 1.0, 1.0),
        ccm=ccm,
        tf=tf,
        tf_params=dict(proc.get("tf_params", {})),
        bits=int(bits),
        effects=tuple(effects),
        fov_deg=tuple(fov) if isinstance(fov, list) else None,
        provenance=dict(data.get("provenance", {})),
        path=src,
    )
