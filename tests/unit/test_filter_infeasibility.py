"""The filter's cheap infeasibility proofs (row reach, Farkas certificate of a probe solve).

Both only ever end a stage that could not have succeeded: the outcome (stage, status,
attempts) equals the one of the full iteration-capped solves, and a feasible system is never
certified infeasible."""

from __future__ import annotations

import numpy as np
import pytest

from services.safety.barrier import BarrierRows, SphereObstacles
from services.safety.filter import FilterConfig, HierarchicalCBFFilter, _Problem


def _rows(C: np.ndarray, lower: np.ndarray) -> BarrierRows:
    k = C.shape[0]
    return BarrierRows(C, lower, np.zeros((k, 1)), np.zeros((k, 1)), np.zeros((k, 1, 3)), np.arange(k))


@pytest.mark.parametrize("use_kernels", [True, False])
def test_certificate_proves_a_pair_of_rows_infeasible(use_kernels):
    filt = HierarchicalCBFFilter(3)
    filt.use_kernels = use_kernels
    # x >= 0.5 and -x >= 0.5: each row alone is feasible in the box [-1, 1]^3, together not.
    rows = _rows(np.array([[1.0, 0, 0], [-1.0, 0, 0]]), np.array([0.5, 0.5]))
    strict = _Problem("primary", np.full(2, -1), np.zeros(0), np.zeros(0))
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    idx = np.arange(2)
    z = np.array([-1.0, -1.0, 0, 0, 0])  # multipliers of the lower bounds (ProxSuite: negative)
    assert filt._certified_infeasible(z, strict, rows, idx, lo, hi)
    assert not filt._certified_infeasible(-z, strict, rows, idx, lo, hi)  # wrong sign: no proof
    # the same rows relaxed (one delta) are feasible: never certified
    relaxed = _Problem("primary", np.zeros(2, dtype=int), np.array([500.0]), np.array([np.inf]))
    assert not filt._certified_infeasible(z, relaxed, rows, idx, lo, hi)
    # within the check tolerance of feasible: no proof either (the stage's test would accept)
    near = _rows(rows.C, np.array([0.5, -0.5 + 0.5 * filt.config.check_tolerance]))
    assert not filt._certified_infeasible(z, strict, near, idx, lo, hi)


@pytest.mark.parametrize("use_kernels", [True, False])
def test_certificate_never_claims_a_feasible_system(use_kernels):
    filt = HierarchicalCBFFilter(7)
    filt.use_kernels = use_kernels
    rng = np.random.default_rng(3)
    for _ in range(300):
        k = int(rng.integers(1, 12))
        C = rng.normal(size=(k, 7))
        lo, hi = -rng.uniform(0.1, 2, 7), rng.uniform(0.1, 2, 7)
        x0 = rng.uniform(lo, hi)
        lower = C @ x0 - rng.uniform(0, 0.1, k) * rng.integers(0, 2, k)  # x0 feasible (some rows tight)
        rows = _rows(C, lower)
        problem = _Problem("primary", np.full(k, -1), np.zeros(0), np.zeros(0))
        z = -np.abs(rng.normal(size=k + 7)) * rng.choice([1e-3, 1.0, 1e9], k + 7)
        assert not filt._certified_infeasible(z, problem, rows, np.arange(k), lo, hi)


def _point_robot_cases(seed: int, count: int):
    rng = np.random.default_rng(seed)
    P, J, R = np.zeros((1, 3)), np.eye(3)[None], np.array([0.05])
    for _ in range(count):
        k = int(rng.integers(2, 5))
        d = rng.normal(size=(k, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        # close, some inside the margin, rushing at the robot: many cycles infeasible
        pos = d * rng.uniform(0.05, 0.3, (k, 1))
        vel = -d * rng.uniform(0.0, 1.5, (k, 1))
        obs = SphereObstacles(pos, vel, rng.uniform(0.02, 0.1, k), rng.integers(0, 3, k))
        box = rng.uniform(0.2, 1.0)
        yield rng.normal(scale=0.5, size=3), P, J, R, obs, np.full(3, -box), np.full(3, box)


def test_probe_gives_the_outcome_of_the_full_cap():
    # ProxSuite's probe: without the dual active-set method, which answers these QPs first.
    probed = HierarchicalCBFFilter(3, FilterConfig(acceleration_aware={}, dual_active_set=False))
    full = HierarchicalCBFFilter(3, FilterConfig(acceleration_aware={}, probe_iter=25, dual_active_set=False))
    fewer = 0
    stages = set()
    for args in _point_robot_cases(5, 300):
        a, b = probed.solve(*args), full.solve(*args)
        assert (a.stage, a.status, a.attempts) == (b.stage, b.status, b.attempts)
        np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-5)
        assert np.all(a.qdot >= args[5]) and np.all(a.qdot <= args[6]) and np.isfinite(a.qdot).all()
        fewer += a.iterations < b.iterations
        stages.add(a.stage)
    assert {"primary", "last_resort"} <= stages
    assert fewer > 0  # some failing stage ended before the full cap


@pytest.mark.parametrize("mode", ["hcbf", "lexicographic"])
def test_numpy_reference_gives_the_kernels_results(mode):
    fast = HierarchicalCBFFilter(3, FilterConfig(mode=mode, acceleration_aware={}))
    ref = HierarchicalCBFFilter(3, FilterConfig(mode=mode, acceleration_aware={}))
    ref.use_kernels = False
    for args in _point_robot_cases(6, 200):
        a, b = fast.solve(*args), ref.solve(*args)
        assert (a.stage, a.status, a.attempts) == (b.stage, b.status, b.attempts)
        np.testing.assert_allclose(a.qdot, b.qdot, atol=1e-9)


def test_compiled_certificate_equals_the_reference():
    # Strict rows only, and (with the groups' scales c) strict and capped relaxed rows together:
    # the kernel and the NumPy reference agree, and the relaxed rows' caps can prove more.
    fast, ref = HierarchicalCBFFilter(4), HierarchicalCBFFilter(4)
    ref.use_kernels = False
    rng = np.random.default_rng(8)
    seen, seen_relaxed = set(), set()
    more = 0
    for _ in range(800):
        k = int(rng.integers(1, 8))
        rows = _rows(rng.normal(size=(k, 4)), rng.normal(scale=2.0, size=k))
        groups = rng.integers(-1, 2, k)
        caps = np.where(rng.random(2) < 0.7, rng.uniform(0.0, 0.5, 2), np.inf)
        problem = _Problem("primary", groups, np.array([500.0, 250.0]), caps)
        c = np.sqrt(200.0 / problem.group_weight)
        z = rng.normal(size=k + 6)
        lo, hi = -rng.uniform(0.1, 1, 4), rng.uniform(0.1, 1, 4)
        idx = np.arange(k)
        got = fast._certified_infeasible(z, problem, rows, idx, lo, hi)
        assert got == ref._certified_infeasible(z, problem, rows, idx, lo, hi)
        seen.add(got)
        wide = np.concatenate([c, np.zeros(4)])  # the kernel path's scales: ws.c, nv entries
        got_relaxed = fast._certified_infeasible(z, problem, rows, idx, lo, hi, wide)
        assert got_relaxed == ref._certified_infeasible(z, problem, rows, idx, lo, hi, c)
        seen_relaxed.add(got_relaxed)
        more += got_relaxed and not got
    assert seen == {True, False} and seen_relaxed == {True, False}
    assert more > 0
