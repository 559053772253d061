"""The photo pair's speed-ups change no result: the byte-bounded optics caches (with the
irradiance-stage results) and the candidate fits in threads (:meth:`simgen.gap.diagnose.
GapProblem._map_fits`) against the uncached, sequential path written here (the 4-entry cache of
the convolutions only, one thread), on a synthetic pair whose streaks are drawn in this test."""

from __future__ import annotations

import numpy as np
import pytest

from simgen.camera.model import Camera
from simgen.camera.transfer import encode, quantise
from simgen.gap.pairbase import PairGapProblem
from simgen.io.png import write_png
from simgen.render.analytic import night_scene


def _pair(tmp_path):
    """A clear shot of the analytic night scene and a flare shot with two lines through every
    source (drawn here, not by the fit's spike model) and a 0.9x exposure."""
    from scipy import ndimage

    rad = night_scene(200, 120, seed=5, headlamp_cd_m2=2e5, lamp_cd_m2=2e5, sign_cd_m2=2.0) * 0.2
    clear = np.clip(rad, 0, None)
    src = (clear >= 0.97).any(axis=2)
    lab, n = ndimage.label(src)
    H, W = src.shape
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    lines = np.zeros((H, W))
    for cy, cx in ndimage.center_of_mass(src, lab, range(1, n + 1)):
        for t in np.deg2rad((25.0, 110.0)):
            dist = (xx - cx) * np.sin(t) - (yy - cy) * np.cos(t)
            lines += 0.02 * np.exp(-0.5 * (dist / 0.6) ** 2)
    flare = (clear + lines[:, :, None]) * 0.9
    paths = []
    for name, img in (("flare.png", flare), ("clear.png", clear)):
        write_png(tmp_path / name, quantise(encode(np.clip(img, 0, 1), "srgb"), 8))
        paths.append(tmp_path / name)
    return paths


def _essence(rep: dict) -> dict:
    """What a diagnosis reports, without the simulations and cameras."""
    def cand(r):
        return {k: r[k] for k in ("effect", "params", "gap_after", "gap_fit", "gap_test",
                                  "explained_test", "n_params") if k in r} | {
            "spikes": r.get("spikes")}
    return {"verdict": rep["verdict"]["text"], "kind": rep["verdict"]["kind"],
            "explained_test": rep["verdict"]["explained_test"],
            "candidates": [cand(r) for r in rep["candidates"]],
            "combination": {k: v for k, v in (rep["combination"] or {}).items()}}


@pytest.mark.slow
def test_cached_threaded_diagnosis_equals_the_sequential_uncached_one(tmp_path, monkeypatch):
    from simgen.gap.pairs import diagnose_pair

    flare, clear = _pair(tmp_path)
    cands = ("starburst", "extra_glare", "ghosts")
    assert PairGapProblem.FIT_THREADS == 2 and PairGapProblem.OPT_CACHE_BYTES
    _, fast = diagnose_pair(flare, clear, 200, cands)
    with monkeypatch.context() as m:
        m.setattr(PairGapProblem, "FIT_THREADS", 1)
        m.setattr(PairGapProblem, "OPT_CACHE_BYTES", None)  # the 4 convolutions of GapProblem
        prob, slow = diagnose_pair(flare, clear, 200, cands)
        assert "_post_cache" not in prob.__dict__ and len(prob._opt_cache) <= 4
    assert _essence(fast) == _essence(slow)


def test_optics_cache_is_bounded_and_returns_the_computed_values(tmp_path):
    from simgen.gap.pairs import load_pair

    flare, clear = _pair(tmp_path)
    F, C, _ = load_pair(flare, clear, 120)
    prob = PairGapProblem(F, C)
    one = prob.base_sim.nbytes
    prob.OPT_CACHE_BYTES = 3 * one  # room for three images per cache
    fresh = PairGapProblem(F, C)
    fresh.OPT_CACHE_BYTES = None
    fresh.OPT_CACHE_ENTRIES = 1

    def cam(p, glare, refl):
        return Camera(p.camera.profile, gsf=p.camera.gsf,
                      effects=[("extra_glare", {"b": glare}), ("ghosts", {"reflectance": refl})])

    settings = [(g, r) for g in (1e-4, 2e-4, 4e-4) for r in (1e-3, 2e-3)]
    first = {s: prob.simulate(cam(prob, *s)) for s in settings}
    for s in settings[::-1] + settings:  # hits and misses, in both orders
        got = prob.simulate(cam(prob, *s))
        np.testing.assert_array_equal(got, first[s])
        np.testing.assert_array_equal(got, fresh.simulate(cam(fresh, *s)))
    for c in (prob._opt_cache, prob._post_cache):
        assert 0 < len(c) <= 3 and sum(v.nbytes for v in c.values()) <= 3 * one
    assert len(fresh._opt_cache) == 1 and "_post_cache" not in fresh.__dict__


def test_lines_nanmedian_is_numpys():
    """The one-sort median of :mod:`simgen.gap.lines` gives NumPy's ``nanmedian`` exactly
    (odd and even counts, ties, rows with no finite value)."""
    import warnings

    from simgen.gap.lines import _nanmedian

    rng = np.random.default_rng(4)
    for _ in range(300):
        x = rng.normal(size=(int(rng.integers(1, 5)), int(rng.integers(1, 5)),
                             int(rng.integers(2, 30))))
        if rng.random() < 0.4:
            x = np.round(x, 1)  # ties
        x[rng.random(x.shape) < rng.random()] = np.nan
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            ref = np.nanmedian(x, axis=2)
        np.testing.assert_array_equal(_nanmedian(x), ref)


def test_line_scans_in_threads_equal_the_sequential_ones(monkeypatch):
    """:func:`simgen.gap.lines.line_directions` with its scans in threads gives the sequential
    result, twins (a centre within ``SHARE_PX`` of one scanned) sharing their centre's list."""
    from simgen.gap import lines

    rng = np.random.default_rng(7)
    H, W = 90, 140
    yy, xx = np.mgrid[:H, :W].astype(np.float64)
    exc = rng.normal(0.0, 0.002, (H, W))
    centres = [(30.0, 40.0), (31.0, 41.5), (60.0, 100.0), (20.0, 110.0)]
    for (cy, cx), t in zip(centres[::2], np.deg2rad((20.0, 115.0))):
        along = (xx - cx) * np.cos(t) + (yy - cy) * np.sin(t)
        across = -(xx - cx) * np.sin(t) + (yy - cy) * np.cos(t)
        exc += np.where(along > 0, 0.02 * np.exp(-0.5 * (across / 0.6) ** 2), 0.0)
    use = np.ones((H, W), bool)
    got = lines.line_directions(exc, use, centres)
    monkeypatch.setattr(lines, "SCAN_THREADS", 1)
    ref = lines.line_directions(exc, use, centres)
    assert got == ref and any(got)
    assert got[1] is got[0] and ref[1] is ref[0]
