"""spa's working on one image, collected for reports.

Reads an :class:`~deglare.methods.spa.estimate.SpaResult` (its ``info`` and ``sources``) and
recomputes, from spa's own public steps, what the result does not keep: the dark pixels ``D``
(:func:`~deglare.methods.spa.dark_points.select_dark_points` with the same parameters; a result
whose ``info`` carries ``dark_yx`` is used as is) and the component labelling
(:func:`~deglare.methods.spa.footprints._components`) that the sources' ``label_ids`` refer to.
Nothing here changes the estimate.

With a dataset's truth it also measures what spa cannot see:

* ``ideal``: the noise-free glare-free reference (expected DN, clipped at saturation). At ``D``
  the dark-channel prior (He et al. 2009/2011) says the capture is stray light only; the share
  of the captured light that is the scene's own direct light there, ``g(0) sum_D ideal /
  sum_D Y`` per channel (``g(0)``: the GSF's central value, the part of a pixel's own
  radiance it keeps), measures how far the prior fails (0: it holds; noise can take it above 1
  where the capture is near 0).
* ``truth``: the unclipped glare-free radiance in the capture's DN (the renders through the
  camera profile: ``L conv delta`` times the camera's DN per unit radiance and white-balance
  gains, :meth:`simgen.camera.model.Camera.optical_image` with ``glare_free=True``). spa's model
  is ``Y = min(G * X, s)`` with ``X`` in those units (the glare-free capture is ``X`` itself:
  its GSF is the delta), so a component's true integrated radiance is ``sum_{footprint} X``, to
  compare with the estimate's ``sum_j x_j |L_j| + c`` (:attr:`SourceEstimate.integrated`). A
  component is *truly* a source by spa's own criterion (:mod:`deglare.methods.spa.sources`):
  its true integrated radiance is at least ``SOURCE_FACTOR`` times its clip-level content
  ``|F| s / g(0)``.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field

import numpy as np

from deglare.methods.common import as_image, central_value, saturated_mask, saturation_levels
from deglare.methods.spa.dark_points import select_dark_points
from deglare.methods.spa.estimate import SpaResult, spa, spa_estimate
from deglare.methods.spa.footprints import _components
from deglare.methods.spa.sources import SOURCE_FACTOR

# a component whose true integrated radiance is at least this many times its clip-level content
# counts as a *lamp* (a directly seen emitter: headlamps and street lamps are 1e4-1e7 cd/m^2,
# lit surfaces a few times the clip level at most); the acceptance's "true glare sources"
LAMP_FACTOR = 10.0

_DEFAULTS = {k: v.default for k, v in inspect.signature(spa_estimate).parameters.items()
             if v.default is not inspect.Parameter.empty}
_DARK_KEYS = ("blur_sigma_px", "margin_px", "patch_px", "dark_points", "cell_px")


def estimator_for(func):
    """The estimator that returns ``func``'s result with its working (a :class:`SpaResult`
    whose ``output`` is ``func``'s), or None for a function without one (every method but
    spa)."""
    return _spa_kept if func is spa else None


def _spa_kept(*args, **kwargs) -> SpaResult:
    """:func:`spa_estimate` without the filled capture (a full-size float64 image a caller
    keeping many results does not need: :func:`collect` reads ``info`` and ``sources``)."""
    res = spa_estimate(*args, **kwargs)
    res.filled = None
    return res


@dataclass
class Working:
    """spa's working on one image: ``summary`` (JSON-ready numbers) and the arrays of its
    overlay figure (``dark_yx``: rows / columns of ``D``; ``classes``: H x W int8, 0 unsaturated,
    1 a clipped surface, 2 a glare source, in any channel, a source winning)."""

    summary: dict
    dark_yx: tuple = (np.zeros(0, int), np.zeros(0, int))
    classes: np.ndarray | None = None
    components: list = field(default_factory=list)


def _stray_estimate(info: dict, ch: dict, params: dict) -> str:
    """Which stray-light estimate the solve used (``info["stray_estimate"]`` when spa states
    it; else derived from the solver's quantile and the scene-glare step)."""
    told = ch.get("stray_estimate", info.get("stray_estimate"))
    if told:
        return str(told)
    q = (ch.get("solver_info") or {}).get("quantile")
    if q is None:
        return "none"
    what = ("least absolute deviations (median)" if q >= 0.5 else
            f"robust lower envelope (quantile {q:.2f} regression of Y(D))" if q > 0 else
            "upper bound (as much stray light as the constraints allow)")
    if params.get("scene_glare", _DEFAULTS.get("scene_glare", True)):
        what += ", the scene's own glare removed"
    return what


def collect(result: SpaResult, image, gsf, saturation=None, params: dict | None = None,
            truth=None, ideal=None) -> Working:
    """spa's working on ``image`` (the input ``result`` was computed from, same ``gsf``,
    ``saturation`` and ``params``); ``truth`` / ``ideal``: see the module docstring (H x W x C,
    optional)."""
    params = {**_DEFAULTS, **(params or {})}
    img = as_image(image, "spa")
    H, W, C = img.shape
    info = result.info or {}
    levels = saturation_levels(saturation, C, "spa")
    mask = saturated_mask(img, levels)
    any_sat = mask.any(axis=2)
    summ: dict = {"saturated_px": int(any_sat.sum()),
                  "saturated_fraction": float(any_sat.mean())}
    if "note" in info or not info.get("channels"):
        summ["note"] = str(info.get("note", "no source estimate"))
        return Working(summ, classes=np.zeros((H, W), np.int8))
    if "dark_yx" in info:
        dy, dx = (np.asarray(v, int) for v in info["dark_yx"])
    else:
        dy, dx, *_ = select_dark_points(img, levels, any_sat,
                                        **{k: params[k] for k in _DARK_KEYS})
    summ.update(dark_points=int(dy.size), cell_px=info.get("cell_px"))
    if ideal is not None:
        ideal = np.asarray(ideal, np.float64)
    if truth is not None:
        truth = np.asarray(truth, np.float64)
        summ["truth_check"] = _truth_check(truth, ideal, levels)
    classes = np.zeros((H, W), np.int8)
    chans, comps = [], []
    by_ch: dict = {}
    for s in result.sources:
        by_ch.setdefault(s.channel, []).append(s)
    for ch in info["channels"]:
        c = int(ch.get("channel", len(chans)))
        row = {"channel": c, "saturated_px": int(ch.get("saturated_px", 0))}
        if row["saturated_px"]:
            si = ch.get("solver_info") or {}
            row.update(solver=str(ch.get("solver", si.get("status", "n/a"))),
                       iterations=si.get("iterations"), max_violation=si.get("max_violation"),
                       constraint_violation=ch.get("constraint_violation"),
                       stray_estimate=_stray_estimate(info, ch, params),
                       prior_outlier_share=ch.get("prior_outlier_share"),
                       components=ch.get("components"), sources=ch.get("sources"),
                       surfaces=ch.get("surfaces"))
            y = img[dy, dx, c]
            g0 = central_value(gsf, H, W, c)
            if ideal is not None and y.size and float(y.sum()) > 0:
                row["dark_scene_share_true"] = float(g0 * ideal[dy, dx, c].sum() / y.sum())
            labels, _, _ = _components(mask[:, :, c], int(params["max_components"]))
            for s in by_ch.get(c, []):
                comps.append(_component(s, labels, truth, float(levels[c]), g0, classes))
        chans.append(row)
    summ["channels"] = chans
    summ["components"] = comps
    summ["radiance"] = radiance_summary(comps)
    return Working(summ, (dy, dx), classes, comps)


def _component(s, labels, truth, level, g0, classes) -> dict:
    ids = [int(k) for k in s.label_ids] or [int(s.label)]
    sel = np.isin(labels, ids)
    classes[sel] = np.maximum(classes[sel], 2 if s.is_source else 1)
    clip = float(s.clip_content) or float(s.area_px) * level / g0
    d = {"channel": int(s.channel), "labels": len(ids), "area_px": int(s.area_px),
         "centroid_yx": [round(float(v), 1) for v in s.centroid_yx], "merged": bool(s.merged),
         "class": "source" if s.is_source else "surface", "estimated": float(s.integrated),
         "fitted": float(s.fitted), "clip_content": clip}
    if truth is not None:
        if int(sel.sum()) != int(s.area_px):  # a labelling other than spa's: no truth
            d["true"] = None
        else:
            t = float(truth[:, :, s.channel][sel].sum())
            d["true"] = t
            d["ratio"] = float(s.integrated / t) if t > 0 else None
            d["true_class"] = "source" if t >= SOURCE_FACTOR * clip else "surface"
            d["true_lamp"] = bool(t >= LAMP_FACTOR * clip)
    return d


def radiance_summary(comps: list) -> dict:
    """Estimated / true integrated radiance over the components with a truth: per estimated
    class and for the true sources, the count, median ratio and median ``|ratio - 1|``; the
    class confusion (estimated class x true class) and the total ``sum est / sum true``."""
    out: dict = {"components": len(comps)}
    known = [d for d in comps if d.get("ratio") is not None]
    out["with_truth"] = len(known)
    if not known:
        return out
    groups = {"classed_source": [d for d in known if d["class"] == "source"],
              "classed_surface": [d for d in known if d["class"] == "surface"],
              "true_source": [d for d in known if d["true_class"] == "source"],
              "true_lamp": [d for d in known if d.get("true_lamp")]}
    for name, ds in groups.items():
        r = np.asarray([d["ratio"] for d in ds], float)
        out[name] = {"n": int(r.size),
                     "median_ratio": float(np.median(r)) if r.size else None,
                     "median_abs_error": float(np.median(np.abs(r - 1))) if r.size else None}
    out["confusion"] = {f"{a}_as_{b}": sum(1 for d in known if d["true_class"] == a
                                           and d["class"] == b)
                        for a in ("source", "surface") for b in ("source", "surface")}
    tt = sum(d["true"] for d in known)
    out["total_ratio"] = float(sum(d["estimated"] for d in known) / tt) if tt > 0 else None
    return out


def _truth_check(truth, ideal, levels) -> dict | None:
    """How well the truth agrees with the noise-free reference where that is not clipped
    (median of ``truth / ideal`` over pixels at 1-90 % of the clip level); None without one."""
    if ideal is None:
        return None
    lv = np.where(np.isfinite(levels), levels, np.inf)[None, None, :]
    ok = (ideal > 0.01 * lv) & (ideal < 0.9 * lv)
    if not ok.any():
        return {"pixels": 0, "median_ratio": None}
    r = truth[ok] / ideal[ok]
    return {"pixels": int(ok.sum()), "median_ratio": float(np.median(r)),
            "p05": float(np.quantile(r, 0.05)), "p95": float(np.quantile(r, 0.95))}
