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
