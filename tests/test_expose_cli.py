"""``simgen expose``: determinism, the ideal and glare-free captures against direct convolution,
the sidecar, and bad input (one-line error naming file and field, exit 2, nothing written)."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
import tomllib

import numpy as np
import pytest
from scipy.signal import convolve2d

from simgen import cli
from simgen.camera.profile import CAMERAS_DIR
from simgen.io.exr import read_exr, write_exr
from simgen.io.png import read_png

pytestmark = pytest.mark.filterwarnings("ignore:Please import:DeprecationWarning")

H_PLANCK, C_LIGHT, K_M = 6.62607015e-34, 299792458.0, 683.0
H, W = 24, 40


def radiance(rng, bright=2e5):
    """A small HDR radiance map (cd/m^2-scaled Rec.709): a dark texture and two sources."""
    img = (0.5 + rng.random((H, W, 3))).astype(np.float32)
    img[6, 9] = [bright, bright * 0.9, bright * 0.7]
    img[17, 30, :] = bright / 20
    return img


def run(argv, capsys=None):
    code = cli.main([str(a) for a in argv])
    out = capsys.readouterr() if capsys is not None else None
    return code, out


@pytest.fixture
def rad_path(tmp_path, rng):
    p = tmp_path / "rad.exr"
    write_exr(p, radiance(rng))
    return p


def gsf_toml(tmp_path, p1=0.9, p2=0.004, p3=0.35, p4=0.6):
    p = tmp_path / "g.toml"
    p.write_text(f'[gsf]\nmodel = "exp"\np1 = {p1}\np2 = {p2}\np3 = {p3}\np4 = {p4}\n')
    return p, (p1, p2, p3, p4)


def hand_kernel(p1, p2, p3, p4):
    dy = np.arange(-(H - 1), H)[:, None].astype(float)
    dx = np.arange(-(W - 1), W)[None, :].astype(float)
    k = p2 * np.exp(-p3 * np.hypot(dy, dx) ** p4)
    k[H - 1, W - 1] += p1
    return k


def raw_response_by_hand(profile_path, exposure_ms):
    """DN of each sensor channel per unit Rec.709 channel radiance, from the profile's TOML and
    colour-science: K pi / (4 N^2) A_pixel t sum_l B_c(l) eta_k(l) l / (h c) 5 nm, with the
    Gaussian eta_k of [sensor.spectral] and B_c = D65 x the Mallett-Yuksel 2019 primaries over
    683 sum(D65 ybar) 5 nm (the Rec.709 -> spectrum basis)."""
    import colour

    d = tomllib.loads(profile_path.read_text())
    N, s = d["optics"]["f_number"], d["sensor"]
    sp = s["spectral"]
    area = (s["pixel_pitch_um"] * 1e-6) ** 2
    wl = np.arange(380.0, 781.0, 5.0)
    basis = colour.recovery.MSDS_BASIS_FUNCTIONS_sRGB_MALLETT2019
    rho = np.stack([np.interp(wl, basis.wavelengths, basis.values[:, c]) for c in range(3)], 1)
    d65 = colour.SDS_ILLUMINANTS["D65"]
    d65 = np.interp(wl, d65.wavelengths, d65.values)
    ybar = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    ybar = np.interp(wl, ybar.wavelengths, ybar.values[:, 1])
    B = d65[:, None] * rho / (K_M * 5.0 * (d65 @ ybar))
    eta = np.asarray(s["qe"]) * np.exp(-0.5 * ((wl[:, None] - np.asarray(sp["peak_nm"]))
                                               / np.asarray(sp["sigma_nm"])) ** 2)
    photons = B * (wl * 1e-9 / (H_PLANCK * C_LIGHT))[:, None]
    geo = math.pi / (4 * N * N) * area * exposure_ms * 1e-3
    return geo * 5.0 * s["conversion_gain_dn_per_e"] * (eta.T @ photons)


def no_leftovers(directory, allowed=("rad.exr", "g.toml")):
    return sorted(p.name for p in directory.iterdir() if p.name not in allowed
                  and not p.is_dir() and not p.name.endswith((".toml", ".npy")))


# -- determinism ----------------------------------------------------------------------------------

def test_same_inputs_and_seed_identical_bytes(tmp_path, rng, monkeypatch, capsys):
    img = radiance(rng)
    outs = []
    for name in ("a", "b"):
        d = tmp_path / name
        d.mkdir()
        write_exr(d / "rad.exr", img)
        monkeypatch.chdir(d)
        code, _ = run(["expose", "rad.exr", "--camera", "ids_ui3860cp", "--exposure-ms", 4,
                       "--seed", 11, "--effect", "vignetting", "--out", "out.png"], capsys)
        assert code == 0
        outs.append(((d / "out.png").read_bytes(), (d / "out.png.json").read_bytes()))
    assert outs[0][0] == outs[1][0]
    assert outs[0][1] == outs[1][1]  # the whole sidecar, nothing removed
    # and the seed matters
    code, _ = run(["expose", "rad.exr", "--camera", "ids_ui3860cp", "--exposure-ms", 4,
                   "--seed", 12, "--effect", "vignetting", "--out", "out2.png"], capsys)
    assert code == 0
    assert (tmp_path / "b" / "out2.png").read_bytes() != outs[1][0]


def test_same_bytes_linear_exr(tmp_path, rad_path, capsys):
    outs = []
    for name in ("x.exr", "y.exr"):
        code, _ = run(["expose", rad_path, "--camera", "gopro_hero5", "--exposure-ms", 2,
                       "--tf", "linear", "--seed", 3, "--out", tmp_path / name], capsys)
        assert code == 0
        outs.append((tmp_path / name).read_bytes())
    assert outs[0] == outs[1]


# -- ideal and glare-free -----------------------------------------------------------------------

def test_ideal_equals_min_k_conv_direct(tmp_path, rad_path, capsys):
    gpath, p = gsf_toml(tmp_path)
    out = tmp_path / "ideal.exr"
    code, cap = run(["expose", rad_path, "--camera", "ids_ui3860cp", "--exposure-ms", 2,
                     "--gsf", gpath, "--ideal", "--tf", "linear", "--effect", "vignetting",
                     "--out", out, "--json"], capsys)
    assert code == 0
    meta = json.loads((tmp_path / "ideal.exr.json").read_text())
    assert json.loads(cap.out) == meta  # --json prints the sidecar
    m = np.asarray(meta["raw_response_dn"])  # checked by hand in test_sidecar_keys_...
    sat = meta["saturation_dn"]
    L = read_exr(rad_path).astype(np.float64)
    kern = hand_kernel(*p)
    conv = np.stack([convolve2d(L[:, :, c], kern, mode="same") for c in range(3)], axis=2)
    ref = np.minimum(conv @ m.T, sat)
    got = read_exr(out)
    assert got.dtype == np.float32 and got.shape == (H, W, 3)
    assert (ref >= sat).any() and (ref < sat).mean() > 0.9  # both regimes present
    np.testing.assert_allclose(got, ref, rtol=2e-7, atol=0)
    assert np.all(got[ref >= sat] == np.float32(sat))
    assert meta["effects"] == [] and meta["ideal"] is True  # every effect off


def test_glare_free_ideal_equals_k_times_radiance(tmp_path, rad_path, capsys):
    out = tmp_path / "free.exr"
    code, _ = run(["expose", rad_path, "--camera", "ids_ui3860cp", "--exposure-ms", 2, "--ideal",
                   "--glare-free", "--tf", "linear", "--out", out], capsys)
    assert code == 0
    meta = json.loads((tmp_path / "free.exr.json").read_text())
    L = read_exr(rad_path).astype(np.float64)
    m = np.asarray(meta["raw_response_dn"])
    ref = np.minimum(L @ m.T, meta["saturation_dn"]).astype(np.float32)
    np.testing.assert_allclose(read_exr(out), ref, rtol=2e-7, atol=0)
    assert meta["glare_free"] is True


def test_glare_free_uses_the_same_noise_seed(tmp_path, rad_path, capsys):
    """A GSF that is the identity but not recognised as such (a 1 x 1 kernel file, so it goes
    through the FFT path): glare and glare-free captures must then be the same bytes, which only
    holds if both draw the same noise."""
    np.save(tmp_path / "one.npy", np.ones((1, 1)))
    (tmp_path / "one.toml").write_text('[gsf]\nmodel = "kernel"\nfile = "one.npy"\n')
    def args(seed):
        return ["expose", rad_path, "--camera", "ids_ui3860cp", "--exposure-ms", 2, "--seed", seed,
                "--gsf", tmp_path / "one.toml", "--tf", "gamma", "--bits", 16]

    assert run(args(5) + ["--out", tmp_path / "g.png"], capsys)[0] == 0
    assert run(args(5) + ["--glare-free", "--out", tmp_path / "f.png"], capsys)[0] == 0
    assert (tmp_path / "g.png").read_bytes() == (tmp_path / "f.png").read_bytes()
    assert run(args(6) + ["--glare-free", "--out", tmp_path / "f6.png"], capsys)[0] == 0
    assert (tmp_path / "f6.png").read_bytes() != (tmp_path / "f.png").read_bytes()


# -- sidecar ---------------------------------------------------------------------------------------

def test_sidecar_keys_and_photometry(tmp_path, rad_path, capsys):
    out = tmp_path / "img.png"
    code, cap = run(["expose", rad_path, "--camera", "ids_ui3860cp", "--exposure-ms", 10,
                     "--seed", 7, "--effect", "vignetting:strength=0.5", "--out", out], capsys)
    assert code == 0
    assert str(out) in cap.out  # human-friendly line
    meta = json.loads((tmp_path / "img.png.json").read_text())
    for key in ("camera", "exposure_ms", "seed", "effects", "versions", "dn_per_unit_radiance",
                "saturation_dn"):
        assert key in meta, key
    assert meta["camera"] == "ids_ui3860cp" and meta["exposure_ms"] == 10.0 and meta["seed"] == 7
    assert meta["effects"] == [{"name": "vignetting", "strength": 0.5}]
    assert {"simgen", "numpy", "scipy"} <= set(meta["versions"])
    assert len(meta["dn_per_unit_radiance"]) == 3
    by_hand = raw_response_by_hand(CAMERAS_DIR / "ids_ui3860cp.toml", 10.0)
    np.testing.assert_allclose(meta["raw_response_dn"], by_hand, rtol=1e-6)
    # the response to the neutral (D65-white, Y = 1) radiance per channel
    np.testing.assert_allclose(meta["dn_per_unit_radiance"], by_hand.sum(axis=1), rtol=1e-6)
    # IMX290 profile: 12-bit ADC, black 64: the ADC range (4031 DN) clips before K * full well
    assert meta["saturation_dn"] == min(0.27933 * 14660.0, 4095 - 64)
    png = read_png(out)
    assert png.shape == (H, W, 3) and png.dtype == np.uint8


def test_png_16_bit_for_10_and_12_bit_codes(tmp_path, rad_path, capsys):
    for bits in (10, 12, 16):
        out = tmp_path / f"b{bits}.png"
        assert run(["expose", rad_path, "--camera", "ids_ui3860cp", "--exposure-ms", 1,
                    "--bits", bits, "--tf", "pq", "--out", out], capsys)[0] == 0
        png = read_png(out)
        meta = json.loads((tmp_path / f"b{bits}.png.json").read_text())
        assert png.dtype == np.uint16 and meta["bits"] == bits and meta["tf"] == "pq"
        assert ("png_scaling" in meta) == (bits != 16)
        if bits != 16:  # round(code * 65535 / (2^b - 1)): invertible back to b-bit codes
            codes = np.rint(png.astype(np.float64) * (2**bits - 1) / 65535)
            assert codes.max() <= 2**bits - 1 and codes.max() > 2 ** (bits - 2)
            np.testing.assert_array_equal(np.rint(codes * 65535 / (2**bits - 1)), png)


def test_linear_exr_is_dn_above_black(tmp_path, rng, capsys):
    p = tmp_path / "rad.exr"
    write_exr(p, np.zeros((H, W, 3), np.float32))
    out = tmp_path / "dark.exr"
    assert run(["expose", p, "--camera", "ids_ui3860cp", "--exposure-ms", 1, "--tf", "linear",
                "--out", out], capsys)[0] == 0
    dark = read_exr(out)
    # dark frame, black level subtracted: mean ~ 0 (clipped at 0 before demosaicing), small
    assert 0 <= dark.mean() < 2.0 and dark.max() < 20


# -- bad input ------------------------------------------------------------------------------------

def _bad_exr(tmp_path, kind):
    p = tmp_path / "rad.exr"
    img = np.ones((H, W, 3), np.float32)
    if kind == "nan":
        img[3, 4, 1] = np.nan
    elif kind == "inf":
        img[5, 6, 0] = np.inf
    elif kind == "negative":
        img[7, 8, 2] = -1.0
    if kind == "one_channel":
        write_exr(p, img[:, :, :1])
    elif kind == "unreadable":
        p.write_text("this is not an EXR file\n")
    elif kind == "truncated":
        write_exr(p, np.random.default_rng(0).random((H, W, 3)).astype(np.float32))
        b = p.read_bytes()
        p.write_bytes(b[: len(b) // 2])
    elif kind == "missing":
        p = tmp_path / "nope.exr"
    else:
        write_exr(p, img)
    return p


@pytest.mark.parametrize("kind,words", [
    ("nan", ["non-finite", "y=3", "x=4"]), ("inf", ["non-finite", "inf"]),
    ("negative", ["negative", "-1"]), ("one_channel", ["3 channels", "1"]),
    ("unreadable", ["not an OpenEXR file"]), ("truncated", ["truncated"]),
    ("missing", ["no such file"]),
])
def test_bad_radiance(tmp_path, capsys, kind, words):
    p = _bad_exr(tmp_path, kind)
    out = tmp_path / "out.png"
    code, cap = run(["expose", p, "--camera", "ids_ui3860cp", "--exposure-ms", 1, "--out", out],
                    capsys)
    assert code == 2
    lines = [ln for ln in cap.err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error: ")]
    assert len(errors) == 1, cap.err
    assert str(p) in errors[0]
    for w in words:
        assert w in errors[0], errors[0]
    assert not out.exists() and not (tmp_path / "out.png.json").exists()
    assert no_leftovers(tmp_path, allowed=(p.name,)) == []


@pytest.mark.parametrize("section,key,value", [
    ("gsf", "p3", -0.5), ("gsf", "p4", 0.0), ("sensor", "adc_bits", 17),
    ("sensor", "full_well_e", None), ("processing", "bits", 17), ("optics", "f_number", -2.0),
])
def test_bad_profile(tmp_path, rad_path, capsys, section, key, value):
    import tomli_w

    data = tomllib.loads((CAMERAS_DIR / "ids_ui3860cp.toml").read_text())
    if value is None:
        del data[section][key]
    else:
        data[section][key] = value
    prof = tmp_path / "cam.toml"
    prof.write_text(tomli_w.dumps(data))
    out = tmp_path / "out.exr"
    code, cap = run(["expose", rad_path, "--camera", prof, "--exposure-ms", 1, "--tf", "linear",
                     "--out", out], capsys)
    assert code == 2
    assert cap.err.count("\n") == 1 and cap.err.startswith("error: ")
    assert str(prof) in cap.err and f"'{key}'" in cap.err
    assert not out.exists() and not (tmp_path / "out.exr.json").exists()
    assert no_leftovers(tmp_path, allowed=("rad.exr", "cam.toml")) == []


@pytest.mark.parametrize("extra,words", [
    (["--bits", "9"], ["bits", "9"]), (["--bits", "17"], ["bits", "17"]),
    (["--effect", "vignetting:strength=9"], ["vignetting", "strength"]),
    (["--effect", "sparkle"], ["sparkle"]), (["--exposure-ms", "0"], ["exposure_ms"]),
    (["--exposure-ms", "nan"], ["exposure_ms"]),
])
def test_bad_options(tmp_path, rad_path, capsys, extra, words):
    out = tmp_path / "out.png"
    argv = ["expose", rad_path, "--camera", "ids_ui3860cp", "--exposure-ms", "1", "--out", out]
    code, cap = run(argv + extra, capsys)
    assert code == 2
    assert cap.err.count("\n") == 1 and cap.err.startswith("error: ")
    for w in words:
        assert w in cap.err
    assert not out.exists() and not (tmp_path / "out.png.json").exists()


def test_bad_gsf_file_and_out_suffix(tmp_path, rad_path, capsys):
    g = tmp_path / "bad.toml"
    g.write_text('[gsf]\nmodel = "exp"\np1 = 1.0\np2 = 0.1\np3 = 0.5\np4 = -1\n')
    code, cap = run(["expose", rad_path, "--camera", "ids_ui3860cp", "--exposure-ms", 1, "--gsf", g,
                     "--out", tmp_path / "o.png"], capsys)
    assert code == 2 and str(g) in cap.err and "'p4'" in cap.err
    code, cap = run(["expose", rad_path, "--camera", "ids_ui3860cp", "--exposure-ms", 1,
                     "--out", tmp_path / "o.tif"], capsys)
    assert code == 2 and "o.tif" in cap.err
    assert not (tmp_path / "o.png").exists() and not (tmp_path / "o.tif").exists()


@pytest.mark.slow
def test_entry_point_subprocess(tmp_path, rad_path):
    """The installed command: exit 2 and one `error:` line on bad input; 0 and a file on good."""
    exe = shutil.which("simgen", path=str(__import__("pathlib").Path(sys.executable).parent))
    cmd = [exe] if exe else [sys.executable, "-m", "simgen.cli"]
    # a truncated EXR: the OpenEXR library's own diagnostics (C stdio / std::cout) must not
    # surround the one-line error nor pollute stdout
    bad = _bad_exr(tmp_path, "truncated")
    bad = bad.rename(tmp_path / "bad.exr")
    write_exr(rad_path, radiance(np.random.default_rng(1)))
    r = subprocess.run(cmd + ["expose", str(bad), "--camera", "ids_ui3860cp", "--exposure-ms", "1",
                              "--json", "--out", str(tmp_path / "o.png")],
                       capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr
    assert "bad.exr" in r.stderr and "truncated" in r.stderr
    assert r.stdout == ""
    assert not (tmp_path / "o.png").exists()
    r = subprocess.run(cmd + ["expose", str(rad_path), "--camera", "ids_ui3860cp", "--exposure-ms",
                              "1", "--json", "--out", str(tmp_path / "o.png")],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["camera"] == "ids_ui3860cp"
    assert (tmp_path / "o.png").exists() and (tmp_path / "o.png.json").exists()
