"""``simgen gap diagnose --real DIR --radiance DIR``: pairing by name, exposures from the
``simgen expose`` sidecars, one joint diagnosis, a generated dataset as the simulator side, and
errors naming the file."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from simgen.camera.model import Camera
from simgen.camera.profile import load_profile
from simgen.cli import main
from simgen.errors import InputError
from simgen.gap.folders import JointGapProblem, pair_folders, row_noise_split
from simgen.io.exr import read_exr, write_exr
from simgen.render.analytic import night_scene

CAM = "ids_ui3860cp"


def _ghost(rad, reflectance=3e-3, blur=3.0):
    """Independent of the registry: the radiance point-mirrored through the centre, blurred by
    a Gaussian and scaled, added to the radiance (a ghost of magnification -1)."""
    g = rad[::-1, ::-1].astype(np.float64)
    g = np.stack([cv2.GaussianBlur(g[:, :, c], (0, 0), blur) for c in range(3)], axis=2)
    return rad + reflectance * g


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    """Three scenes at three exposures; the real captures carry an independently written ghost
    and were exposed by ``simgen expose`` (so the sidecars are the real thing)."""
    d = tmp_path_factory.mktemp("folders")
    rad_dir, real_dir = d / "radiance", d / "real"
    rad_dir.mkdir()
    real_dir.mkdir()
    for i, t in enumerate((20.0, 30.0, 45.0)):
        rad = night_scene(96, 64, seed=10 + i)
        write_exr(rad_dir / f"cap{i}.exr", rad)
        write_exr(d / f"ghosted{i}.exr", _ghost(rad))
        assert main(["expose", str(d / f"ghosted{i}.exr"), "--camera", CAM, "--exposure-ms",
                     str(t), "--tf", "linear", "--seed", str(i), "--out",
                     str(real_dir / f"cap{i}.exr")]) == 0
    return rad_dir, real_dir


def test_pairing_reads_exposures_from_the_sidecars(folders):
    rad_dir, real_dir = folders
    pairs = pair_folders(real_dir, rad_dir, CAM)
    assert [p["name"] for p in pairs] == ["cap0", "cap1", "cap2"]
    assert [p["exposure_ms"] for p in pairs] == [20.0, 30.0, 45.0]
    assert [p["frame"] for p in pairs] == [0, 1, 2]


def test_joint_diagnosis_names_the_independent_ghost(folders, capsys, tmp_path):
    rad_dir, real_dir = folders
    assert main(["gap", "diagnose", "--real", str(real_dir), "--radiance", str(rad_dir),
                 "--camera", CAM, "--candidates", "ghosts,defocus,vignetting", "--json",
                 "--out", str(tmp_path / "rep")]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert (tmp_path / "rep" / "report.md").is_file()
    assert rep["verdict"]["kind"] in ("explained", "partly explained")
    assert rep["verdict"]["effects"][0] == "ghosts"
    assert rep["verdict"]["explained_test"] >= 0.5
    assert len(rep["captures"]) == 3 and "shared" in rep
    # one reflectance for all three captures, near the injected 3e-3 (ghosts' blur differs)
    assert 1e-3 < rep["best"]["params"]["reflectance"] < 9e-3
    for c in rep["captures"]:
        assert c["gap_after_best"] < c["gap_before"]
    assert "gain_ratio" in rep["noise_statistics"]


def test_bad_folders_name_the_file(folders, tmp_path):
    rad_dir, real_dir = folders
    real2 = tmp_path / "real"
    real2.mkdir()
    for f in real_dir.iterdir():
        (real2 / f.name).write_bytes(f.read_bytes())
    (real2 / "cap1.exr.json").unlink()
    with pytest.raises(InputError, match=r"cap1\.exr: no sidecar"):
        pair_folders(real2, rad_dir, CAM)
    (real2 / "cap1.exr.json").write_text(json.dumps({"tf": "linear"}))
    with pytest.raises(InputError, match=r"cap1\.exr\.json.*exposure_ms"):
        pair_folders(real2, rad_dir, CAM)
    (real2 / "cap1.exr.json").write_text(json.dumps({"exposure_ms": 5.0, "camera": "other"}))
    with pytest.raises(InputError, match="camera"):
        pair_folders(real2, rad_dir, CAM)
    (real2 / "cap1.exr.json").unlink()
    (real2 / "cap1.exr").rename(real2 / "extra.exr")
    with pytest.raises(InputError, match="extra.exr: no radiance named 'extra'"):
        pair_folders(real2, rad_dir, CAM)
    (real2 / "extra.exr").unlink()
    with pytest.raises(InputError, match=r"cap1\.exr: no real capture"):
        pair_folders(real2, rad_dir, CAM)
    # the CLI: exit 2 with the message; one file and one folder is refused
    assert main(["gap", "diagnose", "--real", str(real2), "--radiance", str(rad_dir),
                 "--camera", CAM]) != 0
    assert main(["gap", "diagnose", "--real", str(real_dir / "cap0.exr"), "--radiance",
                 str(rad_dir), "--camera", CAM, "--exposure-ms", "20"]) != 0


def test_single_capture_refuses_sequence_only_candidates(folders, capsys):
    rad_dir, real_dir = folders
    code = main(["gap", "diagnose", "--real", str(real_dir / "cap0.exr"), "--radiance",
                 str(rad_dir / "cap0.exr"), "--camera", CAM, "--exposure-ms", "20",
                 "--candidates", "ghosts,row_temporal"])
    assert code != 0
    assert "several captures" in capsys.readouterr().err


def test_row_noise_split_tells_temporal_from_fixed_rows():
    """Row offsets written in the test: 8 DN fixed per row in every capture plus 5 DN new per
    capture, on a flat scene; the split must recover both."""
    from simgen.gap.diagnose import GapProblem

    prof = load_profile(CAM)
    cam = Camera(prof, effects=[])
    rad = np.full((80, 64, 3), 3.0)
    rng = np.random.default_rng(3)
    fixed = 8.0 * rng.standard_normal(80)
    parts = []
    for i in range(6):
        real = cam.capture(cam.optical_image(rad), 20.0, seed=i, white_balance="none").linear
        real = real + (fixed + 5.0 * rng.standard_normal(80))[:, None, None]
        parts.append(GapProblem(rad, real.astype(np.float64), cam, 20.0))
    r = row_noise_split(JointGapProblem(parts))
    K = prof.sensor.conversion_gain_dn_per_e
    assert 3.5 < r["row_temporal_dn"] < 6.5
    assert 5.5 < r["row_fpn_dn"] < 11.0
    assert r["row_temporal_e"] == pytest.approx(r["row_temporal_dn"] / K)
    # without the row offsets both parts are ~0 (below 1 DN)
    clean = [GapProblem(rad, cam.capture(cam.optical_image(rad), 20.0, seed=10 + i,
                                         white_balance="none").linear.astype(np.float64),
                        cam, 20.0) for i in range(4)]
    r0 = row_noise_split(JointGapProblem(clean))
    assert r0["row_temporal_dn"] < 1.0 and r0["row_fpn_dn"] < 1.5


@pytest.mark.slow
def test_a_generated_dataset_as_the_simulator_side(ci, tmp_path, capsys):
    """The real folder holds the dataset's own glare captures (ids_ui3860cp, recommended
    exposure) named after their frames; against the dataset's radiance, nothing is missing."""
    from simgen.dataset.reader import Dataset
    from simgen.gap.folders import dataset_frame_key

    ds = Dataset(ci)
    for cap in ds.captures(camera=CAM, recommended=True):
        name = dataset_frame_key(cap.frame.id)
        write_exr(tmp_path / f"{name}.exr", cap.raw("glare"))
        (tmp_path / f"{name}.exr.json").write_text(json.dumps({
            "exposure_ms": cap.exposure_ms, "tf": "linear", "camera": CAM,
            "white_balance_gains": cap.record.get("white_balance_gains", [1, 1, 1]),
            "ccm": cap.record.get("ccm")}))
    assert main(["gap", "diagnose", "--real", str(tmp_path), "--radiance", str(ci),
                 "--camera", CAM, "--candidates", "ghosts,vignetting", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert len(rep["captures"]) == len(ds.frames)
    assert rep["verdict"]["kind"] == "no gap", rep["verdict"]["text"]
    assert read_exr(tmp_path / f"{rep['captures'][0]['name']}.exr").shape[2] == 3


def test_single_capture_undoes_the_sidecar_white_balance_and_ccm(folders, capsys):
    """One ``simgen expose`` capture (default colour: WB, then the CCM) of the plain radiance,
    diagnosed alone: its sidecar's gains and CCM are undone, so nothing is missing; an explicit
    ``--wb-gains 1,1,1 --ccm`` identity (colour left in) leaves a gap the diagnosis sees."""
    rad_dir, real_dir = folders
    d = real_dir.parent / "single"
    d.mkdir(exist_ok=True)
    rad = read_exr(rad_dir / "cap1.exr")
    assert main(["expose", str(rad_dir / "cap1.exr"), "--camera", CAM, "--exposure-ms", "30",
                 "--tf", "linear", "--seed", "3", "--out", str(d / "plain.exr")]) == 0
    capsys.readouterr()
    side = json.loads((d / "plain.exr.json").read_text())
    assert side.get("ccm") is not None and side["white_balance_gains"][0] > 1.5
    base = ["gap", "diagnose", "--radiance", str(rad_dir / "cap1.exr"), "--real",
            str(d / "plain.exr"), "--camera", CAM, "--exposure-ms", "30",
            "--candidates", "ghosts,vignetting", "--json"]
    assert main(base) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["verdict"]["kind"] == "no gap", rep["verdict"]["text"]
    assert main(base + ["--wb-gains", "1,1,1", "--ccm", "1,0,0,0,1,0,0,0,1"]) == 0
    wrong = json.loads(capsys.readouterr().out)
    assert wrong["verdict"]["kind"] != "no gap" and wrong["gap_before"] > rep["gap_before"]
    assert rad.shape[2] == 3
    assert main(base + ["--ccm", "1,0,0,0,1,0"]) != 0
    assert "--ccm" in capsys.readouterr().err
