"""Camera profiles: every shipped profile loads, every number has a provenance, the published
sensor values and GSF fits are the ones stored, and bad profiles fail naming the file and field."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from simgen.camera.model import Camera
from simgen.camera.profile import CAMERAS_DIR, list_profiles, load_profile
from simgen.errors import ProfileError

PROFILES = sorted(CAMERAS_DIR.glob("*.toml"))
PAPER_CAMERAS = {"ids_ui3860cp", "gopro_hero5", "canon_eos2000d", "sony_a7r_55mm",
                 "sony_a7r_50mm", "ids_ui3140cp"}


def _raw(path):
    return tomllib.loads(Path(path).read_text())


def _is_number(v):
    if isinstance(v, bool):
        return False
    if isinstance(v, (int, float)):
        return True
    return isinstance(v, list) and len(v) > 0 and all(_is_number(x) for x in v)


def test_the_papers_cameras_are_shipped():
    assert {p.stem for p in PROFILES} >= PAPER_CAMERAS
    assert [p.stem for p in list_profiles()] == [p.stem for p in PROFILES]


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.stem)
def test_profile_loads_and_exposes(path):
    prof = load_profile(path)
    raw = _raw(path)
    assert prof.id == raw["camera"]["id"] == path.stem
    assert (prof.width, prof.height) == (raw["camera"]["width"], raw["camera"]["height"])
    assert load_profile(path.stem).id == prof.id  # by id too
    s = prof.sensor
    assert 0 < s.saturation_dn <= 2**s.adc_bits - 1
    # a tiny capture through the profile's full pipeline (its own TF, CFA, effects)
    h = 24
    w = max(8, round(h * prof.width / prof.height))
    rad = np.full((h, w, 3), 10.0, np.float32)
    rad[h // 2, w // 2] = 1e5
    cap = Camera(prof).expose(rad, 5.0, seed=1)
    assert cap.linear.shape == (h, w, 3) and np.all(np.isfinite(cap.linear))
    assert cap.code is not None and cap.code.dtype == (np.uint8 if prof.bits == 8 else np.uint16)
    assert cap.meta["camera"] == prof.id


@pytest.mark.parametrize("path", PROFILES, ids=lambda p: p.stem)
def test_every_number_has_provenance(path):
    raw = _raw(path)
    prov = raw.get("provenance", {})
    missing = [f"{sec}.{k}" for sec in ("camera", "optics", "sensor")
               for k, v in raw.get(sec, {}).items() if _is_number(v) and f"{sec}.{k}" not in prov]
    assert not missing, f"{path.name}: no [provenance] for {missing}"
    assert "gsf" in prov or any(k.startswith("gsf.") for k in prov), f"{path.name}: GSF provenance"
    if "wb_gains" in raw.get("processing", {}):
        assert "processing.wb_gains" in prov
    for k, v in prov.items():
        assert isinstance(v, str) and len(v) > 5, f"{path.name}: provenance {k!r} is empty"


def test_imx290_published_sensor_values():
    prof = load_profile("ids_ui3860cp")
    s = prof.sensor
    assert (prof.width, prof.height) == (1936, 1096)
    assert s.pixel_pitch_um == 2.9
    assert s.adc_bits in (10, 12)
    assert 1 / s.conversion_gain_dn_per_e == pytest.approx(3.58, rel=1e-3)
    assert s.full_well_e == pytest.approx(14.6e3, rel=0.01)
    assert prof.focal_length_mm == 3.5
    assert prof.fov_deg == (85.0, 62.9)


# published two-term GSF fits: (a1, b1, c1, a2, b2, c2, v0), R in full-resolution pixels
PUBLISHED = {
    "canon_eos2000d": ((4752, 3168), (0.941155, 1.60387, 0.999069, 7.27489, 0.0133445, 0.0781611,
                                      1.0017)),
    "sony_a7r_55mm": ((7360, 4912), (0.973034, 216.164, 0.998055, 11.7877, 0.406497, 0.048441,
                                     1.00088)),
    "sony_a7r_50mm": ((7360, 4912), (0.956533, 1.595, 0.999458, 12.454, 0.855856, 0.0461258,
                                     1.00223)),
}


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_published_gsf_fits_are_stored(name):
    """Shapes (a_k, c_k) exactly as published; amplitudes (v0, b1, b2) up to one common scale;
    radii at the published resolution."""
    (w, h), (a1, b1, c1, a2, b2, c2, v0) = PUBLISHED[name]
    prof = load_profile(name)
    g = prof.gsf
    assert g.model == "exp-sum" and g.reference_width_px == w
    assert (prof.width, prof.height) == (w, h)
    p1, terms = g.channel(0)
    assert len(terms) == 2
    assert (terms[0].a, terms[0].c, terms[1].a, terms[1].c) == (a1, c1, a2, c2)
    scale = terms[0].b / b1
    assert terms[1].b / scale == pytest.approx(b2, rel=1e-5)
    assert p1 / scale == pytest.approx(v0, rel=5e-5)  # stored to 5-6 digits


@pytest.mark.parametrize("name", sorted(PUBLISHED))
def test_published_profiles_transmission_survives_resampling(name):
    """Their provenance states a full-resolution transmission of 0.95; at a small image size
    (resampled GSF) the kernel must still carry ~0.95, not lose the sub-pixel peak."""
    prof = load_profile(name)
    w = 96
    h = round(w * prof.height / prof.width)
    assert prof.gsf.transmission(h, w) == pytest.approx(0.95, rel=0.01)


def test_focal_length_px():
    prof = load_profile("ids_ui3860cp")
    assert prof.focal_length_px() == pytest.approx(3.5e-3 / 2.9e-6)
    assert prof.focal_length_px(484) == pytest.approx(3.5e-3 / 2.9e-6 / 4)


# -- bad profiles -------------------------------------------------------------------------------

def _write_modified(tmp_path, section, key, value, base="ids_ui3860cp"):
    import tomli_w

    data = _raw(CAMERAS_DIR / f"{base}.toml")
    if value is None:
        del data[section][key]
    else:
        data[section][key] = value
    path = tmp_path / f"bad_{section}_{key}.toml"
    path.write_text(tomli_w.dumps(data))
    return path


@pytest.mark.parametrize("section,key,value", [
    ("gsf", "p3", -0.5), ("gsf", "p4", 0.0), ("gsf", "p4", -0.2), ("gsf", "p2", None),
    ("sensor", "adc_bits", 17), ("sensor", "adc_bits", 12.5), ("sensor", "full_well_e", None),
    ("sensor", "full_well_e", -1.0), ("sensor", "qe", [0.5, 0.6]), ("sensor", "qe", [0.5, 1.2, 0.3]),
    ("sensor", "prnu", 0.9), ("sensor", "conversion_gain_dn_per_e", 0.0),
    ("sensor", "black_level_dn", 5000), ("sensor", "cfa", "RGBW"), ("sensor", "read_noise_e", "2"),
    ("optics", "f_number", 0), ("optics", "f_number", None), ("camera", "width", None),
    ("camera", "height", 0), ("processing", "bits", 17), ("processing", "bits", 9),
    ("processing", "tf", "rec709"), ("processing", "demosaic", "ahd"),
])
def test_bad_profile_names_file_and_field(tmp_path, section, key, value):
    path = _write_modified(tmp_path, section, key, value)
    with pytest.raises(ProfileError) as ei:
        load_profile(path)
    msg = str(ei.value)
    assert str(path) in msg, msg
    assert f"'{key}'" in msg or f"field {key}" in msg, msg
    assert "\n" not in msg


def test_missing_table_and_malformed_toml(tmp_path):
    import tomli_w

    data = _raw(CAMERAS_DIR / "ids_ui3860cp.toml")
    del data["sensor"]
    p = tmp_path / "nosensor.toml"
    p.write_text(tomli_w.dumps(data))
    with pytest.raises(ProfileError, match=r"nosensor.toml: missing table \[sensor\]"):
        load_profile(p)
    p = tmp_path / "broken.toml"
    p.write_text("[camera\nid = 1\n")
    with pytest.raises(ProfileError, match="broken.toml: malformed TOML"):
        load_profile(p)
    with pytest.raises(ProfileError, match="unknown"):
        load_profile("no_such_camera")
    with pytest.raises(ProfileError, match="no such camera profile"):
        load_profile(tmp_path / "absent.toml")


def test_profile_effects_validated(tmp_path):
    import tomli_w

    data = _raw(CAMERAS_DIR / "ids_ui3860cp.toml")
    data["effects"] = [{"name": "vignetting", "strength": 9.0}]
    p = tmp_path / "fx.toml"
    p.write_text(tomli_w.dumps(data))
    with pytest.raises(ProfileError, match="fx.toml: effects\\[0\\].*strength"):
        load_profile(p)
    data["effects"] = [{"name": "vignetting", "strength": 0.5}]
    p.write_text(tomli_w.dumps(data))
    assert load_profile(p).effects == (("vignetting", {"strength": 0.5}),)


def test_profile_focal_and_fov_sane():
    for path in PROFILES:
        prof = load_profile(path)
        half_w_mm = prof.width * prof.sensor.pixel_pitch_um * 1e-3 / 2
        hfov = 2 * math.degrees(math.atan(half_w_mm / prof.focal_length_mm))
        assert 5 < hfov < 170, (path.name, hfov)
