"""``deglare apply``: linear EXR and encoded PNG/JPEG round trips, real photos, bad input."""

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.signal import fftconvolve

from deglare.cli import main
from deglare.io import read_image
from deglare.methods.spa import spa
from simgen.camera.gsf import ParametricGSF, save_gsf
from simgen.camera.transfer import encode, quantise
from simgen.io.exr import read_exr, write_exr

REAL = "real/flare7k_test"  # under the shared data (the shared_data fixture)
GSF = ParametricGSF.exp(0.92, 1e-3, 0.5, 0.6)
SAT = 50.0


def capture():
    rng = np.random.default_rng(0)
    H, W = 64, 80
    base = rng.uniform(0, 1, (H // 8, W // 8, 3))
    base[base < 0.35] = 0.0
    X = np.kron(base, np.ones((8, 8, 1))) * 4.0
    X[20:23, 30:33] = 3e4
    k = GSF.kernel(H, W)
    Y = np.stack([fftconvolve(X[:, :, c], k, mode="full")[H - 1:2 * H - 1, W - 1:2 * W - 1]
                  for c in range(3)], axis=-1)
    return np.minimum(Y, SAT).astype(np.float32)


@pytest.fixture()
def gsf_file(tmp_path):
    return str(save_gsf(tmp_path / "g.toml", GSF, {"source": "test"}))


def run_cli(args, capsys):
    rc = main(args)
    out, err = capsys.readouterr()
    return rc, out, err


def test_linear_exr_spa_detects_saturation(tmp_path, gsf_file, capsys):
    Y = capture()
    write_exr(tmp_path / "in.exr", Y)
    rc, out, err = run_cli([("apply"), str(tmp_path / "in.exr"), str(tmp_path / "out.exr"),
                            "--method", "spa", "--gsf", gsf_file, "--json"], capsys)
    assert rc == 0, err
    rep = json.loads(out)
    assert rep["saturation_source"] == "detected"
    np.testing.assert_allclose(rep["saturation"], SAT, rtol=1e-4)
    got = read_exr(tmp_path / "out.exr")
    ref = spa(Y, GSF, saturation=rep["saturation"])
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
    # human output names the detected level
    rc, out, _ = run_cli(["apply", str(tmp_path / "in.exr"), str(tmp_path / "o2.exr"),
                          "--method", "wiener", "--gsf", gsf_file, "--saturation", "60"], capsys)
    assert rc == 0 and "saturation (given): 60" in out


def test_png_16bit_gamma_round_trip(tmp_path, gsf_file, capsys):
    Y = capture()
    codes = quantise(encode(Y / SAT, "gamma"), 16)
    cv2.imwrite(str(tmp_path / "in.png"), np.ascontiguousarray(codes[:, :, ::-1]))
    lin, info = read_image(tmp_path / "in.png", tf="gamma")
    assert info.bits == 16 and info.saturation_source == "detected"
    np.testing.assert_allclose(lin, Y / SAT, atol=2e-4)
    rc, out, err = run_cli(["apply", str(tmp_path / "in.png"), str(tmp_path / "out.png"),
                            "--method", "spa", "--gsf", gsf_file, "--tf", "gamma", "--json"],
                           capsys)
    assert rc == 0, err
    out_codes = cv2.imread(str(tmp_path / "out.png"), cv2.IMREAD_UNCHANGED)
    assert out_codes.dtype == np.uint16 and out_codes.shape == Y.shape
    # glare removed: the dark blocks get darker than in the input
    assert out_codes.astype(float).mean() < codes.astype(float).mean()


def test_encoded_method_on_linear_input(tmp_path, capsys):
    Y = capture()
    write_exr(tmp_path / "in.exr", Y)
    rc, out, err = run_cli(["apply", str(tmp_path / "in.exr"), str(tmp_path / "out.exr"),
                            "--method", "unsharp", "--param", "amount=0", "--json"], capsys)
    assert rc == 0, err
    assert json.loads(out)["tf_encode"] == "gamma"
    # amount = 0 -> identity through encode/decode (values above the clip level are clipped)
    np.testing.assert_allclose(read_exr(tmp_path / "out.exr"), Y, rtol=1e-5, atol=1e-5)


@pytest.mark.slow
@pytest.mark.parametrize("method", ["spa", "dehaze", "local_laplacian"])
def test_real_night_photo(tmp_path, gsf_file, capsys, method, shared_data):
    src = sorted(shared_data(REAL).glob("*.png"))[0]
    rc, out, err = run_cli(["apply", str(src), str(tmp_path / "out.png"), "--method", method,
                            "--gsf", gsf_file, "--json"], capsys)
    assert rc == 0, err
    rep = json.loads(out)
    assert rep["tf"] == "srgb" and rep["bits"] == 8 and rep["saturation_source"] == "detected"
    assert 0 < rep["saturated_fraction"] < 0.05
    a = cv2.imread(str(src))
    b = cv2.imread(str(tmp_path / "out.png"))
    assert a.shape == b.shape and not np.array_equal(a, b)


@pytest.mark.slow
def test_real_photo_folder(tmp_path, gsf_file, capsys, shared_data):
    real = shared_data(REAL)
    rc, out, err = run_cli(["apply", str(real), str(tmp_path / "out"), "--method", "spa",
                            "--gsf", gsf_file, "--json"], capsys)
    assert rc == 0, err
    rows = json.loads(out)
    names = sorted(p.name for p in real.glob("*.png"))
    assert [Path(r["output"]).name for r in rows] == names
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == names
    assert all(r["saturation_source"] == "detected" for r in rows)


def assert_clean_failure(rc, err, out_path, pattern):
    assert rc == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: ") and pattern in lines[0], err
    assert not Path(out_path).exists()
    assert not list(Path(out_path).parent.glob(".*tmp*"))


def test_bad_input_clean_failures(tmp_path, gsf_file, capsys):
    Y = capture()
    write_exr(tmp_path / "in.exr", Y)
    out = tmp_path / "o" / "out.exr"
    (tmp_path / "o").mkdir()
    # a GSF file missing a field
    (tmp_path / "bad.toml").write_text('[gsf]\nmodel = "exp"\np1 = 0.9\np2 = 1e-3\np4 = 0.6\n')
    rc, _, err = run_cli(["apply", str(tmp_path / "in.exr"), str(out), "--method", "spa",
                          "--gsf", str(tmp_path / "bad.toml")], capsys)
    assert_clean_failure(rc, err, out, "missing field 'p3'")
    # an image smaller than the dark-channel patch
    write_exr(tmp_path / "tiny.exr", Y[:10, :10])
    rc, _, err = run_cli(["apply", str(tmp_path / "tiny.exr"), str(out), "--method", "spa",
                          "--gsf", gsf_file], capsys)
    assert_clean_failure(rc, err, out, "smaller than the 15x15")
    # all saturated
    write_exr(tmp_path / "white.exr", np.full((32, 32, 3), 7.0, np.float32))
    rc, _, err = run_cli(["apply", str(tmp_path / "white.exr"), str(out), "--method", "spa",
                          "--gsf", gsf_file], capsys)
    assert_clean_failure(rc, err, out, "every pixel is saturated")
    # NaN pixels
    bad = Y.copy()
    bad[5, 6, 2] = np.nan
    write_exr(tmp_path / "nan.exr", bad)
    rc, _, err = run_cli(["apply", str(tmp_path / "nan.exr"), str(out), "--method", "wiener",
                          "--gsf", gsf_file], capsys)
    assert_clean_failure(rc, err, out, "non-finite value nan at pixel (y=5, x=6, c=2)")
    # a plug-in that cannot be imported; a GSF method without --gsf; mismatched forms
    rc, _, err = run_cli(["apply", str(tmp_path / "in.exr"), str(out), "--method",
                          "no_such_pkg_abc:net"], capsys)
    assert_clean_failure(rc, err, out, "cannot import module 'no_such_pkg_abc'")
    rc, _, err = run_cli(["apply", str(tmp_path / "in.exr"), str(out), "--method", "spa"],
                         capsys)
    assert_clean_failure(rc, err, out, "needs --gsf")
    rc, _, err = run_cli(["apply", str(tmp_path / "in.exr"), str(tmp_path / "o" / "x.png"),
                          "--method", "dehaze"], capsys)
    assert_clean_failure(rc, err, tmp_path / "o" / "x.png", "same form")
    rc, _, err = run_cli(["apply", str(tmp_path / "in.exr"), str(out), "--method", "unsharp",
                          "--param", "nonsense=1"], capsys)
    assert_clean_failure(rc, err, out, "nonsense")


def test_linear_saturation_detection_is_the_clip_plateau():
    """Clipped samples share saturation_dn x white-balance gain; demosaicking overshoots above."""
    from deglare.io import detect_saturation_linear

    rng = np.random.default_rng(0)
    img = rng.uniform(0, 50, (40, 50, 3)).astype(np.float32)
    gains = np.array([1.25, 1.0, 1.5], np.float32)
    img[10:14, 10:14] = 100.0 * gains  # the clip plateau
    img[9, 10:14] = 100.0 * gains * 1.2  # overshoot next to it
    img[:, :, 1][30, 30] = 120.0  # a lone bright sample is no plateau
    lv = detect_saturation_linear(img)
    np.testing.assert_allclose(lv, 100.0 * gains, rtol=1e-4)
    assert np.isinf(detect_saturation_linear(rng.uniform(0, 1, (40, 50, 3)))).all()


def test_camera_model_capture_saturation_detected():
    from deglare.io import detect_saturation_linear
    from simgen.camera.model import Camera
    from simgen.camera.profile import load_profile

    cam = Camera(load_profile("sony_a7r_50mm"))
    X = np.full((48, 64, 3), 2.0)
    X[20:24, 30:34] = 5e4
    cap = cam.expose(X, 10.0, tf="linear", seed=1)
    lv = detect_saturation_linear(cap.linear)
    # white balance, then the white clip, then the (white-preserving) CCM: the clipped samples
    # sit at the capture's linear white level in every channel
    np.testing.assert_allclose(lv, cap.meta["linear_white_dn"], rtol=1e-4)
    # the detected pixels are the ones the camera model flags
    det = (cap.linear >= lv[None, None, :]).any(axis=2)
    assert det.sum() > 0 and not (det & ~cap.saturated).any()
