"""The noise-aware HDR merge against stacks simulated here with an independent noise model.

Each test stack is drawn directly with numpy (Poisson electrons, Gaussian read noise, a full-well
clip) from a known radiance ramp, so the merge must return the radiance without bias, a sigma
that matches the actual scatter, NaN where every exposure saturates, and an estimate better than
the single best exposure.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from simgen.calibrate.merge import NoiseModel, merge_stack, merge_stack_dir, write_stack
from simgen.cli import main
from simgen.io.exr import exr_attributes, read_exr

K = 0.5  # DN per electron
READ_E = 3.0
FULL_E = 8000.0
KAPPA = 20.0  # DN per unit radiance per ms
TIMES = [0.1, 0.4, 1.6, 6.4]


def draw_stack(x, rng):
    frames, sats = [], []
    for t in TIMES:
        e = rng.poisson(x * KAPPA * t / K).astype(float) + READ_E * rng.standard_normal(x.shape)
        sat = e >= FULL_E
        e = np.minimum(e, FULL_E)
        frames.append((K * e)[:, :, None])
        sats.append(sat)
    return frames, sats


def test_merge_unbiased_calibrated_sigma_and_better_than_one_exposure(rng):
    x = np.geomspace(0.05, 1500.0, 64)[None, :].repeat(400, axis=0)  # radiance ramp, 400 draws
    frames, sats = draw_stack(x, rng)
    noise = NoiseModel(K, K * READ_E)
    res = merge_stack(frames, TIMES, sats, [KAPPA], noise)
    est, sig = res.radiance[:, :, 0], res.sigma[:, :, 0]
    z = (est - x) / sig
    # unbiased to a fraction of sigma (the iterated weights depend on the estimate, a
    # second-order bias; Granados et al. 2010) and calibrated (std ~ 1)
    assert np.all(np.abs(z.mean(axis=0)) < 0.25)
    assert abs(z.mean()) < 0.08
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=0.12)
    # better than the longest unsaturated single exposure
    single = np.full(x.shape, np.nan)
    for f, s, t in zip(frames, sats, TIMES):
        single = np.where(~s, f[:, :, 0] / (KAPPA * t), single)
    assert np.mean((est - x) ** 2) < np.mean((single - x) ** 2)
    # noise floor: the sigma at zero signal, against its closed form
    s0 = (K * READ_E) ** 2 + 1.0 / 12
    np.testing.assert_allclose(res.noise_floor[0],
                               1.0 / np.sqrt(sum((KAPPA * t) ** 2 for t in TIMES) / s0), rtol=1e-9)


def test_saturated_in_every_exposure_is_nan(rng):
    x = np.array([[1.0, 1e7]])
    frames, sats = draw_stack(x, rng)
    res = merge_stack(frames, TIMES, sats, [KAPPA], NoiseModel(K, K * READ_E))
    assert np.isfinite(res.radiance[0, 0, 0]) and np.isnan(res.radiance[0, 1, 0])


def test_without_noise_model_weights_follow_exposure(rng):
    x = np.full((50, 50), 10.0)
    frames, sats = draw_stack(x, rng)
    res = merge_stack(frames, TIMES, sats, [KAPPA])
    assert res.sigma is None
    assert abs(np.nanmean(res.radiance) - 10.0) < 0.05


def test_stack_dir_cli_roundtrip(tmp_path, rng, capsys):
    x = np.geomspace(0.1, 800.0, 48)[None, :].repeat(16, axis=0)
    frames, sats = draw_stack(x, rng)
    rgb = [np.repeat(f, 3, axis=2) for f in frames]
    write_stack(tmp_path / "st", rgb, TIMES, sats, saturation_dn=K * FULL_E,
                kappa_per_ms=[KAPPA] * 3, noise=NoiseModel(K, K * READ_E))
    out = tmp_path / "capt.exr"
    assert main(["calibrate", "merge", str(tmp_path / "st"), "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["units"] == "radiance"
    img = read_exr(out)
    sig = read_exr(out, channels=("sigma.R", "sigma.G", "sigma.B"))
    z = (img[:, :, 1] - x) / sig[:, :, 1]
    assert abs(np.nanmean(z)) < 0.3
    assert float(exr_attributes(out)["noise_floor_G"]) > 0


def test_raw_tiff_stack_without_masks(tmp_path, rng):
    """A real-like raw stack: 16-bit TIFF mono frames with a black level, saturation by value."""
    import tifffile

    x = np.geomspace(0.1, 3e4, 40)[None, :].repeat(64, axis=0)
    frames, _ = draw_stack(x, rng)
    black = 64.0
    d = tmp_path / "raw"
    d.mkdir()
    entries = []
    for i, (f, t) in enumerate(zip(frames, TIMES)):
        tifffile.imwrite(d / f"f{i}.tif", np.rint(f[:, :, 0] + black).astype(np.uint16))
        entries.append({"file": f"f{i}.tif", "exposure_ms": t})
    (d / "stack.json").write_text(json.dumps({
        "kind": "raw", "frames": entries, "saturation_dn": K * FULL_E, "black_level_dn": black,
        "cfa": "none", "dn_per_unit_radiance_per_ms": [KAPPA],
        "noise": {"conversion_gain_dn_per_e": K, "read_noise_dn": K * READ_E}}))
    res = merge_stack_dir(d)
    est = res.radiance[:, :, 0]
    np.testing.assert_allclose(est[:, 5:30].mean(axis=0), x[0, 5:30], rtol=0.03)
    assert np.isnan(est[:, -1]).all()  # 3e4 saturates even the shortest exposure


@pytest.mark.parametrize("case", ["missing", "bad_json", "no_frames", "shape"])
def test_bad_stacks(tmp_path, capsys, case, rng):
    d = tmp_path / "st"
    d.mkdir()
    if case == "bad_json":
        (d / "stack.json").write_text("{not json")
    elif case == "no_frames":
        (d / "stack.json").write_text(json.dumps({"frames": [], "saturation_dn": 100}))
    elif case == "shape":
        np.save(d / "a.npy", np.zeros((4, 4)))
        np.save(d / "b.npy", np.zeros((4, 5)))
        (d / "stack.json").write_text(json.dumps({
            "kind": "raw", "saturation_dn": 100, "frames": [
                {"file": "a.npy", "exposure_ms": 1}, {"file": "b.npy", "exposure_ms": 2}]}))
    out = tmp_path / "o.exr"
    rc = main(["calibrate", "merge", str(d), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error: ") and "\n" not in err
    assert not out.exists()
