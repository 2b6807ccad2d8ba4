"""``HierarchicalCBFFilter.warm_up``: after it, no cycle pays a first-use cost.

A kernel's first call with new argument types loads (or compiles) it, and a QP shape's first
solve creates its ProxSuite object: milliseconds, measured, the first time a cycle reaches a
staged or fallback stage. After ``warm_up`` cycles through every stage add neither a kernel
signature (the filter's own kernels; the rows and braking kernels see the caller's arrays and
are warmed by the service's own first cycles) nor a QP object of the warmed shapes.
"""

from __future__ import annotations

import numpy as np

from services.safety import kernels
from services.safety.config import FilterSection
from services.safety.filter import HierarchicalCBFFilter
from services.safety.step import SafetyStep
from shared.robot.model import RobotModel

#: The filter's internal kernels (their argument types do not depend on the caller's arrays; the
#: ones they call, e.g. ``polish``, are compiled inside them).
INTERNAL = ("answer_qp", "check_answer", "farkas", "working_set", "pair_out_of_reach",
            "polished_iterate", "stage_layout", "stage_lower_bound", "level_violation", "violations", "most_imminent",
            "vectors_ok", "geometry_finite", "fast_check", "lexicographic", "stage_lp")


def _signatures() -> dict[str, set[str]]:
    return {name: set(map(str, getattr(kernels, name).signatures)) for name in INTERNAL}


def test_after_warm_up_no_cycle_adds_a_kernel_signature_or_a_qp_object():
    if not kernels.ENABLED:
        return  # the NumPy reference: nothing to load
    from hcbf.bench.filter import _random_state

    model = RobotModel()
    step = SafetyStep(model, FilterSection().to_filter_config())
    step.filter.warm_up()
    before, objects = _signatures(), dict(step.filter._qps)
    assert all(before.values()), before  # every internal kernel was reached
    assert len(objects) == 5 * 5  # 0-4 relaxation groups x buckets 4 ... 64
    rng = np.random.default_rng(11)
    stages = set()
    for _ in range(400):
        q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
        res = step(q, qdot_perf, obstacles, kin=kin)
        stages.add(res.stage)
    assert {"fast", "primary", "lexicographic", "last_resort"} <= stages, stages
    assert _signatures() == before
    # Every bench case (its geometry, up to 420 rows, every mode): still none.
    from hcbf.bench.filter import all_cases, build

    for case in all_cases():
        other, states = build(case, 60, 5)
        for q, qdot_perf, obs in states:
            other(q, qdot_perf, obs)
    assert _signatures() == before
    assert all(step.filter._qps[key] is qp for key, qp in objects.items())
    assert set(step.filter._qps) == set(objects)  # 3 obstacles x 6 spheres: within the warmed shapes


def test_warm_up_changes_no_answer():
    from hcbf.bench.filter import _random_state

    model = RobotModel()
    cfg = FilterSection().to_filter_config()
    warm, cold = SafetyStep(model, cfg), SafetyStep(model, cfg)
    warm.filter.warm_up()
    rng = np.random.default_rng(12)
    for _ in range(100):
        q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
        a, b = warm(q, qdot_perf, obstacles, kin=kin), cold(q, qdot_perf, obstacles, kin=kin)
        assert (a.stage, a.status, a.attempts) == (b.stage, b.status, b.attempts)
        np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-9)
