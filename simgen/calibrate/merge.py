"""Noise-aware HDR merge of an exposure stack (inverse-variance weights over unsaturated samples).

Estimator (Granados, Ajdin, Wand, Theobalt, Seidel & Lensch, "Optimal HDR reconstruction with
linear digital cameras", CVPR 2010, eqs. (6)-(9); Hasinoff, Durand & Freeman, "Noise-optimal
capture for high dynamic range photography", CVPR 2010): exposure ``k`` records, per pixel and
channel, ``y_k`` DN above black (dark-frame subtracted) with mean ``kappa_k * x`` where ``x`` is
the radiance and ``kappa_k = dn_per_unit_radiance(t_k)``. The camera noise (EMVA 1288 linear
model) gives ``var(y_k) = g K kappa_k x + sigma_0^2`` with ``K`` the conversion gain (DN/e-),
``g`` the white-balance gain of the channel and ``sigma_0^2`` the signal-independent variance
(read noise, dark shot noise, quantisation ``1/12`` DN^2, doubled when a dark frame is
subtracted). The maximum-likelihood merge over the unsaturated samples is the inverse-variance
weighted mean::

    x_hat = sum_k w_k y_k / kappa_k / sum_k w_k,   w_k = kappa_k^2 / var(y_k | x_hat),
    var(x_hat) = 1 / sum_k w_k

iterated from an initial estimate (the variance must use the *estimated* radiance, not the
sample itself, or dark samples get too much weight: Granados et al. sec. 4). Without a noise
model the weights fall back to ``w_k ~ kappa_k`` (the shot-noise-limited optimum). Pixels
saturated in every exposure have no estimate (NaN), as do their sigmas.

Stack directory layout (``stack.json`` sidecar)::

    {"format": "simgen-hdr-stack/1",
     "kind": "linear" | "raw",            # linear: H x W x 3 DN above black (demosaiced, WB'd);
                                          # raw: H x W mosaic / mono or H x W x 3 DN with black
     "frames": [{"file": "exp_00.exr", "exposure_ms": 0.5, "dark": "dark_00.exr"}, ...],
     "saturation_dn": 4095,               # largest valid signal above black (DN)
     "black_level_dn": 0,                 # subtracted for kind "raw"
     "cfa": "RGGB" | "none",              # raw only: demosaic (bilinear) after the merge
     "white_balance_gains": [1, 1, 1],
     "dn_per_unit_radiance_per_ms": [kR, kG, kB],   # optional: output in radiance units
                                          # (of the frames as stored: linear frames include
                                          # their white-balance gains; mono raw: one value)
     "noise": {"conversion_gain_dn_per_e": K, "read_noise_dn": s,
               "dark_noise_dn": 0.0}               # optional: inverse-variance weights
    }

Frames: ``.exr`` (channels R,G,B or Y, optional channel ``saturated`` > 0.5 marks saturation),
``.npy``, ``.tif``/``.tiff`` (tifffile) or 16-bit ``.png`` (OpenCV). Without a ``saturated``
channel a sample is saturated when it reaches ``saturation_fraction * saturation_dn`` (x the
white-balance gain for linear frames); for demosaiced linear frames the mask is dilated by one
pixel (interpolation spreads a clipped site). Output: ``R,G,B`` radiance (or DN/ms without
``dn_per_unit_radiance_per_ms``), ``sigma.R/G/B`` when a noise model is known, header attributes
``noise_floor_R/G/B/Y`` (the standard deviation of the merge at zero signal) and ``units``.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from simgen.errors import InputError
from simgen.io.png import read_png
from simgen.photometry import REC709_Y as LUMA

STACK_FORMAT = "simgen-hdr-stack/1"


@dataclass
class NoiseModel:
    """Per-sample variance ``var(y) = gain * K * y_mean + sigma0^2`` (DN^2), EMVA 1288."""

    conversion_gain_dn_per_e: float
    read_noise_dn: float
    dark_noise_dn: float = 0.0
    dark_subtracted: bool = False

    def sigma0_sq(self, exposure_ms: float = 0.0) -> float:
        s2 = self.read_noise_dn ** 2 + self.dark_noise_dn ** 2 + 1.0 / 12.0
        return 2.0 * s2 if self.dark_subtracted else s2


@dataclass
class HDRResult:
    """Merged radiance (H x W x C float64, NaN where saturated in every exposure), its standard
    deviation (or None), the per-channel noise floor (or None) and bookkeeping."""

    radiance: np.ndarray
    sigma: np.ndarray | None
    noise_floor: np.ndarray | None
    n_used: np.ndarray
    units: str
    meta: dict = field(default_factory=dict)


def merge_stack(frames_dn, exposures_ms, saturated, kappa_per_ms=None,
                noise: NoiseModel | None = None, wb_gains=None, n_iter: int = 3) -> HDRResult:
    """Merge ``frames_dn`` (list of H x W x C DN above black, dark-subtracted) taken at
    ``exposures_ms`` with masks ``saturated`` (list of H x W or H x W x C bool).

    ``kappa_per_ms``: DN per unit radiance per millisecond per channel (C values); None gives
    output in DN/ms. ``noise``: the sensor noise model (None: weights ~ exposure).
    """
    n = len(frames_dn)
    if n == 0:
        raise InputError("merge: empty exposure stack")
    if len(exposures_ms) != n or len(saturated) != n:
        raise InputError(f"merge: {n} frames but {len(exposures_ms)} exposure times and "
                         f"{len(saturated)} saturation masks")
    f0 = np.asarray(frames_dn[0])
    if f0.ndim == 2:
        frames_dn = [np.asarray(f)[:, :, None] for f in frames_dn]
        f0 = frames_dn[0]
    H, W, C = f0.shape
    for i, f in enumerate(frames_dn):
        if np.asarray(f).shape != (H, W, C):
            raise InputError(f"merge: frame {i} has shape {np.asarray(f).shape}, frame 0 "
                             f"{(H, W, C)}")
    for i, t in enumerate(exposures_ms):
        if not (t > 0 and math.isfinite(t)):
            raise InputError(f"merge: frame {i}: exposure_ms = {t} must be a positive number")
    kap = np.ones(C) if kappa_per_ms is None else np.asarray(kappa_per_ms, dtype=np.float64)
    if kap.shape != (C,):
        if kap.shape == (3,) and C == 1:
            kap = np.array([float(np.dot(LUMA, kap))])
        else:
            raise InputError(f"merge: dn_per_unit_radiance_per_ms needs {C} values, got "
                             f"{kap.tolist()}")
    gains = np.ones(C) if wb_gains is None else np.asarray(wb_gains, dtype=np.float64)[:C]
    units = "radiance" if kappa_per_ms is not None else "DN/ms"

    def sat_mask(i):
        m = np.asarray(saturated[i], dtype=bool)
        return np.broadcast_to(m[:, :, None] if m.ndim == 2 else m, (H, W, C))

    order = np.argsort(np.asarray(exposures_ms, dtype=np.float64))
    # initial estimate: the longest unsaturated exposure per pixel
    x = np.full((H, W, C), np.nan)
    for i in order:
        u = ~sat_mask(i)
        kk = kap[None, None, :] * exposures_ms[i]
        x = np.where(u, np.asarray(frames_dn[i], dtype=np.float64) / kk, x)
    if noise is None:
        num = np.zeros((H, W, C))
        den = np.zeros((H, W, C))
        used = np.zeros((H, W), dtype=np.int32)
        for i in range(n):
            u = ~sat_mask(i)
            kk = kap[None, None, :] * exposures_ms[i]
            w = np.where(u, kk, 0.0)
            num += w * np.asarray(frames_dn[i], dtype=np.float64) / kk
            den += w
            used += u[:, :, 0]
        with np.errstate(invalid="ignore", divide="ignore"):
            x = np.where(den > 0, num / den, np.nan)
        return HDRResult(x, None, None, used, units, {"weights": "exposure (no noise model)"})
    s0 = noise.sigma0_sq()
    K = noise.conversion_gain_dn_per_e
    for _ in range(max(1, n_iter)):
        num = np.zeros((H, W, C))
        den = np.zeros((H, W, C))
        xs = np.where(np.isfinite(x), np.clip(x, 0.0, None), 0.0)
        for i in range(n):
            u = ~sat_mask(i)
            kk = kap[None, None, :] * exposures_ms[i]
            var = gains[None, None, :] * K * kk * xs + (gains[None, None, :] ** 2) * s0
            w = np.where(u, kk * kk / var, 0.0)
            num += w * np.asarray(frames_dn[i], dtype=np.float64) / kk
            den += w
        with np.errstate(invalid="ignore", divide="ignore"):
            x = np.where(den > 0, num / den, np.nan)
    with np.errstate(divide="ignore"):
        sigma = np.where(den > 0, 1.0 / np.sqrt(den), np.nan)
    used = np.zeros((H, W), dtype=np.int32)
    for i in range(n):
        used += ~sat_mask(i)[:, :, 0]
    tt = np.asarray(exposures_ms, dtype=np.float64)
    s0a = np.broadcast_to(np.asarray(s0, dtype=np.float64), (H, W, C)) if np.ndim(s0) else \
        np.full((1, 1, C), float(s0))
    floor = np.array([float(np.median(1.0 / np.sqrt(((kap[c] * tt) ** 2).sum()
                                                     / (gains[c] ** 2 * s0a[:, :, c]))))
                      for c in range(C)])
    return HDRResult(x, sigma, floor, used, units,
                     {"weights": "inverse variance (Granados et al. 2010)", "iterations": n_iter})


# -- stack directories ---------------------------------------------------------------------------

def _read_frame(path: Path):
    """-> (array H x W x C or H x W float64, saturated mask or None)."""
    suffix = path.suffix.lower()
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    if suffix == ".exr":
        from simgen.io.exr import read_exr

        with_names = _exr_channels(path)
        sat = None
        if "saturated" in with_names:
            sat = read_exr(path, channels=("saturated",))[:, :, 0] > 0.5
        img = read_exr(path)
        return img.astype(np.float64), sat
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise InputError(f"{path}: unreadable NPY ({exc})") from None
        return arr.astype(np.float64), None
    if suffix in (".tif", ".tiff"):
        import tifffile

        try:
            arr = tifffile.imread(path)
        except Exception as exc:
            raise InputError(f"{path}: unreadable TIFF ({exc})") from None
        return arr.astype(np.float64), None
    if suffix == ".png":
        return read_png(path).astype(np.float64), None
    raise InputError(f"{path}: unsupported frame type {suffix!r} (.exr, .npy, .tif, .png)")


def _exr_channels(path: Path) -> list[str]:
    import OpenEXR

    try:
        with OpenEXR.File(str(path), separate_channels=True) as f:
            return list(f.channels().keys())
    except Exception as exc:
        raise InputError(f"{path}: unreadable or truncated EXR ({exc})") from None


def _field(d, key, src, kind=float, required=True, default=None):
    if key not in d:
        if required:
            raise InputError(f"{src}: missing field '{key}'")
        return default
    v = d[key]
    try:
        if kind is float:
            v = float(v)
            if not math.isfinite(v):
                raise ValueError
    except (TypeError, ValueError):
        raise InputError(f"{src}: field '{key}' = {d[key]!r} must be a finite number") from None
    return v


def read_stack(stack_dir) -> dict:
    """Parse ``STACK_DIR/stack.json`` and read its frames (see the module docstring)."""
    d = Path(stack_dir)
    side = d / "stack.json"
    if not d.is_dir():
        raise InputError(f"{d}: no such stack directory")
    if not side.is_file():
        raise InputError(f"{side}: missing sidecar (exposure times and camera data)")
    try:
        meta = json.loads(side.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{side}: malformed JSON ({exc})") from None
    if not isinstance(meta, dict):
        raise InputError(f"{side}: must hold a JSON object")
    frames = meta.get("frames")
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{side}: field 'frames' must be a non-empty list")
    kind = meta.get("kind", "linear")
    if kind not in ("linear", "raw"):
        raise InputError(f"{side}: field 'kind' = {kind!r} (one of linear, raw)")
    sat_dn = _field(meta, "saturation_dn", str(side))
    if sat_dn <= 0:
        raise InputError(f"{side}: field 'saturation_dn' = {sat_dn} must be > 0")
    black = _field(meta, "black_level_dn", str(side), required=False, default=0.0)
    frac = _field(meta, "saturation_fraction", str(side), required=False, default=0.98)
    cfa = meta.get("cfa", "none")
    gains = meta.get("white_balance_gains")
    imgs, times, sats = [], [], []
    for i, fr in enumerate(frames):
        src = f"{side}: frames[{i}]"
        if not isinstance(fr, dict) or "file" not in fr:
            raise InputError(f"{src}: needs 'file' and 'exposure_ms'")
        t = _field(fr, "exposure_ms", src)
        if t <= 0:
            raise InputError(f"{src}: exposure_ms = {t} must be > 0")
        img, sat = _read_frame(d / fr["file"])
        if kind == "raw":
            img = img - black
        if fr.get("dark"):
            dark, _ = _read_frame(d / fr["dark"])
            if dark.shape != img.shape:
                raise InputError(f"{src}: dark frame shape {dark.shape} differs from {img.shape}")
            if kind == "raw":
                dark = dark - black
            img = img - dark
        if sat is None:
            level = frac * sat_dn
            raw_vals = img if not fr.get("dark") else img + dark
            if kind == "linear" and gains is not None and raw_vals.ndim == 3:
                level = level * np.asarray(gains, dtype=np.float64)[None, None, :raw_vals.shape[2]]
            s = raw_vals >= level
            sat = s.any(axis=2) if s.ndim == 3 else s
            if kind == "linear" and raw_vals.ndim == 3 and meta.get("demosaiced", True):
                from scipy.ndimage import binary_dilation

                sat = binary_dilation(sat, iterations=1)
        if imgs and img.shape != imgs[0].shape:
            raise InputError(f"{src}: shape {img.shape} differs from frame 0 {imgs[0].shape}")
        imgs.append(img)
        times.append(t)
        sats.append(sat)
    noise = None
    nz = meta.get("noise")
    if isinstance(nz, dict):
        noise = NoiseModel(_field(nz, "conversion_gain_dn_per_e", f"{side}: noise"),
                           _field(nz, "read_noise_dn", f"{side}: noise"),
                           _field(nz, "dark_noise_dn", f"{side}: noise", required=False,
                                  default=0.0),
                           any(bool(fr.get("dark")) for fr in frames))
    kap = meta.get("dn_per_unit_radiance_per_ms")
    return {"frames": imgs, "exposures_ms": times, "saturated": sats, "noise": noise,
            "kappa_per_ms": kap, "kind": kind, "cfa": cfa, "wb_gains": gains, "meta": meta,
            "sidecar": str(side)}


def site_kappa(shape, cfa, kappa_per_ms) -> np.ndarray:
    """DN per unit radiance per ms of every site of a raw mosaic (CFA) or mono plane."""
    if cfa and cfa != "none":
        from simgen.camera.cfa import channel_map

        return np.asarray(kappa_per_ms, dtype=np.float64)[channel_map(shape, cfa)]
    return np.full(shape, float(np.asarray(kappa_per_ms, dtype=np.float64).ravel()[0]))


class _SiteNoise:
    """The noise model of site values divided by a per-site ``kappa`` map (DN -> DN/kappa)."""

    def __init__(self, noise: NoiseModel, kap_map: np.ndarray):
        kap = kap_map[:, :, None]
        self.conversion_gain_dn_per_e = noise.conversion_gain_dn_per_e / kap
        self._s0 = noise.sigma0_sq() / kap ** 2

    def sigma0_sq(self):
        return self._s0


def merge_raw(frames_dn, exposures_ms, saturated, cfa, kappa_per_ms=None,
              noise: NoiseModel | None = None, demosaic: bool = True, n_iter: int = 3
              ) -> HDRResult:
    """Merge single-plane raw frames (DN above black, dark-subtracted; CFA mosaic or mono).

    Every site is merged in its own channel's units (``kappa`` of its CFA colour), so the result
    is a per-site radiance plane: for a spectrally flat (white) source and an achromatic GSF it
    *is* ``l_in conv g`` at every site, with no interpolation (``demosaic=False``: one ``Y``
    channel). ``demosaic=True`` (CFA only) interpolates it bilinearly to R,G,B (sigma likewise,
    an approximation of the interpolated noise); NaNs (saturated everywhere) spread by 1 pixel.
    """
    shape = np.asarray(frames_dn[0]).shape
    if kappa_per_ms is None:
        kap_map = np.ones(shape)
        units = "DN/ms"
    else:
        kap_map = site_kappa(shape, cfa, kappa_per_ms)
        units = "radiance"
    nz = None if noise is None else _SiteNoise(noise, kap_map)
    res = merge_stack([np.asarray(f, dtype=np.float64)[:, :, None] / kap_map[:, :, None]
                       for f in frames_dn], exposures_ms, saturated, [1.0], nz, None, n_iter)
    res.units = units
    res.meta["sites"] = "per-site radiance (no interpolation)"
    if not (demosaic and cfa and cfa != "none"):
        return res
    from scipy.ndimage import binary_dilation

    from simgen.camera.cfa import demosaic as _demosaic

    x = res.radiance[:, :, 0]
    nan = ~np.isfinite(x)
    rgb = _demosaic(np.where(nan, 0.0, x), cfa, "bilinear")
    nan3 = binary_dilation(nan, iterations=1)
    rgb[nan3] = np.nan
    sig3 = None
    floor = None
    if res.sigma is not None and noise is not None:
        sg = res.sigma[:, :, 0]
        sig3 = _demosaic(np.where(nan, 0.0, sg), cfa, "bilinear")
        sig3[nan3] = np.nan
        s0 = noise.sigma0_sq()
        tt = np.asarray(exposures_ms, dtype=np.float64)
        kp = np.ones(3) if kappa_per_ms is None else np.asarray(kappa_per_ms, dtype=np.float64)
        floor = np.array([math.sqrt(s0 / float(((kp[c] * tt) ** 2).sum())) for c in range(3)])
    return HDRResult(rgb, sig3, floor, res.n_used, units, dict(res.meta, demosaic="bilinear"))


def merge_stack_dir(stack_dir, demosaic: bool = True, n_iter: int = 3) -> HDRResult:
    """Read and merge a stack directory (see the module docstring). Raw single-plane stacks
    (CFA mosaic or mono) are merged per site (:func:`merge_raw`)."""
    st = read_stack(stack_dir)
    frames = st["frames"]
    if st["kind"] == "raw" and frames[0].ndim == 2:
        return merge_raw(frames, st["exposures_ms"], st["saturated"], st["cfa"],
                         st["kappa_per_ms"], st["noise"], demosaic, n_iter)
    if frames[0].ndim == 2:
        frames = [f[:, :, None] for f in frames]
    return merge_stack(frames, st["exposures_ms"], st["saturated"], st["kappa_per_ms"],
                       st["noise"], st["wb_gains"], n_iter)


def write_hdr(path, res: HDRResult, attributes: dict | None = None) -> Path:
    """Write the merge: R,G,B (or Y) plus sigma channels and noise-floor attributes."""
    from simgen.io.exr import write_exr

    x = res.radiance
    C = x.shape[2]
    names = ["R", "G", "B"] if C == 3 else ["Y"] if C == 1 else [f"C{i}" for i in range(C)]
    arrays = [x]
    chans = list(names)
    if res.sigma is not None:
        arrays.append(res.sigma)
        chans += [f"sigma.{n}" for n in names]
    attrs = {"units": res.units, "merge": str(res.meta.get("weights", ""))}
    if res.noise_floor is not None:
        for n, v in zip(names, res.noise_floor):
            attrs[f"noise_floor_{n}"] = float(v)
        if C == 3:
            attrs["noise_floor_Y"] = float(math.sqrt(sum((LUMA[c] * res.noise_floor[c]) ** 2
                                                         for c in range(3))))
    attrs.update(attributes or {})
    return write_exr(path, np.concatenate(arrays, axis=2).astype(np.float32), channels=chans,
                     attributes=attrs)


def merge_to_exr(stack_dir, out, demosaic: bool = True) -> dict:
    """Merge the stack directory ``stack_dir`` into the EXR ``out`` (:func:`write_hdr`); returns
    a summary: ``out``, ``units``, ``shape``, ``saturated_everywhere_fraction`` (pixels with an
    unknown value in some channel), ``noise_floor`` (per channel) and ``weights``."""
    out = Path(out)
    if out.suffix.lower() != ".exr":
        raise InputError(f"--out {out}: the merge is written as .exr")
    res = merge_stack_dir(stack_dir, demosaic=demosaic)
    write_hdr(out, res, attributes={"stack": str(stack_dir)})
    fin = np.isfinite(res.radiance)
    return {"out": str(out), "units": res.units, "shape": list(res.radiance.shape),
            "saturated_everywhere_fraction": float(1.0 - fin.all(axis=2).mean()),
            "noise_floor": None if res.noise_floor is None else
            [float(v) for v in res.noise_floor], "weights": res.meta.get("weights")}


def write_stack(stack_dir, frames_dn, exposures_ms, saturated, *, saturation_dn: float,
                kappa_per_ms=None, noise: NoiseModel | None = None, wb_gains=None,
                darks=None, extra: dict | None = None) -> Path:
    """Write a linear stack directory (frames as EXR R,G,B + ``saturated`` channel)."""
    from simgen.io.atomic import write_json
    from simgen.io.exr import write_exr

    d = Path(stack_dir)
    d.mkdir(parents=True, exist_ok=True)
    entries = []
    for i, (f, t, s) in enumerate(zip(frames_dn, exposures_ms, saturated)):
        name = f"exp_{i:02d}.exr"
        arr = np.concatenate([np.asarray(f, dtype=np.float32),
                              np.asarray(s, dtype=np.float32)[:, :, None]], axis=2)
        write_exr(d / name, arr, channels=("R", "G", "B", "saturated"),
                  attributes={"exposure_ms": float(t)})
        e = {"file": name, "exposure_ms": float(t)}
        if darks is not None:
            dn = f"dark_{i:02d}.exr"
            write_exr(d / dn, np.asarray(darks[i], dtype=np.float32))
            e["dark"] = dn
        entries.append(e)
    meta = {"format": STACK_FORMAT, "kind": "linear", "frames": entries,
            "saturation_dn": float(saturation_dn), "black_level_dn": 0.0}
    if wb_gains is not None:
        meta["white_balance_gains"] = [float(v) for v in wb_gains]
    if kappa_per_ms is not None:
        meta["dn_per_unit_radiance_per_ms"] = [float(v) for v in kappa_per_ms]
    if noise is not None:
        meta["noise"] = {"conversion_gain_dn_per_e": noise.conversion_gain_dn_per_e,
                         "read_noise_dn": noise.read_noise_dn,
                         "dark_noise_dn": noise.dark_noise_dn}
    meta.update(extra or {})
    write_json(d / "stack.json", meta)
    return d
