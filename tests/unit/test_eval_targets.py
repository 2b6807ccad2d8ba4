"""Issue 12's targets on Table 3 at the paper's size (10 seeds per scenario; CI runs it, the
100-seed run is the documented command ``hcbf eval table3 --seeds 100``).

For the lexicographic mode against the plain CBF on the same runs (``hcbf.eval.table3.targets``):
red is never violated at a step where an LP finds every red row satisfiable in the box; red is
kept in every run where the plain CBF violated it; in the runs where the plain CBF kept red, blue
and green are violated in no more runs than with the plain CBF.
"""

from __future__ import annotations

import pytest

from hcbf.eval import table3
from hcbf.eval.config import load_config


@pytest.mark.slow
@pytest.mark.timeout(3600)  # a guard against hangs (90 runs of 20 s), not a timing assertion
def test_lexicographic_meets_the_issue_targets_on_table3_10_seeds():
    cfg = load_config(overrides={"table3": {"seeds": 10, "methods": ["cbf", "lexicographic"]}})
    result = table3.run(cfg, jobs=2)
    t = table3.targets(result["rows"])["lexicographic"]
    assert t["n"] == 30
    assert t["red_violated_feasible_steps"] == 0, t
    assert t["red_kept_where_cbf_violated"] == t["cbf_red_violated_runs"], t
    for o in ("blue", "green"):
        lw = t["lower_where_cbf_kept_red"][o]
        assert lw["method_runs"] <= lw["cbf_runs"], (o, lw)


def _row(scenario, seed, method, red=False, blue=False, green=False, feasible=0, depth=None):
    depth = depth or {}
    return {"scenario": scenario, "seed": seed, "method": method, "red_violated_feasible": feasible,
            "violated": {"red": red, "blue": blue, "green": green},
            "d_min": {o: depth.get(o, -0.01 if v else 0.01) for o, v in (("red", red), ("blue", blue), ("green", green))}}


def test_default_verdict_counts_runs_that_miss_a_target_and_prefers_the_fewest():
    from hcbf.eval.hierarchy import default_verdict, missed_runs

    rows = [
        # seed 0: cbf loses red; hcbf keeps it; lexicographic loses it too (out of reach)
        _row("easy", 0, "cbf", red=True), _row("easy", 0, "hcbf"), _row("easy", 0, "lexicographic", red=True),
        # seeds 1, 2: cbf keeps everything; hcbf gives up blue, then green deeper than cbf's
        _row("easy", 1, "cbf"), _row("easy", 1, "hcbf", blue=True), _row("easy", 1, "lexicographic"),
        _row("easy", 2, "cbf", green=True, depth={"green": -0.002}), _row("easy", 2, "hcbf", green=True,
                                                                           depth={"green": -0.05}),
        _row("easy", 2, "lexicographic", green=True, depth={"green": -0.0025}),  # within the tolerance
        # seed 3: red lost while feasible by lexicographic (a filter bug would look like this)
        _row("easy", 3, "cbf"), _row("easy", 3, "hcbf"), _row("easy", 3, "lexicographic", red=True, feasible=4),
    ]
    lex = missed_runs(rows, "lexicographic")
    assert lex == {"red_lost_while_feasible": 1, "red_lost_where_cbf_kept_it": 1, "red_lost_where_cbf_lost_it": 1,
                   "lower_given_up_where_cbf_kept_it": 0, "total": 2, "runs": 4}
    hc = missed_runs(rows, "hcbf")
    assert hc["lower_given_up_where_cbf_kept_it"] == 2 and hc["total"] == 2
    assert missed_runs(rows, "cbf")["total"] == 1  # its own red loss, never its lower levels

    def t3(cost):
        return {"rows": rows, "summary": {"by_scenario": {"all": {m: {"solve_us_p99_max": c} for m, c in cost.items()}}}}

    # cbf misses fewest here; a tie between hcbf and lexicographic would keep hcbf
    assert default_verdict(t3({"hcbf": 100.0, "lexicographic": 200.0, "cbf": 100.0}))["choice"] == "cbf"
    v = default_verdict(t3({"hcbf": 100.0, "lexicographic": 200.0}))
    assert v["choice"] == "hcbf" and v["missed"]["lexicographic"]["total"] == v["missed"]["hcbf"]["total"]
    # too expensive: not a candidate however few runs it misses
    rows[:] = [r for r in rows if r["seed"] != 3]
    assert default_verdict(t3({"hcbf": 100.0, "lexicographic": 200.0}))["choice"] == "lexicographic"
    assert default_verdict(t3({"hcbf": 100.0, "lexicographic": 301.0}))["choice"] == "hcbf"
