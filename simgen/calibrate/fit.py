"""Joint parametric GSF fit from point-source HDR captures: the calibration objective of Alam,
Kaleem and Kelouwani (2024), joint over cameras.

Objective (saturated-pixel-aware glare reduction, the GSF calibration; joint over cameras)::

    min_p  sum_i alpha_i * mean_{x in V_i} ( log (l_in,i conv g_p)(x) - log l_capt,i(x) )^2
           + lambda * ||p||^2

with ``g_p(r) = p1*delta(r) + sum_k b_k exp(-a_k r^c_k)`` (model ``exp``: one term,
``p2, p3, p4 = b, a, c``; model ``exp-sum``: ``K`` terms), ``V_i`` the valid pixels of camera
``i`` (finite, not saturated in every exposure, and above the noise floor: ``l_capt >=
snr_min * sigma``), ``||p||`` the L2 norm of the natural parameters. The data term of a camera is
the **mean** over its valid pixels (the squared norm divided by the pixel count), so ``alpha_i``
is a pure per-camera weight and cameras of different resolutions are not weighted by their
pixel count; all captures of one camera (pairs with the same name) are pooled.

The saved GSF states ``reference_width_px`` = the captures' width when all pairs share it, so
:mod:`simgen.camera.gsf` resamples it to other widths.

The pieces live in three modules; this one re-exports them, so ``simgen.calibrate.fit`` stays the
one import path of the fit:

* :mod:`simgen.calibrate.pairs` -- the inputs (:class:`CalibrationPair`, :func:`load_pair`), the
  valid pixels and the stratified, unbiased pixel sample (:func:`sample_pairs`);
* :mod:`simgen.calibrate.objective` -- the exact discrete model at the sampled pixels, the
  least-squares problem and its start points (variable projection);
* this module -- the fit itself: from the start points, all parameters are refined with
  ``scipy.optimize.least_squares`` (trust-region reflective, box bounds, analytic Jacobian) in
  ``theta = (p1, log b_k, log a_k, c_k)``; the joint and per-camera fits; scoring; provenance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from simgen.calibrate.objective import (  # noqa: F401  (re-exported: the fit's import path)
    A_MAX,
    A_MIN,
    B_MAX,
    B_MIN,
    C_MAX,
    C_MIN,
    P1_MAX,
    SIGMA_SYS,
    WEIGHTINGS,
    Design,
    Problem,
    gsf_to_natural,
    model_values,
    n_params,
    natural_to_gsf,
    natural_to_theta,
    start_points,
    theta_bounds,
    theta_to_natural,
)
from simgen.calibrate.pairs import (  # noqa: F401  (re-exported: the fit's import path)
    CHANNELS,
    CalibrationPair,
    PairSamples,
    check_pair,
    estimate_noise_floor,
    load_pair,
    sample_pair,
    sample_pairs,
    sigma_to_channel,
    to_channel,
    valid_mask,
)
from simgen.camera.gsf import ParametricGSF, save_gsf
from simgen.errors import InputError
from simgen.io.atomic import to_jsonable

MODELS = ("exp", "exp-sum")


# -- public fitting API --------------------------------------------------------------------------

def _blas_single_thread():
    """Limit BLAS/LAPACK to one thread during the fit: the problem's matrices are tall and thin
    (S x <= 13), where threaded OpenBLAS SVDs are 20-50x slower than one thread on a loaded
    machine. Uses ``threadpoolctl`` when installed (a no-op otherwise)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional dependency
        import contextlib

        return contextlib.nullcontext()
    return threadpool_limits(limits=1)


@dataclass
class FitResult:
    """A fitted GSF. ``rmse_log``: alpha-weighted RMS log residual over the valid pixels
    (estimated from the weighted subsample); ``per_camera_rmse``: that of each camera."""

    gsf: ParametricGSF
    model: str
    n_terms: int
    natural: np.ndarray
    rmse_log: float
    per_camera_rmse: dict
    cameras: list
    alpha: dict
    lam: float
    cost: float
    nfev: int
    success: bool
    message: str

    @property
    def params(self) -> dict:
        return params_dict(self.natural, self.n_terms, self.model)


def params_dict(nat, n_terms: int, model: str) -> dict:
    nat = [float(v) for v in nat]
    if model == "exp":
        return {"p1": nat[0], "p2": nat[1], "p3": nat[2], "p4": nat[3]}
    return {"p1": nat[0], "terms": [{"b": nat[1 + 3 * k], "a": nat[2 + 3 * k],
                                     "c": nat[3 + 3 * k]} for k in range(n_terms)]}


def _resolve_model(model: str, n_terms: int | None) -> int:
    if model not in MODELS:
        raise InputError(f"--model {model!r} unknown (one of {', '.join(MODELS)})")
    if model == "exp":
        if n_terms not in (None, 1):
            raise InputError(f"model 'exp' has one term, got --terms {n_terms}")
        return 1
    n = 2 if n_terms is None else int(n_terms)
    if not 1 <= n <= 4:
        raise InputError(f"--terms {n} out of range (1..4)")
    return n


def fit_samples(samples: list[PairSamples], model: str = "exp", n_terms: int | None = None,
                alpha: dict | None = None, lam: float = 0.0, reference_width_px=None,
                n_starts: int = 2, start: np.ndarray | None = None, seed: int = 0,
                max_nfev: int = 100, weighting: str = "snr", ftol: float = 1e-9) -> FitResult:
    """Fit one GSF to sampled pairs (one camera or several: the joint fit)."""
    K = _resolve_model(model, n_terms)
    if lam < 0 or not math.isfinite(lam):
        raise InputError(f"--lambda {lam} must be finite and >= 0")
    names = list(dict.fromkeys(s.name for s in samples))
    if alpha:
        unknown = [n for n in alpha if n not in names]
        if unknown:
            raise InputError(f"--alpha: unknown camera name {unknown[0]!r} (cameras: "
                             f"{', '.join(names)})")
        for n, v in alpha.items():
            if not (v >= 0 and math.isfinite(v)):
                raise InputError(f"--alpha {n}={v}: weight must be finite and >= 0")
        if sum(alpha.get(n, 1.0) for n in names) <= 0:
            raise InputError("--alpha: all camera weights are zero")
    prob = Problem(samples, K, alpha, lam, weighting)
    lo, hi = theta_bounds(K)
    best = None
    with _blas_single_thread():
        starts = [np.asarray(start, dtype=np.float64)] if start is not None else \
            start_points(prob, n_starts, seed)
        for nat0 in starts:
            th0 = np.clip(natural_to_theta(nat0, K), lo + 1e-12, hi - 1e-12)
            res = least_squares(prob.residuals, th0, jac=prob.jacobian, bounds=(lo, hi),
                                method="trf", x_scale="jac", ftol=ftol, xtol=ftol, gtol=ftol,
                                max_nfev=max_nfev)
            if best is None or res.cost < best.cost:
                best = res
    nat = theta_to_natural(best.x, K)
    if model == "exp-sum" and K > 1:  # canonical order: slowest-decaying term last
        terms = sorted([tuple(nat[1 + 3 * k: 4 + 3 * k]) for k in range(K)], key=lambda z: -z[2])
        nat = np.array([nat[0]] + [v for tt in terms for v in tt])
    gsf = natural_to_gsf(nat, K, model, reference_width_px)
    nfev = prob.nfev
    if weighting != "pixel":
        prob = Problem(samples, K, alpha, lam, "pixel")
    per = prob.rmse_by_camera(nat)
    return FitResult(gsf, model, K, nat, prob.joint_rmse(nat), per, names, dict(prob.alpha),
                     lam, float(best.cost), nfev, bool(best.success), str(best.message))


def common_width(pairs) -> float | None:
    """The pixel-scale reference of the fit: the width the radii refer to (a capture's
    ``reference_width_px`` attribute, e.g. the full sensor width for a native-pitch window, else
    its width), when all pairs share it; None otherwise."""
    widths = {float(p.meta.get("reference_width_px", p.shape[1])) for p in pairs}
    return widths.pop() if len(widths) == 1 else None


@dataclass
class Calibration:
    """Joint fit plus each camera fitted alone."""

    joint: FitResult
    single: dict  # name -> FitResult
    samples: list

    def to_json(self) -> dict:
        per = {}
        for n, r in self.single.items():
            per[n] = {"params": r.params, "rmse_log": r.rmse_log,
                      "rmse_log_joint": self.joint.per_camera_rmse[n],
                      "alpha": self.joint.alpha[n]}
        return {"model": self.joint.model, "params": self.joint.params,
                "per_camera": per, "rmse_log": self.joint.rmse_log,
                "lambda": self.joint.lam, "nfev": self.joint.nfev,
                "success": self.joint.success}


def calibrate(pairs: list[CalibrationPair], model: str = "exp", n_terms: int | None = None,
              alpha: dict | None = None, lam: float = 0.0, per_camera: bool = True,
              snr_min: float = 5.0, per_bin: int = 160, n_bins: int = 48, seed: int = 0,
              weighting: str = "snr") -> Calibration:
    """Sample the pairs, fit the joint GSF and (optionally) each camera alone."""
    if not pairs:
        raise InputError("fit: no pairs given (use --pair NAME IN.exr CAPT.exr)")
    names = list(dict.fromkeys(p.name for p in pairs))
    if alpha:
        unknown = [n for n in alpha if n not in names]
        if unknown:
            raise InputError(f"--alpha: unknown camera name {unknown[0]!r} (cameras: "
                             f"{', '.join(names)})")
    _resolve_model(model, n_terms)
    samples = sample_pairs(pairs, snr_min=snr_min, per_bin=per_bin, n_bins=n_bins, seed=seed)
    ref = common_width(pairs)
    joint = fit_samples(samples, model, n_terms, alpha, lam, ref, seed=seed, weighting=weighting)
    single = {}
    if per_camera:
        for n in names:
            sub = [s for s in samples if s.name == n]
            if len(names) == 1:
                single[n] = joint
            else:
                single[n] = fit_samples(sub, model, n_terms, None, lam, ref, seed=seed,
                                        weighting=weighting)
    return Calibration(joint, single, samples)


def score(gsf: ParametricGSF, samples: list[PairSamples]) -> dict[str, float]:
    """RMS log residual of ``gsf`` per camera on sampled pairs (held-out scoring)."""
    nat, K = gsf_to_natural(gsf)
    return Problem(samples, K, None).rmse_by_camera(nat)


def predict_full(l_in: np.ndarray, gsf) -> np.ndarray:
    """The full-frame model ``l_in conv g`` through the project's FFT convolution (float64)."""
    from simgen.camera.convolve import convolve

    return convolve(np.asarray(l_in, dtype=np.float64), gsf)


def provenance(pairs, result: FitResult, extra: dict | None = None) -> dict:
    """Provenance table for the GSF file."""
    from simgen import __version__

    prov = {
        "method": "joint log-domain point-source fit (simgen.calibrate.fit)",
        "objective": "sum_i alpha_i mean_V_i (log(l_in conv g) - log l_capt)^2 + lambda ||p||^2",
        "model": result.model,
        "n_terms": result.n_terms,
        "lambda": result.lam,
        "alpha": dict(result.alpha),
        "rmse_log": result.rmse_log,
        "rmse_log_per_camera": dict(result.per_camera_rmse),
        "pairs": [p.source for p in pairs],
        "cameras": list(result.cameras),
        "simgen_version": __version__,
    }
    if extra:
        prov.update(extra)
    return prov


def fit_to_file(pair_specs, out, *, channel: str = "Y", model: str = "exp",
                n_terms: int | None = None, alpha: dict | None = None, lam: float = 0.0,
                per_camera: bool = True, snr_min: float = 5.0, seed: int = 0,
                weighting: str = "snr") -> dict:
    """Load the pairs ``(NAME, IN, CAPT)`` of ``pair_specs``, :func:`calibrate` them and save the
    joint GSF to the TOML ``out`` with its :func:`provenance`; returns
    :meth:`Calibration.to_json` plus ``out``."""
    alpha = alpha or {}
    names = list(dict.fromkeys(p[0] for p in pair_specs))
    for n in alpha:
        if n not in names:
            raise InputError(f"--alpha: unknown camera name {n!r} (cameras: {', '.join(names)})")
    out = Path(out)
    if out.suffix.lower() != ".toml":
        raise InputError(f"--out {out}: the GSF is written as .toml")
    pairs = [load_pair(n, i, c, channel) for n, i, c in pair_specs]
    cal = calibrate(pairs, model, n_terms, alpha, lam, per_camera=per_camera, snr_min=snr_min,
                    seed=seed, weighting=weighting)
    doc = cal.to_json()
    prov = provenance(pairs, cal.joint, {"weighting": weighting, "snr_min": snr_min,
                                         "channel": channel,
                                         "pairs": [list(p) for p in pair_specs]})
    save_gsf(out, cal.joint.gsf, to_jsonable(prov))
    doc["out"] = str(out)
    return doc
