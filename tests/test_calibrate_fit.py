"""The GSF fit on pairs made by code that does not share the project's convolution.

Reference: ``scipy.signal.convolve2d`` (direct spatial convolution) with a kernel built here from
the GSF formula ``g = p1 delta + sum_k b_k exp(-a_k r^c_k)`` at integer offsets (r = hypot),
``(2H-1) x (2W-1)``, cropped to the frame (zero padding); the disk ``l_in`` is a supersampled
coverage map. Known parameters must come back.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import convolve2d

from simgen.calibrate.fit import (
    CalibrationPair,
    calibrate,
    fit_samples,
    model_values,
    sample_pairs,
)
from simgen.cli import main
from simgen.io.exr import write_exr


def disk(H, W, cy, cx, radius, value, ss=8):
    yy = (np.arange(H * ss) + 0.5) / ss - 0.5
    xx = (np.arange(W * ss) + 0.5) / ss - 0.5
    m = ((yy[:, None] - cy) ** 2 + (xx[None, :] - cx) ** 2 <= radius * radius).astype(float)
    return value * m.reshape(H, ss, W, ss).mean(axis=(1, 3))


def kernel(H, W, p1, terms):
    dy = np.arange(-(H - 1), H)[:, None]
    dx = np.arange(-(W - 1), W)[None, :]
    r = np.sqrt(dy * dy + dx * dx)
    k = np.zeros(r.shape)
    for b, a, c in terms:
        k += b * np.exp(-a * r ** c)
    k[H - 1, W - 1] += p1
    return k


def direct(lin, p1, terms):
    H, W = lin.shape
    return convolve2d(lin, kernel(H, W, p1, terms), mode="full")[H - 1:2 * H - 1, W - 1:2 * W - 1]


def g_true(r, p1, terms):
    r = np.asarray(r, float)
    g = sum(b * np.exp(-a * r ** c) for b, a, c in terms)
    return g + np.where(r == 0, p1, 0.0)


H, W = 40, 56
LIN = disk(H, W, 17.3, 25.6, 2.1, 1.0e5)
EXP = (0.9, [(2.0e-3, 0.35, 0.8)])
SUM = (0.95, [(1.6e-2, 0.9, 1.0), (1.0e-4, 3.0, 0.3)])


def test_model_equals_direct_convolution_at_samples():
    capt = direct(LIN, *EXP)
    pair = CalibrationPair("a", LIN, capt, None, 1e-6, "ref")
    s = sample_pairs([pair])[0]
    nat = np.array([EXP[0], *EXP[1][0]])
    m, J = model_values(s, nat, 1, jac=True)
    np.testing.assert_allclose(m, capt[s.ys, s.xs], rtol=1e-10)
    # analytic Jacobian (theta = p1, log b, log a, c) against central differences
    from simgen.calibrate.fit import natural_to_theta, theta_to_natural

    th = natural_to_theta(nat, 1)
    for i in range(4):
        d = np.zeros(4)
        d[i] = 1e-6
        fd = (model_values(s, theta_to_natural(th + d, 1), 1)[0]
              - model_values(s, theta_to_natural(th - d, 1), 1)[0]) / 2e-6
        np.testing.assert_allclose(J[:, i], fd, rtol=1e-5, atol=1e-9 * np.abs(m).max())


@pytest.mark.parametrize("weighting", ["snr", "pixel"])
def test_exact_recovery_exp(weighting):
    capt = direct(LIN, *EXP)
    pair = CalibrationPair("a", LIN, capt, None, 1e-6, "ref")
    cal = calibrate([pair], "exp", weighting=weighting)
    p = cal.joint.params
    np.testing.assert_allclose([p["p1"], p["p2"], p["p3"], p["p4"]],
                               [EXP[0], *EXP[1][0]], rtol=1e-5)
    assert cal.joint.rmse_log < 1e-6


def test_exact_recovery_exp_sum():
    capt = direct(LIN, *SUM)
    pair = CalibrationPair("a", LIN, capt, None, 1e-6, "ref")
    r = fit_samples(sample_pairs([pair]), "exp-sum", 2)
    r_ = np.arange(0, 60.0)
    np.testing.assert_allclose(r.gsf.radial(r_), g_true(r_, *SUM), rtol=1e-4)


def test_noisy_recovery_within_3_percent(rng):
    """Gaussian noise with a known sigma map: g within 3 % where the glare is above 5 sigma."""
    lin = disk(64, 80, 30.4, 41.2, 1.6, 1.0e6)
    true = (0.92, [(0.02, 4.0, 0.25)])
    clean = direct(lin, *true)
    floor = 1e-3 * clean.min()
    sigma = np.sqrt(floor ** 2 + (0.003 * clean) ** 2)
    capt = clean + sigma * rng.standard_normal(clean.shape)
    pair = CalibrationPair("a", lin, capt, sigma, floor, "noisy")
    r = fit_samples(sample_pairs([pair]), "exp")
    yy, xx = np.indices(clean.shape)
    rho = np.hypot(yy - 30.4, xx - 41.2)
    radii = np.unique(np.round(rho[clean >= 5 * sigma]))
    err = np.abs(r.gsf.radial(radii) / g_true(radii, *true) - 1)
    assert err.max() < 0.03
    # and the pixel weighting (the plain mean of Alam, Kaleem and Kelouwani 2024) with the same
    # data is also a consistent estimator
    r2 = fit_samples(sample_pairs([pair]), "exp", weighting="pixel")
    err2 = np.abs(r2.gsf.radial(radii[radii >= 2]) / g_true(radii[radii >= 2], *true) - 1)
    assert err2.max() < 0.1


def test_joint_fit_of_two_positions_equals_truth_and_alpha_matters():
    a = direct(disk(H, W, 12.2, 14.7, 1.5, 1e5), *EXP)
    la = disk(H, W, 12.2, 14.7, 1.5, 1e5)
    other = (0.8, [(5e-3, 0.5, 0.7)])
    lb = disk(H, W, 25.0, 35.5, 1.9, 1e5)
    b = direct(lb, *other)
    pa = CalibrationPair("A", la, a, None, 1e-6, "A")
    pb = CalibrationPair("B", lb, b, None, 1e-6, "B")
    cal = calibrate([pa, pb], "exp")
    # each camera alone recovers its own GSF
    np.testing.assert_allclose(cal.single["A"].params["p3"], EXP[1][0][1], rtol=1e-4)
    np.testing.assert_allclose(cal.single["B"].params["p3"], other[1][0][1], rtol=1e-4)
    # the joint fit is a compromise: worse on each than its own single fit
    assert cal.joint.per_camera_rmse["A"] > cal.single["A"].rmse_log
    # weighting camera A up moves the joint fit towards A
    cal10 = calibrate([pa, pb], "exp", alpha={"A": 100.0}, per_camera=False)
    assert cal10.joint.per_camera_rmse["A"] < cal.joint.per_camera_rmse["A"]
    assert cal10.joint.per_camera_rmse["B"] > cal.joint.per_camera_rmse["B"]


def test_lambda_shrinks_parameters():
    capt = direct(LIN, *EXP)
    pair = CalibrationPair("a", LIN, capt, None, 1e-6, "ref")
    s = sample_pairs([pair])
    r0 = fit_samples(s, "exp")
    r1 = fit_samples(s, "exp", lam=1e-1)
    assert np.linalg.norm(r1.natural) < np.linalg.norm(r0.natural)
    assert r1.rmse_log > r0.rmse_log


# -- CLI and bad input ---------------------------------------------------------------------------

def _write_pair(tmp_path, lin, capt, tag="p"):
    i = tmp_path / f"{tag}_in.exr"
    c = tmp_path / f"{tag}_capt.exr"
    write_exr(i, np.repeat(lin[:, :, None], 3, axis=2).astype(np.float32))
    write_exr(c, capt[:, :, None].astype(np.float32))
    return str(i), str(c)


def test_cli_fit_json_and_gsf_file(tmp_path, capsys):
    import json

    from simgen.camera.gsf import load_gsf

    i, c = _write_pair(tmp_path, LIN, direct(LIN, *EXP))
    i2, c2 = _write_pair(tmp_path, disk(H, W, 20.0, 30.0, 2.5, 1e5),
                         direct(disk(H, W, 20.0, 30.0, 2.5, 1e5), *EXP), "q")
    out = tmp_path / "g.toml"
    rc = main(["calibrate", "fit", "--pair", "camA", i, c, "--pair", "camB", i2, c2,
               "--alpha", "camB=2", "--out", str(out), "--json"])
    assert rc == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["params"]) == {"p1", "p2", "p3", "p4"}
    assert set(doc["per_camera"]) == {"camA", "camB"}
    assert {"params", "rmse_log"} <= set(doc["per_camera"]["camA"])
    assert doc["rmse_log"] < 1e-3  # float32 EXR round-off only
    g = load_gsf(out)
    np.testing.assert_allclose(g.params["p3"], EXP[1][0][1], rtol=1e-3)
    assert "provenance" in out.read_text()


def _bad(tmp_path, capsys, argv):
    out = tmp_path / "bad.toml"
    rc = main(["calibrate", "fit", *argv, "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("error: ") and "\n" not in err
    assert not out.exists()
    return err


def test_bad_inputs(tmp_path, capsys):
    capt = direct(LIN, *EXP)
    i, c = _write_pair(tmp_path, LIN, capt)
    # shapes differ
    i_small, _ = _write_pair(tmp_path, LIN[:-4], capt[:-4], "small")
    assert "shapes differ" in _bad(tmp_path, capsys, ["--pair", "a", i_small, c])
    # all-NaN capture
    _, c_nan = _write_pair(tmp_path, LIN, np.full_like(capt, np.nan), "nan")
    assert "all NaN" in _bad(tmp_path, capsys, ["--pair", "a", i, c_nan])
    # all-zero capture
    _, c_zero = _write_pair(tmp_path, LIN, np.zeros_like(capt), "zero")
    assert "all zero" in _bad(tmp_path, capsys, ["--pair", "a", i, c_zero])
    # no valid pixels: everything below the stated noise floor
    cn = tmp_path / "floor_capt.exr"
    write_exr(cn, capt[:, :, None].astype(np.float32), attributes={"noise_floor_Y": 1e9})
    assert "no valid pixels" in _bad(tmp_path, capsys, ["--pair", "a", i, str(cn)])
    # aperture larger than the frame
    i_big, _ = _write_pair(tmp_path, np.ones_like(LIN), capt, "big")
    assert "aperture larger than the frame" in _bad(tmp_path, capsys, ["--pair", "a", i_big, c])
    # unknown camera in --alpha
    assert "unknown camera name 'zz'" in _bad(tmp_path, capsys,
                                              ["--pair", "a", i, c, "--alpha", "zz=2"])
    # missing file
    assert "no such file" in _bad(tmp_path, capsys, ["--pair", "a", i, str(tmp_path / "no.exr")])
