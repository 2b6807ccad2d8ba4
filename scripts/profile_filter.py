"""Profile of the safety step on the ``hcbf bench filter`` states (cProfile + perf_counter).

Usage: ``.venv/bin/python scripts/profile_filter.py [--samples N] [--top K] [case ...]``
(default cases: paper, paper_active, fr3_hand). Per case it prints

* a perf_counter breakdown (median / p99 per call, us): the whole step, and separately timed
  calls of its parts on the same states: kinematics (``model.compute``), joint box
  (``step.bounds``), barrier rows (``filter.cycle_rows``), the time inside ProxSuite
  (``FilterResult.qp_us``) and what is left of the filter call (``solve_us - qp_us``);
* the top of a cProfile run over the same states (sorted by own time), so the Python cost
  shows by function.

The parts are timed one call each on the same state; their sum differs from the step a little
(caches, timer overhead). cProfile inflates Python-heavy code: read its ranking, not its times.
"""

from __future__ import annotations

import argparse
import cProfile
import io
import pstats
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hcbf.bench.filter import build, select  # noqa: E402


def _summary(values) -> str:
    v = np.asarray(values, dtype=float)
    return f"median {np.median(v):7.1f}  p99 {np.percentile(v, 99):7.1f}"


def profile_case(case, samples: int, seed: int, top: int) -> str:
    step, states = build(case, samples, seed)
    out = io.StringIO()
    for q, qdot_perf, obstacles in states[:50]:  # warm-up (QP objects)
        step(q, qdot_perf, obstacles)
    parts: dict[str, list[float]] = {k: [] for k in ("step", "kinematics", "bounds", "rows", "proxsuite", "filter_rest")}
    stage_n: dict[str, int] = {}
    for q, qdot_perf, obstacles in states:
        t0 = time.perf_counter_ns()
        res = step(q, qdot_perf, obstacles)
        parts["step"].append((time.perf_counter_ns() - t0) / 1e3)
        stage_n[res.stage] = stage_n.get(res.stage, 0) + 1
        parts["proxsuite"].append(res.qp_us)
        parts["filter_rest"].append(res.solve_us - res.qp_us)
        t0 = time.perf_counter_ns()
        kin = step.model.compute(q)
        t1 = time.perf_counter_ns()
        step.bounds(kin.q)
        t2 = time.perf_counter_ns()
        step.filter.cycle_rows(kin.geometry, obstacles)
        t3 = time.perf_counter_ns()
        parts["kinematics"].append((t1 - t0) / 1e3)
        parts["bounds"].append((t2 - t1) / 1e3)
        parts["rows"].append((t3 - t2) / 1e3)
    print(f"== {case.label}  ({samples} states, stages {stage_n})", file=out)
    for name, values in parts.items():
        print(f"  {name:12s} {_summary(values)} us", file=out)
    prof = cProfile.Profile()
    prof.enable()
    for q, qdot_perf, obstacles in states:
        step(q, qdot_perf, obstacles)
    prof.disable()
    s = io.StringIO()
    pstats.Stats(prof, stream=s).strip_dirs().sort_stats("tottime").print_stats(top)
    text = s.getvalue()
    text = text[text.index("ncalls"):] if "ncalls" in text else text
    print("  cProfile (sorted by tottime; per-call times in s, inflated by the profiler):", file=out)
    for line in text.rstrip().splitlines():
        print("    " + line, file=out)
    return out.getvalue()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", default=["paper", "paper_active", "fr3_hand"])
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    for case in select(args.cases):
        print(profile_case(case, args.samples, args.seed, args.top))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
