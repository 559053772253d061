"""The combination of effects of a gap diagnosis: greedy growth with a joint refit.

:meth:`simgen.gap.diagnose.GapProblem.diagnose` ranks every candidate alone; the combination
starts from the best one and grows greedily (:func:`grow_combination`), at most ``MAX_COMBO``
effects. Each step fits every remaining candidate on top of the effects chosen so far (on the
fit tiles) and scores it on the held-out tiles. A first effect fitted *alone* absorbs what it can
of a second one (a vignetting fitted alone also darkens where a wide glare veil is missing; a
ghost fitted alone takes some of a defocus blur), so the second, fitted on that residual, is
weak, and another candidate may fit the distorted residual better ("starburst stands in for
extra_glare next to vignetting"). Hence the **joint refit** (backfitting, Hastie & Tibshirani,
*Generalized Additive Models*, 1990, sec. 4.4: each component refitted on the partial residual
of the others): for the ``JOINT_TOP`` (2) best candidates of the step, each effect already
chosen is refitted on top of the others and the candidate, then the candidate on top of the
refitted ones (one round), and the refitted combination is scored on the held-out tiles like
the plain one. The step takes the best of the plain and refitted combinations; it joins by the
rule of :func:`simgen.gap.verdict.combo_step`, compared with the combination before the step.
Every fit is on the fit tiles only, so the held-out score stays honest: a refit that only
follows noise does not raise the held-out share.
"""

from __future__ import annotations

from simgen.gap.verdict import MAX_COMBO, Z_COMBO, combo_step

TIE_OF_REMAINING = 0.1  # held-out shares this close (of the remaining excess) tie (parsimonious)
JOINT_TOP = 2  # candidates of a greedy step that are refitted jointly with the effects chosen


def joint_refit(prob, members: list[tuple[str, dict]], cand: dict) -> dict:
    """One backfitting round of ``members`` (``[(name, params)]``, the effects chosen so far)
    and ``cand`` (a :meth:`~simgen.gap.diagnose.GapProblem.fit_effect` result fitted on top of
    them): each member refitted on top of the other members and the candidate, then the
    candidate on top of the refitted members. Returns a fit result like ``cand``'s (the camera
    with all of them, ``sim``, ``explained_test``) with ``members`` (the refitted params)."""
    from simgen.camera.effects import resolve

    def eff(name, params):
        return resolve(name, params)[0], params

    own = list(prob.camera.effects)  # the simulator's own effects stay under all of them
    fitted = list(members)
    cname, cparams = cand["effect"], cand["params"]
    for i, (name, _) in enumerate(fitted):
        base = own + [eff(n, p) for j, (n, p) in enumerate(fitted) if j != i] + \
            [eff(cname, cparams)]
        fitted[i] = (name, prob.fit_effect(name, base=base)["params"])
    r = prob.fit_effect(cname, base=own + [eff(n, p) for n, p in fitted])
    if r.get("sim") is None:
        r["sim"] = prob.simulate(r["camera"])
    prob.measure_floor(r["camera"], r["sim"])
    r["explained_test"] = prob.explained_share(r["sim"], "test")
    r["members"] = fitted
    r["joint"] = True
    return r


def parsimonious(prob, fits: list[dict], share_before: float) -> dict:
    """The fit of ``fits`` to take at a greedy step: of those as good as the best one, the one
    with the fewest free parameters (``n_params``), then the highest held-out share, among
    those that would join (``step``: :func:`~simgen.gap.verdict.combo_step`). As good:
    a held-out share within ``TIE_OF_REMAINING`` (10 %) of the excess remaining before the step
    (``1 - share_before``; a third of the joining threshold ``COMBO_REMAINING_SHARE``, so not a
    material difference), or a held-out residual not significantly worse (the paired tile test
    of :meth:`~simgen.gap.floor.NoiseFloor.improvement_test` from it to the best, ``z <
    Z_COMBO``). (Occam's razor: two halo-like effects that both close a remainder to the floor
    are not told apart by their held-out shares, 1.004 against 1.002 on a tunnel frame, and
    the one with more parameters, starburst for extra_glare, won such ties.)"""
    best = max(fits, key=lambda r: r["explained_test"])
    tol = TIE_OF_REMAINING * max(0.0, 1.0 - share_before)
    same = [r for r in fits if r is best or (r["step"]["accepted"] and (
        r["explained_test"] >= best["explained_test"] - tol
        or prob.improvement_test(r["sim"], best["sim"], "test")["z"] < Z_COMBO))]

    def n_params(r):
        return r["n_params"] if "n_params" in r else len(r.get("params") or {})

    return min(same, key=lambda r: (n_params(r), -r["explained_test"]))


def grow_combination(prob, ranked: list[dict], cameras: dict, sims: dict, g0: float,
                     combine: bool = True):
    """The combination (see the module docstring) from the ranked single fits (``cameras`` and
    ``sims`` by effect name); returns ``(combination, its simulation)``, ``(None, base)`` when
    nothing was ranked."""
    if not ranked:
        return None, prob.base_sim
    best = ranked[0]
    combo = {"effects": [best["effect"]], "params": [best["params"]],
             "explained_test": best["explained_test"], "gap_after": best["gap_after"]}
    combo_cam, combo_sim = cameras[best["effect"]], sims[best["effect"]]
    # every other candidate may join: a weak second effect explains ~0 alone (the first one's
    # gap masks it) and shows only on top of the first
    pool = [r["effect"] for r in ranked[1:]]
    while combine and len(combo["effects"]) < MAX_COMBO and pool and \
            prob.excess_test(combo_sim, "test")["significant"]:
        trials = prob._next_effect(pool, combo_cam.effects, every=True)
        members = list(zip(combo["effects"], combo["params"]))
        joint = prob._map_fits(lambda t, m=members: joint_refit(prob, m, t), trials[:JOINT_TOP])
        for r in trials + joint:
            r["step"] = combo_step(combo["explained_test"], r["explained_test"],
                                   prob.improvement_test(combo_sim, r["sim"], "test"))
        nxt = parsimonious(prob, trials + joint, combo["explained_test"])
        step = nxt["step"]
        tried = [{"effect": r["effect"], "joint": bool(r.get("joint")),
                  "explained_test": float(r["explained_test"])} for r in trials + joint]
        combo.setdefault("steps", []).append({"effect": nxt["effect"],
                                              "joint": bool(nxt.get("joint")), **step,
                                              "tried": tried})
        if not step["accepted"]:
            break
        if nxt.get("joint"):
            combo["params"] = [p for _, p in nxt["members"]]
        combo["effects"].append(nxt["effect"])
        combo["params"].append(nxt["params"])
        combo["explained_test"] = nxt["explained_test"]
        combo["gap_after"] = nxt["gap_after"]
        combo_cam, combo_sim = nxt["camera"], nxt["sim"]
        pool.remove(nxt["effect"])
    combo["shrink"] = 1.0 - combo["gap_after"] / g0 if g0 > 0 else 0.0
    return combo, combo_sim
