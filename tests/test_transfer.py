"""Transfer functions and quantisation: the paper's equations by hand, standard curves against
their defining documents (hand-coded constants) and colour-science, exact inverses."""

from __future__ import annotations

import math

import numpy as np
import pytest

from simgen.camera.transfer import TF_NAMES, check_bits, decode, dequantise, encode, quantise
from simgen.errors import InputError

V = np.concatenate([np.geomspace(1e-6, 1.0, 200), np.linspace(0.0, 1.0, 101)])


# -- independent references (the standards' equations written out) ----------------------------

def srgb_ref(v):
    """IEC 61966-2-1:1999: 12.92 V for V <= 0.0031308, else 1.055 V^(1/2.4) - 0.055."""
    v = np.asarray(v, float)
    return np.where(v <= 0.0031308, 12.92 * v, 1.055 * np.power(v, 1 / 2.4) - 0.055)


def pq_ref(nits):
    """SMPTE ST 2084:2014 inverse EOTF, Y = L / 10000 cd/m^2."""
    m1, m2 = 2610 / 16384, 2523 / 4096 * 128
    c1, c2, c3 = 3424 / 4096, 2413 / 4096 * 32, 2392 / 4096 * 32
    y = np.asarray(nits, float) / 10000.0
    ym = y**m1
    return ((c1 + c2 * ym) / (1 + c3 * ym)) ** m2


def hlg_ref(e):
    """ITU-R BT.2100-2 HLG OETF: sqrt(3E) for E <= 1/12, else a ln(12E - b) + c."""
    a = 0.17883277
    b = 1 - 4 * a
    c = 0.5 - a * math.log(4 * a)
    e = np.asarray(e, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(e <= 1 / 12, np.sqrt(3 * e), a * np.log(12 * e - b) + c)


# -- the paper's three ------------------------------------------------------------------------

def test_gamma_by_hand():
    assert encode(0.25, "gamma", gamma=2.0) == pytest.approx(0.5)
    assert encode(0.5, "gamma") == pytest.approx(0.5 ** (1 / 2.2))
    np.testing.assert_allclose(encode(V, "gamma", gamma=2.4), V ** (1 / 2.4), rtol=1e-15)


def test_log_matches_paper_equation():
    """E(Y) = log2(Y) / log2(2^N - 1) for Y >= 1, else 0, with Y = V (2^N - 1)."""
    for n in (8, 10, 12, 16):
        top = 2**n - 1
        ys = np.array([0.0, 0.3, 0.999, 1.0, 2.0, 64.0, 1000.5, top])
        e = encode(ys / top, "log", n_bits=n)
        by_hand = [0.0, 0.0, 0.0, 0.0, 1 / math.log2(top), 6 / math.log2(top),
                   math.log2(1000.5) / math.log2(top) if 1000.5 <= top else 1.0, 1.0]
        np.testing.assert_allclose(e, by_hand, rtol=1e-13, atol=1e-15)
    # default N = 12: Y = 64 -> 6 / log2(4095)
    assert encode(64 / 4095, "log") == pytest.approx(6 / 11.999647727, rel=1e-9)


def test_linear_tf():
    np.testing.assert_allclose(encode(V, "linear", m=0.8, c=0.1), 0.8 * V + 0.1, rtol=1e-15)
    np.testing.assert_allclose(encode(V, "linear"), V, rtol=0)


# -- standard curves ----------------------------------------------------------------------------

def test_srgb_published_values_and_colour():
    import colour

    assert encode(0.0031308, "srgb") == pytest.approx(0.04045, abs=1e-6)
    assert encode(1.0, "srgb") == pytest.approx(1.0)
    assert encode(0.5, "srgb") == pytest.approx(0.7353569830524495, rel=1e-12)
    np.testing.assert_allclose(encode(V, "srgb"), srgb_ref(V), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(encode(V, "srgb"), colour.cctf_encoding(V, function="sRGB"),
                               rtol=1e-12, atol=1e-15)


def test_pq_published_values_and_colour():
    import colour

    # V = 0.1 of a 1000-nit peak = 100 cd/m^2 -> PQ ~ 0.508 (BT.2100 reference white is 0.58
    # at 203 nits); 10000 nits -> 1
    assert encode(0.1, "pq") == pytest.approx(0.508, abs=5e-4)
    assert encode(0.1, "pq") == pytest.approx(pq_ref(100.0), rel=1e-12)
    assert encode(1.0, "pq", peak_nits=10000.0) == pytest.approx(1.0, rel=1e-12)
    assert encode(0.203, "pq") == pytest.approx(0.58, abs=2e-3)
    np.testing.assert_allclose(encode(V, "pq"), pq_ref(V * 1000.0), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(encode(V, "pq", peak_nits=4000.0),
                               colour.cctf_encoding(V * 4000.0, function="ST 2084"),
                               rtol=1e-12, atol=1e-14)


def test_hlg_published_values_and_colour():
    import colour

    assert encode(1 / 12, "hlg") == pytest.approx(0.5, rel=1e-12)
    assert encode(1.0, "hlg") == pytest.approx(1.0, abs=1e-6)
    assert encode(0.0, "hlg") == 0.0
    np.testing.assert_allclose(encode(V, "hlg"), hlg_ref(V), rtol=1e-12, atol=1e-15)
    with np.errstate(invalid="ignore", divide="ignore"):  # colour evaluates both branches
        ref = colour.oetf(V, function="ITU-R BT.2100 HLG")
    np.testing.assert_allclose(encode(V, "hlg"), ref, rtol=1e-12, atol=1e-15)


# -- inverses -------------------------------------------------------------------------------------

@pytest.mark.parametrize("tf,params", [("gamma", {}), ("gamma", {"gamma": 1.8}), ("log", {}),
                                        ("log", {"n_bits": 16}), ("linear", {}),
                                        ("linear", {"m": 0.5, "c": 0.25}), ("srgb", {}),
                                        ("pq", {}), ("pq", {"peak_nits": 10000.0}), ("hlg", {})])
def test_round_trip_to_float_precision(tf, params):
    v = V
    if tf == "log":  # E = 0 encodes every Y < 1: invertible for Y >= 1 only
        top = 2 ** params.get("n_bits", 12) - 1
        v = V[V * top >= 1.0]
    back = decode(encode(v, tf, **params), tf, **params)
    np.testing.assert_allclose(back, v, rtol=1e-12, atol=1e-15)
    # and the other way round on encoded values
    e = encode(v, tf, **params)
    np.testing.assert_allclose(encode(decode(e, tf, **params), tf, **params), e,
                               rtol=1e-12, atol=1e-15)


def test_log_below_one_decodes_to_zero():
    assert decode(encode(0.1 / 4095, "log"), "log") == 0.0


def test_every_tf_monotonic_and_bounded():
    for tf in TF_NAMES:
        e = encode(np.linspace(0, 1, 1001), tf)
        assert np.all(np.diff(e) >= 0), tf
        assert e.min() >= 0 and e.max() <= 1 + 1e-12, tf


def test_unknown_tf_and_params():
    with pytest.raises(InputError, match="'rec709'"):
        encode(0.5, "rec709")
    with pytest.raises(InputError, match="'n_bits'"):
        encode(0.5, "gamma", n_bits=3)
    with pytest.raises(InputError, match="gamma"):
        encode(0.5, "gamma", gamma=0.0)


# -- quantisation -----------------------------------------------------------------------------------

def test_quantise_codes_by_hand():
    e = np.array([0.0, 0.25, 0.5, 1 / 3, 1.0, -0.2, 1.7])
    assert quantise(e, 8).dtype == np.uint8
    assert quantise(e, 8).tolist() == [0, 64, 128, 85, 255, 0, 255]  # 63.75, 127.5 (even), 85
    assert quantise(e, 10).tolist() == [0, 256, 512, 341, 1023, 0, 1023]  # 255.75, 511.5, 341
    assert quantise(e, 12).tolist() == [0, 1024, 2048, 1365, 4095, 0, 4095]
    assert quantise(e, 16).tolist() == [0, 16384, 32768, 21845, 65535, 0, 65535]
    for b in (10, 12, 16):
        assert quantise(e, b).dtype == np.uint16


@pytest.mark.parametrize("bits", [8, 10, 12, 16])
def test_quantise_error_bounded(bits):
    e = np.linspace(0, 1, 10007)
    q = dequantise(quantise(e, bits), bits)
    assert np.abs(q - e).max() <= 0.5 / (2**bits - 1) + 1e-15
    codes = np.arange(2**bits)
    assert np.array_equal(quantise(dequantise(codes, bits), bits), codes)


@pytest.mark.parametrize("bits", [9, 17, 0, 7, 32, 8.5, True])
def test_bad_bits(bits):
    with pytest.raises(InputError, match="bits"):
        quantise(0.5, bits)
    with pytest.raises(InputError):
        check_bits(bits)


def test_quantise_overwrite_gives_the_same_codes_and_only_then_reuses_the_input():
    from simgen.camera.transfer import encode_dn

    rng = np.random.default_rng(4)
    lin = (rng.random((7, 9, 3)) * 5000 - 500).astype(np.float32)  # below 0 and above white
    enc = encode_dn(lin, 4000.0, "gamma")
    kept = enc.copy()
    codes = quantise(enc, 8)
    np.testing.assert_array_equal(enc, kept)  # the default leaves the input alone
    by_hand = np.rint(np.clip(np.clip(lin * np.float32(1 / 4000.0), 0, 1) ** np.float32(1 / 2.2),
                              0, 1) * np.float32(255)).astype(np.uint8)
    np.testing.assert_array_equal(codes, by_hand)
    np.testing.assert_array_equal(quantise(enc, 8, overwrite=True), codes)
