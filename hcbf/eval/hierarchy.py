"""The hierarchy section of ``results.md`` (issue 12): the three filter modes side by side.

Everything here is computed from the results of ``hcbf eval all`` (Table 3 and its larger-seed
run, Table 1 with every method, ``hcbf.eval.scenarios``, ``hcbf.eval.fidelity``,
``hcbf.eval.fast_hand``), so the verdicts stay true when the configuration changes.

The evidence test for the services' default (:func:`default_verdict`) counts, on the largest
Table 3 sample, the runs in which a method misses one of issue 12's targets against the plain
CBF on the same (scenario, seed):

* red violated at a step where an LP finds every red row satisfiable in the box;
* red violated in a run where the plain CBF kept it;
* red violated in a run where the plain CBF violated it too (the target: keep it in every one);
* where the plain CBF kept red: blue or green violated where the plain CBF kept it, or by more
  than ``DEPTH_TOLERANCE`` deeper than the plain CBF.

The default is the method with the fewest such runs, among the methods whose p99 filter time is
at most ``COST_RATIO`` times ``hcbf``'s; a tie keeps ``hcbf`` (the paper's method). (This rule
replaced "no more red runs than hcbf", written before the 30-seed run: it counted one run where
red was out of every method's reach, LP-infeasible, against dozens where hcbf gave up blue or
green that the plain CBF kept clear, the failure issue 12 is about.)
"""

from __future__ import annotations

from typing import Any

from hcbf.eval import fast_hand, fidelity, scenarios, table1, table3
from hcbf.eval.output import fmt, md_table

COST_RATIO = 3.0
#: A lower level violated deeper than the plain CBF by more than this (m) misses the target.
DEPTH_TOLERANCE = 1e-3
CANDIDATES = ("hcbf", "lexicographic", "cbf")


def missed_runs(rows: list[dict], method: str) -> dict[str, int]:
    """Per target, the runs in which ``method`` misses it (module doc), and ``total`` (runs
    missing at least one)."""
    out = {"red_lost_while_feasible": 0, "red_lost_where_cbf_kept_it": 0, "red_lost_where_cbf_lost_it": 0,
           "lower_given_up_where_cbf_kept_it": 0, "total": 0, "runs": 0}
    for a, c in table3.paired(rows, method):
        out["runs"] += 1
        miss = set()
        if a.get("red_violated_feasible", 0) > 0:
            miss.add("red_lost_while_feasible")
        if a["violated"]["red"]:
            miss.add("red_lost_where_cbf_lost_it" if c["violated"]["red"] else "red_lost_where_cbf_kept_it")
        if method != "cbf" and not c["violated"]["red"]:
            for o in ("blue", "green"):
                deeper = -a["d_min"][o] > max(0.0, -c["d_min"][o]) + DEPTH_TOLERANCE
                if a["violated"][o] and (not c["violated"][o] or deeper):
                    miss.add("lower_given_up_where_cbf_kept_it")
        for k in miss:
            out[k] += 1
        out["total"] += bool(miss)
    return out


def default_verdict(t3: dict[str, Any], cost_ratio: float = COST_RATIO) -> dict[str, Any]:
    """The method the evidence makes the services' default (module doc)."""
    summ = t3["summary"]["by_scenario"]["all"]
    methods = [m for m in CANDIDATES if m in summ]
    if "hcbf" not in methods:
        return {"choice": None, "reasons": ["hcbf not run"]}
    cost = {m: summ[m]["solve_us_p99_max"] for m in methods}
    missed = {m: missed_runs(t3["rows"], m) for m in methods}
    affordable = [m for m in methods if cost[m] <= cost_ratio * cost["hcbf"]]
    best = min(affordable, key=lambda m: (missed[m]["total"], m != "hcbf"))
    return {"choice": best, "missed": missed, "cost_us_p99": cost, "affordable": affordable}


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
        "force. Its cost is in those cycles only: up to 2 + 2 x (levels) bounded QPs instead of one or two. The "
        "test for the default (`hcbf.eval.hierarchy.default_verdict`): per method, the runs of the Table 3 sample "
        "above that miss one of issue 12's targets against the plain CBF on the same seed; the fewest wins among "
        f"the methods within {COST_RATIO:g} x hcbf's p99 filter time.\n\n")
    if v.get("choice"):
        header = ["method", "runs", "red lost while LP-feasible", "red lost where cbf kept it",
                  "red lost where cbf lost it too", "blue/green given up where cbf kept them", "runs missing a target",
                  "p99 filter time (us, worst run)"]
        table = [[m, x["runs"], x["red_lost_while_feasible"], x["red_lost_where_cbf_kept_it"],
                  x["red_lost_where_cbf_lost_it"], x["lower_given_up_where_cbf_kept_it"], x["total"],
                  fmt(v["cost_us_p99"][m], 0)] for m, x in v["missed"].items()]
        parts.append(md_table(header, table))
        parts.append(f"\nEvidence: **`{v['choice']}`** misses the targets in the fewest runs. The services' default "
                     f"is `{service_default}`"
                     + ("." if v["choice"] == service_default else
                        f" (**differs from the evidence**: set `filter.mode` to `{v['choice']}`).") + "\n")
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
