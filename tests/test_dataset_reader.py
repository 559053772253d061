"""Reader API (simgen.dataset.reader), `simgen verify` on damaged datasets, the optional PyTorch
adapter, and the report helpers / demo report on the ci dataset."""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from simgen.cli import main
from simgen.dataset.reader import CaptureSamples, Dataset, mask_bbox, torch_dataset, verify_dataset
from simgen.demo.report import contact_sheet, markdown_to_html, md_table, overlay_labels
from simgen.io.exr import read_exr
from simgen.io.png import read_png

REPO = Path(__file__).resolve().parent.parent
CI = REPO / "datasets" / "ci.toml"


@pytest.fixture
def copy(ci, tmp_path) -> Path:
    out = tmp_path / "ds"
    shutil.copytree(ci, out)
    return out


def _rehash(root: Path, rel: str):
    """Update the manifest (and the frame record) after a deliberate label edit, so that only
    the label-consistency checks can catch it."""
    man = json.loads((root / "manifest.json").read_text())
    fdir = "/".join(rel.split("/")[:3])
    sub = rel[len(fdir) + 1:]
    rec_path = root / fdir / "frame.json"
    rec = json.loads(rec_path.read_text())
    rec["files"][sub] = hashlib.sha256((root / rel).read_bytes()).hexdigest()
    rec_path.write_text(json.dumps(rec, indent=2) + "\n")
    man["files"][rel] = hashlib.sha256((root / rel).read_bytes()).hexdigest()
    man["files"][f"{fdir}/frame.json"] = hashlib.sha256(rec_path.read_bytes()).hexdigest()
    (root / "manifest.json").write_text(json.dumps(man, indent=2) + "\n")


# ---------------------------------------------------------------------------------------------
# reader


def test_reader_frames_and_captures(ci):
    ds = Dataset(ci, verify=True)
    man = json.loads((ci / "manifest.json").read_text())
    r = man["recipe"]
    assert len(ds) == len(ds.frames) == len(man["frames"])
    assert ds.cameras == r["cameras"] and ds.tfs == r["tfs"]
    caps = list(ds.captures())
    assert len(caps) == sum(len(f["captures"]) for f in man["frames"])
    for level in ("low", "moderate", "high"):
        sub = list(ds.captures(glare_level=level))
        assert sub and all(c.glare_level == level for c in sub)
    cam = r["cameras"][0]
    sel = list(ds.captures(camera=cam, tf="gamma", recommended=True))
    assert len(sel) == len(ds.frames)
    c = sel[0]
    H, W = r["height"], r["width"]
    for img in (c.glare(), c.glare_free(), c.uniform_gt()):
        assert img.shape == (H, W, 3) and img.dtype == np.float32
        assert 0.0 <= img.min() and img.max() <= 1.0
    raw = c.raw()
    assert raw.shape == (H, W, 3) and np.isfinite(raw).all() and raw.max() > 0
    assert c.raw_mosaic().shape == (H, W)
    assert c.paths["glare"].is_file() and c.labels["objects"] == c.frame.objects
    fr = c.frame
    assert fr.depth().shape == (H, W) and fr.instance().dtype == np.uint16
    np.testing.assert_allclose(fr.mix({"glare": 1.0, "ambient": 1.0}),
                               fr.group("glare") + fr.group("ambient"), rtol=1e-6)
    assert fr.intrinsics.shape == (3, 3) and fr.extrinsics.shape == (4, 4)
    assert set(ds.sequences) == {"tunnel_000", "night_road_000"}
    assert ds.mot_gt("tunnel_000").shape[1] == 9


def test_capture_samples_and_torch_adapter(ci):
    s = CaptureSamples(ci, inputs="glare", targets="glare_free", tf="gamma", glare_level="high")
    assert len(s) > 0
    item = s[0]
    assert item["input"].shape == item["target"].shape and item["meta"]["glare_level"] == "high"
    lin = CaptureSamples(ci, inputs="raw_glare", targets="raw_glare_free", tf="gamma")[0]
    assert lin["input"].dtype == np.float32 and lin["input"].max() > 1.0  # linear DN
    assert "torch" not in sys.modules or sys.modules["torch"] is not None
    try:
        import torch  # noqa: F401
    except ImportError:
        with pytest.raises(ImportError, match="needs PyTorch"):
            torch_dataset(ci)
    else:  # pragma: no cover - torch is not a dependency
        td = torch_dataset(ci, tf="gamma")
        x, y = td[0]
        assert tuple(x.shape)[0] == 3


def test_mask_bbox_hand_cases():
    m = np.zeros((5, 7), bool)
    assert mask_bbox(m) is None
    m[1, 2] = True
    assert mask_bbox(m) == [2.0, 1.0, 1.0, 1.0]
    m[3, 5] = True
    assert mask_bbox(m) == [2.0, 1.0, 4.0, 3.0]


# ---------------------------------------------------------------------------------------------
# verify on damaged copies


def _verify_fails(root, capsys, needle):
    rc = main(["verify", str(root)])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 1 and len(err) == 1 and needle in err[0], err
    return err[0]


def test_verify_catches_a_flipped_byte(copy, capsys):
    victim = next(copy.glob("tunnel_000/frames/000000/captures/*/e02/log/glare_free.png"))
    data = bytearray(victim.read_bytes())
    data[len(data) // 2] ^= 0x01
    victim.write_bytes(bytes(data))
    line = _verify_fails(copy, capsys, "sha256 mismatch")
    assert victim.name in line


def test_verify_catches_a_missing_file_and_a_stray_one(copy, capsys):
    victim = next(copy.glob("night_road_000/frames/000000/labels/depth.exr"))
    victim.unlink()
    _verify_fails(copy, capsys, "missing")
    shutil.copy(next(copy.glob("night_road_000/frames/000000/labels/instance.png")), victim)
    (copy / "tunnel_000" / "extra.txt").write_text("x")
    _verify_fails(copy, capsys, "")
    rep = verify_dataset(copy)
    assert any("not in the manifest" in p for p in rep.problems)


def test_verify_catches_a_leftover_temporary(copy, capsys):
    (copy / "tunnel_000" / "frames" / "000000" / ".coco.x1y2.tmp.json").write_text("{")
    _verify_fails(copy, capsys, "leftover temporary")


def test_verify_catches_a_box_that_is_not_its_mask_extent(copy, capsys):
    rel = "tunnel_000/frames/000001/labels/coco.json"
    coco = json.loads((copy / rel).read_text())
    a = max(coco["annotations"], key=lambda a: a["area"])
    a["bbox"][2] += 1  # one pixel wider than the mask
    (copy / rel).write_text(json.dumps(coco))
    _rehash(copy, rel)
    _verify_fails(copy, capsys, "differs from its mask extent")


def test_verify_catches_an_unstable_track_id(copy, capsys):
    rel = "tunnel_000/frames/000001/labels/coco.json"
    coco = json.loads((copy / rel).read_text())
    anns = sorted(coco["annotations"], key=lambda a: a["instance_id"])
    assert len(anns) >= 2
    anns[0]["track_id"], anns[1]["track_id"] = anns[1]["track_id"], anns[0]["track_id"]
    (copy / rel).write_text(json.dumps(coco))
    _rehash(copy, rel)
    rep = verify_dataset(copy)
    assert any("unstable track id" in p for p in rep.problems), rep.problems


def test_verify_catches_a_box_outside_the_image_and_bad_gt(copy, capsys):
    rel = "tunnel_000/frames/000000/labels/coco.json"
    coco = json.loads((copy / rel).read_text())
    coco["annotations"][0]["bbox"][0] = -3.0
    (copy / rel).write_text(json.dumps(coco))
    _rehash(copy, rel)
    rep = verify_dataset(copy)
    assert any("outside the" in p for p in rep.problems)
    rel = "tunnel_000/gt/gt.txt"
    lines = (copy / rel).read_text().splitlines()
    (copy / rel).write_text("\n".join(lines[1:]) + "\n")
    man = json.loads((copy / "manifest.json").read_text())
    man["files"][rel] = hashlib.sha256((copy / rel).read_bytes()).hexdigest()
    (copy / "manifest.json").write_text(json.dumps(man))
    rep = verify_dataset(copy)
    assert any("gt.txt" in p for p in rep.problems)


def test_verify_without_manifest_is_an_input_error(tmp_path, capsys):
    (tmp_path / "d").mkdir()
    assert main(["verify", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert "manifest.json" in err and len(err.strip().splitlines()) == 1


# ---------------------------------------------------------------------------------------------
# report helpers and the demo report


def test_markdown_to_html_subset():
    md = ("# Title\n\nSome *em* and **strong** `a|b` text\ncontinued.\n\n"
          + md_table(["a", "b"], [[1, 2.5], ["x|y", "z"]])
          + "\n- one\n- two\n\n![plot](p.png)\n\n```\ncode <here>\n```\n")
    html = markdown_to_html(md, "t")
    assert "<h1>Title</h1>" in html
    assert "<em>em</em>" in html and "<strong>strong</strong>" in html
    assert "<code>a|b</code>" in html and "continued." in html
    assert "<th>a</th><th>b</th>" in html and "<td>2.5</td>" in html and "<td>x|y</td>" in html
    assert "<ul><li>one</li><li>two</li></ul>" in html
    assert '<img alt="plot" src="p.png">' in html
    assert "code &lt;here&gt;" in html


def test_overlay_and_contact_sheet_geometry():
    img = np.zeros((40, 60, 3), np.uint8)
    out = overlay_labels(img, [{"bbox": [10, 5, 20, 10], "category_id": 1}], [], {1: "car"},
                         text=False)
    # box edges at x = 10 .. 29, y = 5 .. 14 (whole-pixel extents), interior untouched
    assert out[5, 10:30].any(axis=1).all() and out[14, 10:30].any(axis=1).all()
    assert out[5:15, 10].any(axis=1).all() and out[5:15, 29].any(axis=1).all()
    assert not out[7:13, 12:28].any() and not out[16:, :].any()
    sheet = contact_sheet([[img, img], [img, img], [img, img]], ["a", "b"], tile_width=30,
                          pad=2, header_px=10)
    assert sheet.shape == (10 + 2 + 3 * (20 + 2), 2 + 2 * (30 + 2), 3)


def test_stress_test_hook_calls_deglare_stress(monkeypatch, tmp_path):
    import deglare.stress
    import simgen.demo.run as demo

    seen = {}

    def stress_test_markdown(dataset_dir, out_dir):
        seen["args"] = (dataset_dir, out_dir)
        return "## Deglare stress test\n\nok\n"

    monkeypatch.setattr(deglare.stress, "stress_test_markdown", stress_test_markdown)
    assert demo.stress_test_section(str(tmp_path / "ds"), tmp_path) == \
        "## Deglare stress test\n\nok\n"
    assert seen["args"] == (tmp_path / "ds", tmp_path)


def test_demo_report_on_the_ci_dataset(ci, tmp_path, monkeypatch):
    """`simgen demo` machinery on the ci recipe: an existing dataset with the same recipe is
    resumed (nothing re-rendered), the report files appear and the hook's section is included."""
    import simgen.demo.run as demo

    out = tmp_path / "demo"
    shutil.copytree(ci, out / "dataset")
    monkeypatch.setattr(demo, "stress_test_section",
                        lambda d, o: "## Deglare stress test\n\n(hooked)\n")
    s = demo.run_demo(out, recipe=CI, progress=False)
    assert s["rendered"] == 0 and s["verified"] and s["stress_test"]
    md = (out / "report.md").read_text()
    assert "## Contact sheet" in md and "(hooked)" in md and "contact_sheet.png" in md
    assert "<table>" in (out / "report.html").read_text()
    sheet = read_png(out / "contact_sheet.png")
    ds = Dataset(out / "dataset")
    # rows: the informative exposures per (scene, camera) (the demo's rule, applied here by
    # hand), 180-px tiles (320 wide), 5 columns (glare, glare-free, glare alone, GT, labels)
    n_rows = 0
    for scene in {f.scene for f in ds.frames}:
        fr = next(f for f in ds.frames if f.scene == scene)
        for cam in ds.cameras:
            caps = sorted(fr.captures(camera=cam, tf=ds.tfs[0]), key=lambda c: c.exposure_index)
            rec = next(c.exposure_index for c in caps if c.recommended)
            ok = [c.exposure_index for c in caps if c.record["saturated_fraction"] <= 0.10]
            top = ok[-1] if ok else rec
            n_rows += len({rec, top}) + (1 if abs(top - rec) > 1 else 0)
    assert sheet.shape == (18 + 4 + n_rows * (180 + 4), 4 + 5 * (320 + 4), 3)
    assert (out / "radial_profile.png").is_file()
    assert (out / "sweep.png").is_file() and json.loads((out / "summary.json").read_text())
    # the uniform-light ground truth tile differs from the glare tile (the report shows pairs)
    c = next(ds.captures(recommended=True))
    assert not np.array_equal(c.glare(), c.uniform_gt())
    assert read_exr(c.paths["raw_glare"]).shape[2] == 3


def test_reader_exposes_the_noise_free_reference(ci):
    """Every capture stores the noise-free glare-free reference (linear only, float32 EXR, in
    the frame record and the manifest checksums); it is smooth where the capture is noisy, and
    ``deglare`` scores dataset captures against both references."""
    from deglare.dataset_samples import dataset_samples
    from deglare.runner import MethodEntry
    from deglare.scoring import Options, score_samples

    ds = Dataset(ci)
    man = json.loads((ci / "manifest.json").read_text())
    for fr in ds.frames:
        for cap in fr.captures():
            assert cap.has("glare_free_ideal", linear=True)
            assert not cap.has("glare_free_ideal")  # no encoded codes of it
            rel = cap.record["files"]["raw_glare_free_ideal"]
            assert f"{fr.record['dir']}/{rel}" in man["files"]
    cap = ds.frames[0].captures(tf="gamma")[0]
    ref = cap.glare_free_ideal()
    assert ref.dtype == np.float32 and ref.shape == cap.raw("glare_free").shape
    np.testing.assert_array_equal(ref, read_exr(cap.paths["raw_glare_free_ideal"]))
    assert cap.paths["raw_glare_free_ideal"].stat().st_size < 2 * cap.paths[
        "raw_glare_free"].stat().st_size
    # the noise-free image has no pixel-to-pixel noise: its row differences are smaller
    noisy = cap.raw("glare_free").astype(np.float64)
    assert np.abs(np.diff(ref.astype(np.float64), axis=1)).mean() < np.abs(
        np.diff(noisy, axis=1)).mean()
    samples = list(dataset_samples(ci, cameras=[cap.camera], tfs=["gamma"], exposures={0}))
    res = score_samples(samples, [MethodEntry("input", None, "none")],
                        Options(perception=False), source=str(ci))
    for r in res.rows:
        for key in ("psnr_db", "ssim", "log_rmse", "psnr_db_ideal", "ssim_ideal",
                    "log_rmse_ideal"):
            assert np.isfinite(r[key]), key
