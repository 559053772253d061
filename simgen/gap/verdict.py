"""The verdict of a gap diagnosis, by a stated rule.

Given :meth:`simgen.gap.diagnose.GapProblem.diagnose`'s report (held-out scores of every
candidate, the greedy combination, the excess tests and the structure of what remains):

1. ``no gap`` -- the excess of the squared gap over the measured noise floor is not significant:
   one-sided ``z < Z_NO_GAP`` (3) over the interleaved tiles, or below ``NO_GAP_MARGIN`` (5 %) of
   the floor's square (:meth:`~simgen.gap.diagnose.GapProblem.excess_test`);
2. ``explained by X`` (``X`` one effect or a combination ``A + B``) -- the held-out explained
   share of the best combination is at least ``EXPLAINED_SHARE`` (80 %) and, for one effect, it
   exceeds the runner-up's by at least ``RUNNER_UP_MARGIN`` (0.15);
3. ``partly explained by X`` -- a held-out share of at least ``PARTLY_SHARE`` (30 %), or 80 %
   without the margin over the runner-up (then ``ambiguous_with`` names it); the remaining share
   and where it lies are given;
4. ``unexplained`` -- otherwise: where the excess lies (the most concentrated breakdown bins)
   and what kind of structure it has (radial, azimuthal, row, column, channel, signal level,
   signal-dependent variance; :meth:`~simgen.gap.diagnose.GapProblem.structure`).

The combination (:func:`simgen.gap.combo.grow_combination`) grows greedily, at most
``MAX_COMBO`` (3) effects. Each step fits every remaining candidate on top of the effects chosen
so far (on the fit tiles), refits the best of them jointly with those
(:func:`simgen.gap.combo.joint_refit`) and takes the one with the highest held-out share
(ties within the noise: the fewest parameters, :func:`simgen.gap.combo.parsimonious`). It
joins (:func:`combo_step`) only if all three hold:

* the excess left by the effects chosen so far is still significant on the held-out tiles (the
  ``no gap`` test above, on the held-out tiles only);
* it removes at least ``COMBO_REMAINING_SHARE`` (30 %) of the held-out excess *still
  remaining*, ``(s_new - s_old) / (1 - s_old)``, where ``s`` is the held-out explained share. The
  threshold is on the rest, not on the total: a second effect under a first that explains 95 %
  can add at most 5 % of the total, so a rule on the total (the earlier ``COMBO_GAIN`` of 0.1)
  never let it in;
* the drop of the held-out squared residual is significant: paired over the held-out tiles,
  ``z >= Z_COMBO`` (3) (:meth:`~simgen.gap.diagnose.GapProblem.improvement_test`).

A further effect that only fits noise does not remove 30 % of a significant remainder on
pixels it was not fitted on, and where nothing significant remains nothing is added.
"""

from __future__ import annotations

# verdict rule (stated; see the module docstring)
Z_NO_GAP = 3.0  # one-sided z of the excess over the measured floor, over independent tiles
NO_GAP_MARGIN = 0.05  # ... or an excess below 5 % of the floor's square (gap < 1.025 x floor)
EXPLAINED_SHARE = 0.8  # held-out share of the excess for "explained by"
RUNNER_UP_MARGIN = 0.15  # ... and at least this much more than the runner-up's
PARTLY_SHARE = 0.3  # held-out share for "partly explained by"
COMBO_REMAINING_SHARE = 0.3  # a further effect must remove this share of what remains ...
Z_COMBO = 3.0  # ... with a held-out drop of the squared residual significant at this z
MAX_COMBO = 3


def combo_step(share_before: float, share_after: float, improvement: dict) -> dict:
    """Does a further effect join the combination (the rule in the module docstring)? The
    caller has checked that the remainder is significant. ``improvement``: the paired tile test
    of :meth:`~simgen.gap.diagnose.GapProblem.improvement_test`."""
    rest = 1.0 - share_before
    of_rest = (share_after - share_before) / rest if rest > 0 else 0.0
    ok = of_rest >= COMBO_REMAINING_SHARE and improvement["z"] >= Z_COMBO
    return {"explained_test": float(share_after), "share_of_remaining": float(of_rest),
            "z": float(improvement["z"]), "accepted": bool(ok)}


def _where(where: dict | None) -> dict | None:
    if not where:
        return None
    s = where.get("summary")
    bins = []
    for key in ("distance_from_sources", "signal_level", "region"):
        for b in where.get(key) or []:
            if b["share_of_gap"] >= 0.1 and b["concentration"] >= 1.5:
                bins.append({"breakdown": key, "bin": b["bin"],
                             "share_of_gap": b["share_of_gap"],
                             "concentration": b["concentration"]})
    bins.sort(key=lambda b: -b["concentration"])
    return {"summary": s, "bins": bins[:5]}


def verdict(rep: dict) -> dict:
    rule = {"z_no_gap": Z_NO_GAP, "no_gap_margin": NO_GAP_MARGIN,
            "explained_share": EXPLAINED_SHARE, "runner_up_margin": RUNNER_UP_MARGIN,
            "partly_share": PARTLY_SHARE, "scored_on": "held-out tiles",
            "combo_remaining_share": COMBO_REMAINING_SHARE, "z_combo": Z_COMBO}
    t = rep["excess_test"]
    if not t["significant"]:
        return {"kind": "no gap", "text": f"no gap: excess over the noise floor z = {t['z']:.1f}"
                f" over {t['tiles']} tiles, {100 * t['excess_rel']:.1f} % of the floor^2",
                "effects": [], "explained_test": 0.0, "remaining": 0.0, "rule": rule}
    combo = rep.get("combination")
    cands = rep.get("candidates") or []
    structure = rep.get("structure") or {}
    where = _where(rep.get("where_remaining") or rep.get("where_before"))
    share = combo["explained_test"] if combo else 0.0
    runner = cands[1] if len(cands) > 1 else None
    margin = share - (runner["explained_test"] if runner else 0.0)
    out = {"effects": list(combo["effects"]) if combo else [], "explained_test": float(share),
           "remaining": float(max(0.0, 1.0 - share)), "rule": rule,
           "runner_up": runner["effect"] if runner else None,
           "runner_up_explained_test": runner["explained_test"] if runner else None}
    name = " + ".join(out["effects"])
    single = combo is not None and len(combo["effects"]) == 1
    if combo and share >= EXPLAINED_SHARE and (not single or margin >= RUNNER_UP_MARGIN):
        out.update(kind="explained", text=f"explained by {name}: {100 * share:.0f} % of the "
                   "excess on held-out pixels")
        return out
    if combo and share >= PARTLY_SHARE:
        out.update(kind="partly explained", where=where,
                   structure=structure.get("kinds", []),
                   text=f"partly explained by {name}: {100 * share:.0f} % of the excess on "
                   f"held-out pixels, {100 * out['remaining']:.0f} % remains")
        if share >= EXPLAINED_SHARE and single:
            out["ambiguous_with"] = out["runner_up"]
            out["text"] += f" (the runner-up {out['runner_up']} explains nearly as much)"
        if where and where.get("bins"):
            b = where["bins"][0]
            out["text"] += f", most in {b['breakdown']} / {b['bin']}"
        return out
    kinds = structure.get("kinds", [])
    out.update(kind="unexplained", where=where, structure=kinds, effects=[],
               best_partial=name or None,
               text="unexplained" + (f": {', '.join(kinds)} structure" if kinds else "")
               + (f", most in {where['bins'][0]['breakdown']} / {where['bins'][0]['bin']}"
                  if where and where.get("bins") else ""))
    return out


def verdict_text(v: dict) -> str:
    return v.get("text", v.get("kind", ""))
