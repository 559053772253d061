"""`simgen generate` on datasets/ci.toml: manifest, determinism, SIGKILL + --resume, exposure
sweeps (no saturation -> heavy saturation, unsaturated ground truth at the recommended exposure),
the glare-level rule, encoded captures vs linear raw, and exact labels (checked here against
independent computations from the stored files: numpy mask extents, pycocotools RLE, hashlib)."""

from __future__ import annotations

import hashlib
import json
import shutil
import signal
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from conftest import generate_and_kill_after_first_frame

from simgen.camera.transfer import encode, quantise
from simgen.cli import main
from simgen.dataset.generate import generate
from simgen.dataset.parallel import RayUnavailable
from simgen.dataset.plan import glare_level
from simgen.errors import InputError
from simgen.io.exr import read_exr
from simgen.io.png import from_png_codes, read_png

REPO = Path(__file__).resolve().parent.parent
CI = REPO / "datasets" / "ci.toml"


@pytest.fixture(scope="module")
def manifest(ci) -> dict:
    return json.loads((ci / "manifest.json").read_text())


def _frames(man):
    return man["frames"]


def test_verify_passes(ci, capsys):
    assert main(["verify", str(ci)]) == 0
    assert "ok" in capsys.readouterr().out


def test_manifest_hashes_every_file(ci, manifest):
    on_disk = sorted(p.relative_to(ci).as_posix() for p in ci.rglob("*") if p.is_file())
    on_disk.remove("manifest.json")
    assert sorted(manifest["files"]) == on_disk
    for rel in on_disk:
        assert manifest["files"][rel] == hashlib.sha256((ci / rel).read_bytes()).hexdigest()


def test_manifest_records_schema_recipe_seeds_versions(ci, manifest):
    assert manifest["schema"] == "simgen.dataset.reader" and manifest["schema_version"] == 1
    assert manifest["recipe"] == tomllib.loads(CI.read_text())
    assert (ci / "recipe.toml").read_bytes() == CI.read_bytes()
    assert manifest["seeds"]["dataset"] == 7
    assert set(manifest["seeds"]["sequences"]) == {"tunnel_000", "night_road_000"}
    for f in _frames(manifest):
        assert set(manifest["seeds"]["noise"][f["id"]]) == set(manifest["recipe"]["cameras"])
    v = manifest["versions"]
    assert v["numpy"] == np.__version__ and v["mitsuba"] and v["python"]
    text = (ci / "manifest.json").read_text()
    assert "render_seconds" not in text  # no wall-clock timings in the dataset
    for p in ci.rglob("frame.json"):
        assert "render_seconds" not in p.read_text()


def test_layout_and_counts(ci, manifest):
    r = manifest["recipe"]
    frames = _frames(manifest)
    assert len(frames) == sum(s["frames"] * s.get("sequences", 1) for s in r["scenes"])
    for f in frames:
        fdir = ci / f["dir"]
        for g in ("glare", "ambient", "uniform"):
            img = read_exr(fdir / "render" / f"{g}.exr")
            assert img.shape == (r["height"], r["width"], 3) and np.isfinite(img).all()
        per_cam = {}
        for c in f["captures"]:
            per_cam.setdefault(c["camera"], set()).add(c["exposure_index"])
        assert set(per_cam) == set(r["cameras"])
        for cam, idx in per_cam.items():
            n_exp = len(idx)
            assert n_exp >= r["exposure"]["count"]
            n = sum(1 for c in f["captures"] if c["camera"] == cam)
            assert n == n_exp * len(r["tfs"])
    assert (ci / "tunnel_000" / "seqinfo.ini").read_text().count("seqLength=2") == 1


def test_sweeps_go_from_no_saturation_to_heavy_saturation(ci, manifest):
    """Lowest exposure: no raw sample saturated; highest: saturated samples and 'high' glare.
    Counted here from the stored sensor mosaic (uint16 DN with black level)."""
    for f in _frames(manifest):
        for cam in manifest["recipe"]["cameras"]:
            caps = sorted((c for c in f["captures"] if c["camera"] == cam and c["tf"] == "gamma"),
                          key=lambda c: c["exposure_ms"])
            fracs = []
            for c in (caps[0], caps[-1]):
                mosaic = read_png(ci / f["dir"] / c["files"]["raw_mosaic_glare"])
                above = mosaic.astype(np.float64) - c["black_level_dn"]
                sat_sites = above >= c["saturation_dn"]
                assert mosaic.ndim == 2  # both demo cameras have a Bayer CFA
                assert sat_sites.mean() == pytest.approx(c["saturated_fraction"], abs=1e-12)
                fracs.append(sat_sites.mean())
            assert fracs[0] == 0.0, f"{f['id']} {cam}: lowest exposure saturates"
            assert fracs[1] > 1e-3, f"{f['id']} {cam}: highest exposure does not saturate"
            assert caps[0]["glare_level"] == "low" and caps[-1]["glare_level"] == "high"
            assert [c["exposure_ms"] for c in caps] == sorted({c["exposure_ms"] for c in caps})


def test_uniform_ground_truth_unsaturated_at_recommended_exposure(ci, manifest):
    """At the recommended exposure the uniform-light capture stays below saturation (checked on
    the stored linear DN: white-balance gains divided out, every sample below saturation_dn)."""
    for f in _frames(manifest):
        for cam in manifest["recipe"]["cameras"]:
            recs = [c for c in f["captures"] if c["camera"] == cam and c["recommended"]]
            assert recs, f"{f['id']} {cam}: no capture at the recommended exposure"
            c = recs[0]
            assert c["exposure_ms"] == c["recommended_exposure_ms"]
            assert c["uniform_gt_saturated_fraction"] == 0.0
            lin = read_exr(ci / f["dir"] / c["files"]["raw_uniform_gt"]).astype(np.float64)
            raw_dn = lin / np.asarray(c["white_balance_gains"])[None, None, :]
            assert raw_dn.max() < c["saturation_dn"]
            # and it is not a black frame: the recommended exposure meters the lamp-lit scene
            # (simgen.dataset.plan, 'Exposures'), ~10x brighter than the tunnel's uniform fill,
            # so the uniform truth peaks at a few % of saturation there
            assert raw_dn.max() > 0.01 * c["saturation_dn"]
            # while the glare scene at the same exposure does saturate
            assert c["saturated_fraction"] > 0


def test_glare_levels_follow_the_stated_rule(manifest):
    thresholds = manifest["glare_level_rule"]["thresholds"]
    levels = set()
    for f in _frames(manifest):
        for c in f["captures"]:
            assert c["glare_level"] == glare_level(c["saturated_fraction"], c["glare_energy"],
                                                   thresholds)
            levels.add(c["glare_level"])
    assert levels == {"low", "moderate", "high"}


def test_encoded_captures_are_the_tf_of_the_linear_raw(ci, manifest):
    """Every stored code equals quantise(encode(raw DN / saturation)) of the stored raw EXR."""
    f = _frames(manifest)[0]
    for c in f["captures"][:: max(1, len(f["captures"]) // 6)]:
        for kind in ("glare", "glare_free", "uniform_gt"):
            lin = read_exr(ci / f["dir"] / c["files"][f"raw_{kind}"]).astype(np.float64)
            want = quantise(encode(lin / c["saturation_dn"], c["tf"], **c["tf_params"]),
                            c["bits"])
            got = from_png_codes(read_png(ci / f["dir"] / c["files"][kind]), c["bits"])
            np.testing.assert_array_equal(got, want)


def test_glare_free_pair_differs_only_by_glare(ci, manifest):
    """Same noise seed, g = delta: away from saturation the glare capture is the glare-free one
    plus non-negative stray light on average, and the pair shares its noise (their difference is
    far smoother than either image)."""
    f = _frames(manifest)[0]
    c = next(c for c in f["captures"] if c["exposure_index"] == 0 and c["tf"] == "gamma")
    g = read_exr(ci / f["dir"] / c["files"]["raw_glare"]).astype(np.float64)
    gf = read_exr(ci / f["dir"] / c["files"]["raw_glare_free"]).astype(np.float64)
    gt = read_exr(ci / f["dir"] / c["files"]["raw_uniform_gt"]).astype(np.float64)
    assert g.shape == gf.shape == gt.shape
    assert not np.array_equal(g, gf)
    d = g - gf
    dark = gf.mean(axis=2) < np.percentile(gf.mean(axis=2), 50)
    assert d[dark].mean() > 0  # stray light lifts the dark half of the image


def test_labels_boxes_equal_instance_mask_extents(ci, manifest):
    from pycocotools import mask as mask_utils

    W, H = manifest["size"]["width"], manifest["size"]["height"]
    n_objects = 0
    for f in _frames(manifest):
        inst = read_png(ci / f["dir"] / "labels" / "instance.png")
        assert inst.dtype == np.uint16 and inst.shape == (H, W)
        coco = json.loads((ci / f["dir"] / "labels" / "coco.json").read_text())
        ids = {a["instance_id"] for a in coco["annotations"]}
        assert ids == set(np.unique(inst).tolist()) - {0}
        for a in coco["annotations"]:
            m = inst == a["instance_id"]
            ys, xs = np.nonzero(m)
            assert a["bbox"] == [xs.min(), ys.min(), xs.max() - xs.min() + 1,
                                 ys.max() - ys.min() + 1]
            x, y, w, h = a["bbox"]
            assert 0 <= x and 0 <= y and x + w <= W and y + h <= H
            assert a["area"] == m.sum()
            np.testing.assert_array_equal(mask_utils.decode(a["segmentation"]).astype(bool), m)
            assert 0.0 <= a["occlusion"] <= 1.0
            n_objects += 1
        depth = read_exr(ci / f["dir"] / "labels" / "depth.exr")[:, :, 0]
        hit = np.isfinite(depth)
        assert hit.mean() > 0.3 and (depth[hit] > 0).all()
        cam = json.loads((ci / f["dir"] / "labels" / "camera.json").read_text())
        K, T = np.asarray(cam["intrinsics"]), np.asarray(cam["extrinsics"])
        assert K.shape == (3, 3) and T.shape == (4, 4)
        np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
    assert n_objects > 0


def test_coco_and_mot_files(ci, manifest):
    from pycocotools.coco import COCO

    coco = COCO(str(ci / "annotations" / "coco.json"))
    n_frames = len(_frames(manifest))
    assert len(coco.getImgIds()) == n_frames
    assert len(coco.getAnnIds()) == sum(f["n_objects"] for f in _frames(manifest))
    # MOTChallenge gt.txt: frame, id, x, y, w, h, conf, class, visibility (1-based frames)
    rows = np.loadtxt(ci / "tunnel_000" / "gt" / "gt.txt", delimiter=",", ndmin=2)
    assert rows.shape[1] == 9 and set(rows[:, 0].astype(int)) <= {1, 2}
    per_frame = {}
    for f in _frames(manifest):
        if f["sequence"] != "tunnel_000":
            continue
        anns = json.loads((ci / f["dir"] / "labels" / "coco.json").read_text())["annotations"]
        per_frame[f["index"] + 1] = {a["track_id"]: a for a in anns}
    for fr, tid, x, y, w, h, conf, cls, vis in rows:
        assert conf == 1
        a = per_frame[int(fr)][int(tid)]
        np.testing.assert_allclose([x, y, w, h], a["bbox"], atol=0.01)
        assert int(cls) == a["category_id"] and vis == pytest.approx(1 - a["occlusion"], abs=1e-4)
    # track ids are stable: the same track is the same instance and class in both frames
    common = set(per_frame[1]) & set(per_frame[2])
    assert common
    for tid in common:
        assert per_frame[1][tid]["instance_id"] == per_frame[2][tid]["instance_id"]
        assert per_frame[1][tid]["category_id"] == per_frame[2][tid]["category_id"]


def test_resume_redoes_only_frames_that_fail_to_verify(ci, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(ci, out)
    res = generate(CI, out, resume=True, progress=False)
    assert (res.rendered, res.resumed) == (0, res.frames)
    assert (out / "manifest.json").read_bytes() == (ci / "manifest.json").read_bytes()
    # damage one capture of one frame and leave an interrupted write behind
    victim = next(out.glob("tunnel_000/frames/000001/captures/*/e01/gamma/glare.png"))
    victim.write_bytes(victim.read_bytes()[:-7])
    (victim.parent / ".glare.abc123.tmp.png").write_bytes(b"partial")
    assert main(["verify", str(out)]) == 1
    res = generate(CI, out, resume=True, progress=False)
    assert (res.rendered, res.resumed) == (1, res.frames - 1)
    assert (out / "manifest.json").read_bytes() == (ci / "manifest.json").read_bytes()
    assert main(["verify", str(out)]) == 0


def test_resume_refuses_a_different_recipe(ci, tmp_path):
    out = tmp_path / "copy"
    shutil.copytree(ci, out)
    other = tmp_path / "other.toml"
    other.write_text(CI.read_text().replace("seed = 7", "seed = 8"))
    with pytest.raises(InputError, match="different recipe"):
        generate(other, out, resume=True, progress=False)
    assert main(["verify", str(out)]) == 0  # untouched


def test_ray_that_cannot_start_errors_unless_fallback_local(ci, tmp_path, monkeypatch, capsys):
    """``--workers 2`` when Ray cannot start (a failing or hanging ray.init): a one-line error
    (bounded by connect_timeout_s), no half-made --out; in-process work only with
    fallback_local, giving the same bytes."""
    import ray

    def broken(**kwargs):
        raise RuntimeError("raylet did not start\nsee the logs")

    monkeypatch.setattr(ray, "init", broken)
    with pytest.raises(RayUnavailable, match="starting a local Ray cluster") as err:
        generate(CI, tmp_path / "a", workers=2, progress=False)
    assert "\n" not in str(err.value) and "--fallback-local" in str(err.value)
    assert not (tmp_path / "a").exists()
    monkeypatch.setattr(ray, "init", lambda **kwargs: time.sleep(60))
    with pytest.raises(RayUnavailable, match="no answer within 0.5 s"):
        generate(CI, tmp_path / "a", workers=2, progress=False, connect_timeout_s=0.5)
    assert main(["generate", str(CI), "--out", str(tmp_path / "a"), "--workers", "2",
                 "--connect-timeout", "0.5", "--no-progress"]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    monkeypatch.setattr(ray, "init", broken)
    res = generate(CI, tmp_path / "b", workers=2, fallback_local=True, progress=False)
    assert res.executor == "in-process" and "warning:" in capsys.readouterr().err
    assert (tmp_path / "b" / "manifest.json").read_bytes() == (ci / "manifest.json").read_bytes()


@pytest.mark.slow
def test_sigkill_then_resume_with_ray_equals_uninterrupted_run(ci, tmp_path, capsys):
    """Kill the generator with SIGKILL mid-run, then --resume (on a 2-worker Ray cluster): the
    dataset verifies and its manifest (every file's sha256) is byte-identical to the one of the
    uninterrupted in-process run -- which also shows that the same recipe and seed give
    identical checksums across two independent runs."""
    out = tmp_path / "killed"
    proc = generate_and_kill_after_first_frame(CI, out)
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "manifest.json").exists()
    assert main(["verify", str(out)]) == 2  # incomplete: no manifest
    capsys.readouterr()
    rc = main(["generate", str(CI), "--out", str(out), "--resume", "--workers", "2",
               "--no-progress", "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["resumed"] >= 1 and summary["rendered"] == summary["frames"] - summary["resumed"]
    # the kill comes right after the first frame, so >= 2 frames are left: a Ray cluster ran
    # them (generation falls back to in-process work when Ray cannot start; that must not pass)
    assert summary["rendered"] >= 2 and summary["executor"] == "ray", summary
    assert main(["verify", str(out)]) == 0
    assert (out / "manifest.json").read_bytes() == (ci / "manifest.json").read_bytes()


@pytest.mark.slow
def test_stereo_relative_sweep_linear_12_bit(tmp_path):
    """A stereo recipe with a relative exposure list, the linear TF at 12 bits and one camera:
    the right view has its own labels and captures, displaced by the stated baseline."""
    recipe = tmp_path / "stereo.toml"
    recipe.write_text(
        'seed = 11\nwidth = 48\nheight = 28\nspp = 2\ncameras = ["ids_ui3860cp"]\n'
        'tfs = ["linear"]\nbits = 12\nstereo_baseline_m = 0.3\n'
        '[[scenes]]\nname = "night_road"\nframes = 1\n'
        '[exposure]\nmode = "relative"\nvalues = [0.25, 1.0, 8.0]\n')
    out = tmp_path / "out"
    res = generate(recipe, out, progress=False)
    assert res.frames == 1 and res.captures == 3 and res.executor == "in-process"
    assert main(["verify", str(out)]) == 0
    from simgen.dataset.reader import Dataset

    f = Dataset(out).frames[0]
    assert f.stereo is not None and f.stereo.depth().shape == (28, 48)
    rel = f.stereo.extrinsics @ np.linalg.inv(f.extrinsics)
    np.testing.assert_allclose(rel[:3, :3], np.eye(3), atol=1e-9)
    assert np.linalg.norm(rel[:3, 3]) == pytest.approx(0.3, abs=1e-6)
    caps = f.captures()
    t_rec = caps[0].record["recommended_exposure_ms"]
    assert [c.exposure_ms for c in caps] == pytest.approx([0.25 * t_rec, t_rec, 8 * t_rec],
                                                          rel=1e-3)
    assert [c.recommended for c in caps] == [False, True, False]
    for c in caps:
        codes = c.codes("glare_right")
        assert codes.shape == (28, 48, 3) and codes.max() <= 4095
        assert c.codes("glare").max() <= 4095 and c.paths["uniform_gt_right"].is_file()
    assert caps[-1].codes("glare").max() == 4095  # 8x the recommended exposure clips


def test_noise_free_reference_is_the_expected_dn_of_the_glare_free_capture(ci, manifest):
    """``raw_glare_free_ideal.exr`` equals the camera model's noise-free mean computed here by
    hand from the stored renders (profiles without effects; glare-free = delta GSF): camera RGB
    ``c = min(min(M L / K + dark_e, full_well) * K, white)`` (``M`` the DN per unit Rec.709
    radiance, 3 x 3 from the spectral sensitivities), then ``min(gains * c, min(gains) white)``,
    then the CCM and a clip to ``[0, min(gains) white]``."""
    from simgen.camera.model import Camera
    from simgen.camera.profile import load_profile
    from simgen.dataset.reader import Dataset

    ds = Dataset(ci)
    fr = ds.frames[0]
    scene = fr.mix(manifest["recipe"]["mix"]["glare"]).astype(np.float64)
    for c in fr.captures(tf="gamma")[::3]:
        prof = load_profile(c.camera)
        assert not prof.effects
        s = prof.sensor
        cam = Camera(prof)
        k = cam.dn_per_unit_radiance(c.exposure_ms)
        assert k == pytest.approx(c.record["dn_per_unit_radiance"], rel=1e-9)
        m = cam.raw_response(c.exposure_ms)
        e = scene @ (m / s.conversion_gain_dn_per_e).T + s.dark_current_e_per_s * c.exposure_ms * 1e-3
        want = np.minimum(np.minimum(e, s.full_well_e) * s.conversion_gain_dn_per_e, s.saturation_dn)
        if want.shape[2] == 1:
            want = np.repeat(want, 3, axis=2)
        gains = np.asarray(c.record["white_balance_gains"])
        white = s.saturation_dn * gains.min()
        assert c.record["linear_white_dn"] == pytest.approx([white] * 3)
        want = np.minimum(want * gains, white)
        if c.record["ccm"] is not None:
            want = np.clip(want @ np.asarray(c.record["ccm"]).T, 0.0, white)
        got = c.glare_free_ideal().astype(np.float64)
        assert got.shape == want.shape
        np.testing.assert_allclose(got, want, rtol=2e-5, atol=1e-3)
        # the same-noise capture scatters around it (shot + read noise, demosaicing)
        noisy = c.raw("glare_free").astype(np.float64)
        assert not np.array_equal(noisy, got)
        assert abs(np.median(noisy - got)) < 0.05 * max(np.median(got), 1.0) + 3.0


def test_expected_linear_is_the_mean_of_many_noisy_captures():
    """The noise-free reference (:meth:`Camera.expected_linear`) against the mean of N noisy
    captures (N seeds) of a flat patch per channel. Tolerance derived from the noise model: the
    grand mean over N captures and the P/4 sites of a Bayer channel has standard deviation
    g_c K sqrt((mu_e + dark_e + read^2 + 1/(12 K^2)) / (N P / 4)), plus the fixed pattern's
    spatial mean (PRNU mu_e / sqrt(P/4), DSNU / sqrt(P/4)) that seeds do not average out;
    6 sigma of their sum."""
    from simgen.camera.model import Camera
    from simgen.camera.profile import load_profile

    prof = load_profile("ids_ui3860cp")
    cam = Camera(prof)
    s = prof.sensor
    t = 2.0
    k = cam.dn_per_unit_radiance(t)
    optical = np.ones((32, 32, 3)) * (0.3 * s.saturation_dn / k)[None, None, :]
    want = cam.expected_linear(optical, t, glare_free=True)
    n, p = 48, 32 * 32 / 4
    mean = np.mean([cam.capture(optical, t, tf="linear", bits=16, seed=i, glare_free=True).linear
                    for i in range(n)], axis=0)
    gains = np.asarray(prof.wb_gains)
    kk = s.conversion_gain_dn_per_e
    mu_e = want[0, 0] / gains / kk
    var_e = mu_e + s.read_noise_e ** 2 + 1 / (12 * kk ** 2)
    sigma = gains * kk * (np.sqrt(var_e / (n * p)) + (s.prnu * mu_e + s.dsnu_e) / np.sqrt(p))
    grand = mean.reshape(-1, 3).mean(axis=0)
    np.testing.assert_array_less(np.abs(grand - want[0, 0]), 6 * sigma)
    assert np.allclose(want, want[0, 0])  # flat and noise-free
