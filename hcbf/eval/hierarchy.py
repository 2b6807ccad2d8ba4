"""The hierarchy section of ``results.md`` (issue 12): the three filter modes side by side.

Everything here is computed from the results of ``hcbf eval all`` (Table 3 and its larger-seed
run, Table 1 with every method, ``hcbf.eval.scenarios``, ``hcbf.eval.fidelity``,
``hcbf.eval.fast_hand``), so the verdicts stay true when the configuration changes. The
evidence test for the services' default (:func:`default_verdict`) is written down here too:
a mode is preferred over ``hcbf`` when, on the largest Table 3 sample, it (1) never violates red
at a step where an LP finds red feasible, (2) violates red in no more runs than ``hcbf``,
(3) in the runs where the plain CBF kept red violates blue and green in no more runs than the
plain CBF, and (4) costs at most ``cost_ratio`` times ``hcbf``'s p99 filter time.
"""

from __future__ import annotations

from typing import Any

from hcbf.eval import fast_hand, fidelity, scenarios, table1, table3
from hcbf.eval.output import fmt, md_table

COST_RATIO = 3.0


def default_verdict(t3: dict[str, Any], candidate: str = "lexicographic", cost_ratio: float = COST_RATIO) -> dict[str, Any]:
    """Does the evidence make ``candidate`` the better default than ``hcbf``? (module doc)"""
    tg = table3.targets(t3["rows"])
    summ = t3["summary"]["by_scenario"]["all"]
    if candidate not in tg or "hcbf" not in tg:
        return {"holds": False, "reasons": [f"{candidate} or hcbf not run"]}
    c, h = tg[candidate], tg["hcbf"]
    lw = c["lower_where_cbf_kept_red"]
    cost_c = summ[candidate]["solve_us_p99_max"]
    cost_h = summ["hcbf"]["solve_us_p99_max"]
    checks = {
        "red never violated while LP-feasible": c["red_violated_feasible_steps"] == 0,
        "red violated in no more runs than hcbf": c["red_violated_runs"] <= h["red_violated_runs"],
        "blue/green no more often than cbf where cbf kept red": all(
            lw[o]["method_runs"] <= lw[o]["cbf_runs"] for o in ("blue", "green")),
        f"p99 filter time <= {cost_ratio:g} x hcbf's": cost_c <= cost_ratio * cost_h,
    }
    return {"holds": all(checks.values()), "checks": checks, "cost_us_p99": {candidate: cost_c, "hcbf": cost_h},
            "targets": {candidate: c, "hcbf": h}}


def markdown(results: dict[str, Any], service_default: str) -> str:
    t3 = results.get("table3_stats") or results["table3"]
    n = t3["summary"]["n_seeds"]
    parts = ["\n## Hierarchy: plain CBF, weighted (paper) and lexicographic\n\n",
             "`hcbf` is the paper's Eq. 15 (one weighted QP: relaxing a level is traded against tracking); "
             "`lexicographic` solves the levels in order (level 0 strict, then the smallest violation of each "
             "level given the ones above, then tracking; `services/safety/filter.py`); `cbf` is Eq. 14 with its "
             "priority-blind best-effort fallback. " + _barrier_sentence(t3) + "\n\n"]
    summ = t3["summary"]["by_scenario"]["all"]
    header = ["method", "runs", "red / blue / green violated runs", "RMSE mean", "filter median (us, mean of runs)",
              "filter p99 (us, worst run)", "steps per stage"]
    table = []
    for m in table3.methods_of(t3):
        s = summ.get(m)
        if s:
            table.append([m, s["n"], " / ".join(str(s["violation"][o]["count"]) for o in table3.OBSTACLES),
                          fmt(s["rmse"]["mean"], 4), fmt(s["solve_us_median_mean"], 0), fmt(s["solve_us_p99_max"], 0),
                          ", ".join(f"{k} {v}" for k, v in s["stage_steps"].items())])
    parts.append(f"### Table 3, {n} seeds per scenario\n\n" + md_table(header, table))
    parts.append(table3.targets_markdown(t3, f"Issue 12 targets on Table 3 ({n} seeds)"))
    v = default_verdict(t3)
    parts.append("\n### The services' default mode\n\n")
    parts.append(
        "By construction (and checked by `tests/unit/test_filter_lexicographic.py` against LPs), `lexicographic` "
        "returns the plain CBF's answer whenever Eq. 14 is feasible, so it never trades a body part for tracking; "
        "where Eq. 14 is infeasible it keeps level 0, then gives up each lower level only by what the levels above "
        "force. Its cost is in those cycles only: up to 2 + 2 x (levels) bounded QPs instead of one or two. The test "
        "for making it the default (`hcbf.eval.hierarchy.default_verdict`, on the Table 3 runs above):\n\n")
    if "checks" in v:
        parts.append("".join(f"- {k}: {'yes' if ok else 'no'}\n" for k, ok in v["checks"].items()))
        parts.append(f"\nEvidence for `lexicographic` as the default: **{'yes' if v['holds'] else 'no'}** "
                     f"(p99 filter time {v['cost_us_p99']['lexicographic']:.0f} us vs hcbf "
                     f"{v['cost_us_p99']['hcbf']:.0f} us in these runs). The services' default is `{service_default}`.\n")
    if "table1" in results and results["table1"].get("by_method"):
        parts.append(table1.methods_markdown(results["table1"]))
        parts.append("\nTable 1's person is simulated (`hcbf/eval/human.py`, calibrated once); the head/hand "
                     "ordering is partly built into how the person moves (hands reach, heads lean), so these rows "
                     "compare the methods on one designed behaviour, not on people.\n")
    if "scenarios" in results:
        parts.append(_demote(scenarios.markdown(results["scenarios"])))
    if "fidelity" in results:
        parts.append(_demote(fidelity.markdown(results["fidelity"])))
    if "fast_hand" in results:
        parts.append(_demote(fast_hand.markdown(results["fast_hand"])))
    return "".join(parts)


def _barrier_sentence(t3: dict[str, Any]) -> str:
    aware = (t3["summary"]["config"].get("safety") or {}).get("acceleration_aware")
    levels = sorted(int(k) for k, v in (aware or {}).items() if v)
    if not levels:
        return ("The velocity-level barrier of the paper (the acceleration-aware one is a fidelity variant "
                "below, `accel_aware`).")
    return f"All use the acceleration-aware barrier on level(s) {levels}."


def _demote(md: str) -> str:
    return "\n".join(("#" + line) if line.startswith("#") else line for line in md.splitlines()) + "\n"
