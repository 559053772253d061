"""Transfer functions (linear sensor signal -> encoded value) and quantisation.

All functions work on linear values ``V`` normalised to ``[0, 1]`` by the sensor's saturation
level (``V = DN / saturation_dn``) and return encoded values ``E`` in ``[0, 1]``.

* ``gamma``  -- ``E = V**(1/gamma)`` (the gamma TF of Alam, Kaleem and Kelouwani 2024; default gamma 2.2).
* ``log``    -- the paper's log TF ``E(Y) = log2(Y) / log2(2**N - 1)`` for ``Y >= 1`` else ``0``,
  with ``Y = V * (2**N - 1)`` the linear code value of an ``N``-bit linear signal (default N = 12).
* ``linear`` -- ``E = m*V + c`` (defaults m = 1, c = 0), clipped to [0, 1] on quantisation.
* ``srgb``   -- IEC 61966-2-1:1999 encoding (``colour.models.eotf_inverse_sRGB``).
* ``pq``     -- SMPTE ST 2084:2014 perceptual quantiser with ``V = 1`` mapped to ``peak_nits``
  (default 1000 cd/m^2) (``colour.models.eotf_inverse_ST2084``).
* ``hlg``    -- ITU-R BT.2100-2 hybrid log-gamma OETF (``colour.models.oetf_BT2100_HLG``).

Each has its exact inverse in :func:`decode`. :func:`quantise` rounds to ``bits`` (8, 10, 12, 16)
integer codes, :func:`dequantise` maps codes back to ``[0, 1]``.
"""

from __future__ import annotations

import numpy as np

from simgen.errors import InputError

TF_NAMES = ("gamma", "log", "linear", "srgb", "pq", "hlg")
ALLOWED_BITS = (8, 10, 12, 16)

DEFAULTS = {
    "gamma": {"gamma": 2.2},
    "log": {"n_bits": 12},
    "linear": {"m": 1.0, "c": 0.0},
    "srgb": {},
    "pq": {"peak_nits": 1000.0},
    "hlg": {},
}


def _params(tf: str, params: dict) -> dict:
    if tf not in TF_NAMES:
        raise InputError(f"transfer function {tf!r} unknown (one of {', '.join(TF_NAMES)})")
    p = dict(DEFAULTS[tf])
    for k, v in params.items():
        if v is None:
            continue
        if k not in p:
            raise InputError(f"transfer function {tf!r}: unknown parameter {k!r} "
                             f"(has {', '.join(p) or 'none'})")
        p[k] = v
    if tf == "gamma" and not p["gamma"] > 0:
        raise InputError(f"transfer function gamma: gamma = {p['gamma']} must be > 0")
    if tf == "log" and not (int(p["n_bits"]) >= 2):
        raise InputError(f"transfer function log: n_bits = {p['n_bits']} must be >= 2")
    if tf == "linear" and p["m"] == 0:
        raise InputError("transfer function linear: m must be non-zero")
    if tf == "pq" and not p["peak_nits"] > 0:
        raise InputError(f"transfer function pq: peak_nits = {p['peak_nits']} must be > 0")
    return p


def encode(linear, tf: str = "gamma", **params) -> np.ndarray:
    """Encode normalised linear values ``V`` (clipped to [0, 1]) with transfer function ``tf``."""
    p = _params(tf, params)
    v = np.asarray(linear)
    v = np.clip(v if v.dtype in (np.float32, np.float64) else v.astype(np.float64), 0.0, 1.0)
    return _encode_clipped(v, tf, p)


def _encode_clipped(v, tf: str, p: dict) -> np.ndarray:
    """:func:`encode` of values already clipped to [0, 1] (``v`` may be overwritten)."""
    if tf == "gamma":
        if isinstance(v, np.ndarray):  # in place: v is np.clip's new array
            return np.power(v, v.dtype.type(1.0 / p["gamma"]), out=v)
        return v ** v.dtype.type(1.0 / p["gamma"])
    if tf == "log":
        top = 2.0 ** int(p["n_bits"]) - 1.0
        y = v * top
        with np.errstate(divide="ignore"):
            e = np.log2(np.maximum(y, 1.0)) / np.log2(top)
        return np.where(y >= 1.0, e, 0.0)
    if tf == "linear":
        return p["m"] * v + p["c"]
    import colour

    if tf == "srgb":
        return np.asarray(colour.models.eotf_inverse_sRGB(v), dtype=np.float64)
    if tf == "pq":
        return np.asarray(colour.models.eotf_inverse_ST2084(v * p["peak_nits"]), dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):  # colour evaluates both branches
        return np.asarray(colour.models.oetf_BT2100_HLG(v), dtype=np.float64)


def decode(encoded, tf: str = "gamma", **params) -> np.ndarray:
    """Exact inverse of :func:`encode` (normalised linear values in [0, 1])."""
    p = _params(tf, params)
    e = np.asarray(encoded, dtype=np.float64)
    if tf == "gamma":
        return np.clip(e, 0.0, None) ** p["gamma"]
    if tf == "log":
        top = 2.0 ** int(p["n_bits"]) - 1.0
        y = np.exp2(np.clip(e, 0.0, None) * np.log2(top))
        # E = 0 encodes every Y < 1: decode it to 0 (the TF is not invertible there)
        return np.where(e > 0, y, 0.0) / top
    if tf == "linear":
        return (e - p["c"]) / p["m"]
    import colour

    if tf == "srgb":
        return np.asarray(colour.models.eotf_sRGB(e), dtype=np.float64)
    if tf == "pq":
        return np.asarray(colour.models.eotf_ST2084(e), dtype=np.float64) / p["peak_nits"]
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        return np.asarray(colour.models.oetf_inverse_BT2100_HLG(e), dtype=np.float64)


def check_bits(bits: int, source: str = "bits") -> int:
    if isinstance(bits, bool) or int(bits) != bits or int(bits) not in ALLOWED_BITS:
        raise InputError(f"{source} = {bits} not supported (one of {ALLOWED_BITS})")
    return int(bits)


def quantise(encoded, bits: int = 8, overwrite: bool = False) -> np.ndarray:
    """Round encoded values in [0, 1] to integer codes (uint8 for 8 bits, else uint16).
    ``overwrite``: a float ``encoded`` may be used as the work array (the caller drops it)."""
    bits = check_bits(bits)
    e = np.asarray(encoded)
    if e.dtype not in (np.float32, np.float64):
        e = e.astype(np.float64)
        overwrite = True
    codes = np.clip(e, 0.0, 1.0, out=e if overwrite and e.ndim else None)
    codes *= codes.dtype.type(2**bits - 1)
    np.rint(codes, out=codes)
    return codes.astype(np.uint8 if bits == 8 else np.uint16)


def dequantise(codes, bits: int = 8) -> np.ndarray:
    """Integer codes -> encoded values in [0, 1] (float64)."""
    bits = check_bits(bits)
    return np.asarray(codes, dtype=np.float64) / (2**bits - 1)


# -- the one encode/decode pair of DN captures ------------------------------------------------
# Every place that turns linear DN into codes (the camera model, the dataset writer, the scorer,
# ``deglare apply``) or back calls these; the TF parameters come from
# :meth:`simgen.camera.profile.CameraProfile.tf_params_for`.

def encode_dn(linear_dn, saturation_dn, tf: str = "gamma", **params) -> np.ndarray:
    """Encoded values in [0, 1] of a linear capture (DN above black): ``encode(DN / sat)``.

    Computed in the input's float precision (float32 stays float32)."""
    v = np.asarray(linear_dn)
    if v.dtype not in (np.float32, np.float64):
        v = v.astype(np.float64)
    sat = np.asarray(saturation_dn, np.float64)
    p = _params(tf, params)
    v = v * (1.0 / sat).astype(v.dtype)  # a new array: clipped and encoded in place
    return _encode_clipped(np.clip(v, 0.0, 1.0, out=v if isinstance(v, np.ndarray) else None),
                           tf, p)


def encode_codes(linear_dn, saturation_dn, tf: str, bits: int, **params) -> np.ndarray:
    """Integer codes of a linear capture: :func:`quantise` of :func:`encode_dn`."""
    return quantise(encode_dn(linear_dn, saturation_dn, tf, **params), bits)


def decode_dn(encoded, saturation_dn, tf: str = "gamma", **params) -> np.ndarray:
    """Linear DN of encoded values in [0, 1] (the inverse of :func:`encode_dn`; float64)."""
    e = np.clip(np.asarray(encoded, np.float64), 0.0, 1.0)
    return decode(e, tf, **params) * np.asarray(saturation_dn, np.float64)


def decode_codes(codes, saturation_dn, tf: str, bits: int, **params) -> np.ndarray:
    """Linear DN of integer codes (the inverse of :func:`encode_codes`, up to quantisation)."""
    return decode_dn(dequantise(codes, bits), saturation_dn, tf, **params)
