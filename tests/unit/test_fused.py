"""The fused first pass (services.safety.fused) answers exactly as the step's separate calls."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from hcbf.bench.filter import build, select
from services.safety import fused as fused_module
from services.safety import kernels
from services.safety.barrier import FilterInputError, SphereObstacles
from services.safety.environment import Environment
from services.safety.step import SafetyStep
from shared.robot.geometry import load_collision_model
from shared.robot.model import RobotModel

needs_kernels = pytest.mark.skipif(not kernels.ENABLED, reason="numba kernels disabled (HCBF_KERNELS=0 or no numba)")

TOOL = [{"type": "box", "name": "part", "center": [0, 0, 0.2], "half_extents": [0.03, 0.05, 0.04],
         "axes": [[1, 0, 0], [0, 0.6, 0.8], [0, -0.8, 0.6]]}]


def _same(a, b) -> bool:
    return (np.array_equal(a.qdot, b.qdot) and a.stage == b.stage and a.status == b.status
            and np.array_equal(a.h, b.h) and a.deltas == b.deltas and list(a.deltas) == list(b.deltas)
            and a.attempts == b.attempts and (a.qps, a.guessed, a.dual) == (b.qps, b.guessed, b.dual)
            and a.iterations == b.iterations and a.imminent == b.imminent
            and a.unactuated_violations == b.unactuated_violations)


def _both(step: SafetyStep, *args, **kwargs):
    fused = step.fused
    assert fused is not None
    try:
        a = step(*args, **kwargs)
        step.fused = None
        b = step(*args, **kwargs)
    finally:
        step.fused = fused
    return a, b


@needs_kernels
@pytest.mark.parametrize("label", ["paper", "paper_active", "fr3_hand", "large", "paper_active:hcbf"])
def test_fused_equals_the_separate_calls_on_bench_states(label: str) -> None:
    """Every bench state, with and without ``dq`` and the acceleration window: the same result
    bit for bit (command, stage, status, h, every level's relaxation, QP counts)."""
    (case,) = select([label])
    step, states = build(case, 120, 3)
    rng = np.random.default_rng(4)
    stages = set()
    for i, (q, qdot_perf, obstacles) in enumerate(states):
        dq = rng.normal(scale=0.3, size=q.shape) if i % 3 else None
        dt = 0.004 if i % 3 == 2 else None
        a, b = _both(step, q, qdot_perf, obstacles, dq=dq, dt=dt)
        assert _same(a, b), (i, a.stage, b.stage)
        stages.add(a.stage)
    assert "fast" in stages or case.force_active
    assert stages - {"fast"}  # the stages after the first pass as well


@needs_kernels
def test_fused_equals_the_separate_calls_with_boxes_and_unactuated_rows() -> None:
    """A box tool (witness points off the reference point, a part inside the box) and parts on
    the base link's primitives (rows no joint changes): the same result."""
    model = RobotModel(geometry=load_collision_model("fr3_flange", TOOL))
    step = SafetyStep(model)
    assert step.fused is not None
    rng = np.random.default_rng(5)
    inside = 0
    for i in range(150):
        q = model.random_configuration(rng, margin=0.1)
        kin = model.compute(q)
        g = kin.geometry
        k = int(rng.integers(1, 5))
        anchors = g.a[rng.integers(0, len(g), size=k)]
        positions = anchors + rng.normal(scale=0.08 if i % 2 else 0.02, size=(k, 3))
        obstacles = SphereObstacles(positions, rng.normal(scale=0.4, size=(k, 3)), rng.uniform(0.0, 0.08, k),
                                    rng.integers(0, 3, size=k))
        a, b = _both(step, q, rng.normal(scale=0.6, size=model.n), obstacles, dq=rng.normal(scale=0.2, size=7),
                     dt=0.004 if i % 2 else None)
        assert _same(a, b), i
        inside += int((a.h < 0).any())
    assert inside  # some parts overlapped a primitive


@needs_kernels
def test_fused_answers_no_obstacles_and_a_fast_cycle() -> None:
    model = RobotModel()
    step = SafetyStep(model)
    res, ref = _both(step, model.q_mid, np.full(7, 0.1), SphereObstacles.empty())
    assert _same(res, ref) and res.stage == "fast" and res.h.shape == (0, len(model.sphere_names))
    assert res.solve_us > 0 and res.deltas == {}


@needs_kernels
def test_inputs_the_fused_call_does_not_take_go_to_the_separate_calls() -> None:
    """Integer and list inputs, a ``kin`` given, an environment: the separate calls answer (the
    same numbers); strided and read-only arrays are copied and taken (``shared.robot.kernels.owned``); bad
    inputs raise the separate calls' named errors."""
    model = RobotModel(geometry="fr3_hand")
    step = SafetyStep(model)
    kin = model.compute(model.q_mid)
    obstacles = SphereObstacles(kin.geometry.a[[2, 5]] + 0.1, np.full((2, 3), -0.3), np.full(2, 0.05),
                                np.array([0, 2]))
    q, perf, dq = model.q_mid.copy(), np.linspace(-0.5, 0.5, 7), np.full(7, 0.125)  # float32-exact
    calls = []
    real = step.fused.rows

    def counting(*args):
        out = real(*args)
        calls.append(out is not None)
        return out

    step.fused.rows = counting
    reference = step(q, perf, obstacles, dq=dq, dt=0.004)
    assert calls == [True]
    strided_q = np.repeat(q, 2)[::2]
    read_only_perf = perf.copy()
    read_only_perf.flags.writeable = False
    for args, kwargs, taken in (
        ((strided_q, perf, obstacles), {"dq": dq, "dt": 0.004}, True),
        ((q, read_only_perf, obstacles), {"dq": np.broadcast_to(dq, (7,)), "dt": 0.004}, True),
        ((q, list(perf), obstacles), {"dq": dq, "dt": 0.004}, False),
        ((q, perf, obstacles), {"dq": dq.astype(np.float32), "dt": 0.004}, False),
        ((q, perf, obstacles), {"dq": dq, "dt": np.float64(0.004)}, True),
    ):
        calls.clear()
        assert _same(step(*args, **kwargs), reference)
        assert calls == [taken]
    calls.clear()
    step(q, perf, obstacles, dq=dq, dt=4)  # an int period: taken, as a float
    assert calls == [True]
    calls.clear()
    assert _same(step(q, perf, obstacles, kin=kin, dq=dq, dt=0.004), reference) and calls == []
    for bad, field, dt in ((np.nan, "q", 0.004), (np.inf, "qdot_perf", 0.004), (-np.inf, "dq", None),
                           (np.nan, "dq", 0.004)):
        qq, pp, dd = q.copy(), perf.copy(), dq.copy()
        {"q": qq, "qdot_perf": pp, "dq": dd}[field][3] = bad
        errors = []
        for fused in (step.fused, None):
            calls.clear()
            saved, step.fused = step.fused, fused
            try:
                expected = field if field != "q" else "non-finite"
                with pytest.raises((ValueError, FilterInputError), match=expected) as err:
                    step(qq, pp, obstacles, dq=dd, dt=dt)
            finally:
                step.fused = saved
            errors.append((type(err.value), str(err.value), list(calls)))
        # The fused call declined; the separate calls named the input, as without it.
        assert errors[0][:2] == errors[1][:2] and errors[0][2] == [False] and errors[1][2] == []
    with pytest.raises(FilterInputError, match="qdot_perf"):
        step(q, np.zeros(6), obstacles)
    with pytest.raises(FilterInputError, match="obstacles"):
        step(q, perf, "not obstacles")


@needs_kernels
def test_a_fused_call_that_disagrees_is_not_used(monkeypatch, caplog) -> None:
    """The start-up check (a stale numba cache of the model's kernels): a fused call whose
    numbers differ from the separate calls' is switched off, with a warning."""
    real = kernels.step_rows

    def stale(*args):
        out = real(*args)
        args[27][...] += 1e-12  # h_out (the outputs follow the 23 per-cycle arguments: lo, hi, C, lower, h, ...)
        return out

    monkeypatch.setattr(kernels, "step_rows", stale)
    with caplog.at_level(logging.WARNING, logger="services.safety.fused"):
        step = SafetyStep(RobotModel())
    assert step.fused is None
    assert "differs" in caplog.text and " h " in caplog.text
    res = step(step.model.q_mid, np.zeros(7), SphereObstacles.empty())
    assert res.stage == "fast"

    def broken(*args):
        raise RuntimeError("boom")

    monkeypatch.setattr(kernels, "step_rows", broken)  # a check that fails: the separate calls, no crash
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="services.safety.fused"):
        step = SafetyStep(RobotModel())
    assert step.fused is None and "start-up check failed" in caplog.text


def test_no_fused_call_without_kernels() -> None:
    """Without the kernels (or with a model whose kinematics are Pinocchio's): the separate
    calls only."""
    model = RobotModel()
    model.use_kernels = False
    assert model.kernel_constants() is None
    step = SafetyStep(model)
    assert step.fused is None
    pinocchio_chain = RobotModel()
    pinocchio_chain._chain = None
    assert pinocchio_chain.kernel_constants() is None
    step2 = SafetyStep(RobotModel())
    step2.filter.use_kernels = False
    assert not fused_module.FusedRows(step2.model, step2.filter).available
    if step2.fused is not None:  # built with the kernels, then switched to the NumPy reference
        assert step2.fused.rows(step2.model.q_mid, np.zeros(7), SphereObstacles.empty(), None, None, 10.0) is None
        step2.filter.use_kernels = True
        step2.model.use_kernels = False
        assert step2.fused.rows(step2.model.q_mid, np.zeros(7), SphereObstacles.empty(), None, None, 10.0) is None


@needs_kernels
def test_one_compiled_signature_serves_every_call_it_takes() -> None:
    """A new argument type would compile another specialisation of ``step_rows`` (~10 s) inside
    the control loop: after the start-up check, the calls the fused path takes (with and
    without dq, the window, decoded messages' arrays, any obstacle count) add no signature,
    and read-only or strided arrays (typed apart by numba) are copied first, on either path."""
    model = RobotModel(geometry="fr3_hand")
    step = SafetyStep(model)
    before = set(kernels.step_rows.signatures)
    assert before
    taken = []
    real = step.fused.rows
    step.fused.rows = lambda *a: taken.append(real(*a) is not None) or real(*a)
    rng = np.random.default_rng(9)
    for i in range(24):
        k = i % 5
        kin = model.compute(model.random_configuration(rng))
        obstacles = SphereObstacles(kin.geometry.a[rng.integers(0, len(kin.geometry), size=k)] + 0.1,
                                    rng.normal(size=(k, 3)), np.full(k, 0.05), rng.integers(0, 3, size=k))
        dq = None if i % 3 == 0 else rng.normal(size=7)
        step(kin.q, rng.normal(size=7), obstacles, dq=dq, dt=0.004 if i % 3 == 2 else None)
    step.environment = Environment.from_config([{"type": "plane", "name": "table", "normal": [0, 0, 1]}])
    step(model.q_mid, np.zeros(7), SphereObstacles.empty())  # static planes: the same signature
    assert all(taken) and len(taken) == 25
    assert set(kernels.step_rows.signatures) == before
    step.environment = Environment()
    # A model of one primitive (numba would type a read-only constant apart) and the paper's.
    from shared.robot.model import SphereSpec

    for other in (RobotModel(spheres=[SphereSpec("s", "fr3_link4", (0.0, 0.0, 0.0), 0.1)]), RobotModel()):
        SafetyStep(other)(other.q_mid, np.zeros(7), SphereObstacles.empty())
        assert set(kernels.step_rows.signatures) == before
    frozen = model.q_mid.copy()
    frozen.setflags(write=False)
    taken.clear()
    res = step(frozen, np.zeros(7), SphereObstacles.empty())
    assert taken == [True] and res.stage == "fast"
    assert set(kernels.step_rows.signatures) == before
    # The separate calls (no fused call) with read-only and strided inputs and obstacles: the
    # model's and the rows' kernels compile nothing new either.
    from shared.robot import kernels as robot_kernels

    def signatures():
        return {name: set(getattr(mod, name).signatures) for mod in (kernels, robot_kernels)
                for name in dir(mod) if hasattr(getattr(mod, name), "signatures")}

    step.fused = None
    kin = model.compute(model.q_mid)
    near = kin.geometry.a[[1, 4]] + 0.05
    step(model.q_mid, np.full(7, 0.3), SphereObstacles(near, np.full((2, 3), -0.2), np.full(2, 0.05), np.array([0, 1])),
         dq=np.zeros(7), dt=0.004)
    seen = signatures()
    positions = np.repeat(near, 2, axis=0)[::2]
    velocities = np.broadcast_to(np.array([-0.2, -0.2, -0.2]), (2, 3))
    radii = np.full(2, 0.05)
    radii.setflags(write=False)
    res = step(frozen, np.broadcast_to(0.3, (7,)), SphereObstacles(positions, velocities, radii, np.array([0, 1])),
               dq=np.zeros(14)[::2], dt=0.004)
    assert res.stage != "fast" and signatures() == seen


PLANES = [{"type": "plane", "name": "table", "normal": [0, 0, 1], "point": [0, 0, 0]},
          {"type": "plane", "name": "wall", "normal": [0.6, 0.8, 0], "point": [0, -0.45, 0]}]


@needs_kernels
@pytest.mark.parametrize("label", ["paper", "fr3_hand", "paper_active"])
def test_fused_equals_the_separate_calls_with_static_planes(label: str) -> None:
    """A table and a wall (the planes' rows in the same compiled call): the same result as the
    separate calls, environment_h included, on bench states, some of them near or into a plane."""
    (case,) = select([label])
    step, states = build(case, 80, 5)
    step.environment = Environment.from_config(PLANES)
    rng = np.random.default_rng(6)
    near = 0
    for i, (q, qdot_perf, obstacles) in enumerate(states):
        dq = rng.normal(scale=0.3, size=q.shape) if i % 2 else None
        a, b = _both(step, q, qdot_perf, obstacles, dq=dq, dt=0.004 if i % 4 == 1 else None)
        assert _same(a, b) and a.environment_h == b.environment_h, i
        assert set(a.environment_h) == {"table", "wall"}
        near += min(a.environment_h.values()) < 0.1
    assert near


@needs_kernels
def test_fused_equals_the_separate_calls_with_static_boxes() -> None:
    """Planes and turned boxes, some primitives inside a box: the same result as the separate
    calls (which compute the same rows with the same kernels), environment_h included."""
    model = RobotModel(geometry="fr3_hand")
    rng = np.random.default_rng(8)
    step = SafetyStep(model)
    assert step.fused is not None
    inside = 0
    for i in range(60):
        q = model.random_configuration(rng, margin=0.1)
        g = model.compute(q).geometry
        R = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        step.environment = Environment.from_config([*PLANES, {
            "type": "box", "name": "fixture", "center": list(g.a[rng.integers(len(g))] + rng.normal(scale=0.1, size=3)),
            "half_extents": list(rng.uniform(0.03, 0.2, 3)), "axes": R.tolist()}])
        k = int(rng.integers(0, 4))
        obstacles = SphereObstacles(g.a[rng.integers(0, len(g), size=k)] + 0.1, rng.normal(size=(k, 3)),
                                    np.full(k, 0.05), rng.integers(0, 3, size=k))
        a, b = _both(step, q, rng.normal(scale=0.5, size=7), obstacles, dq=rng.normal(scale=0.2, size=7),
                     dt=0.004 if i % 2 else None)
        assert _same(a, b) and a.environment_h == b.environment_h, i
        assert set(a.environment_h) == {"table", "wall", "fixture"}
        inside += a.environment_h["fixture"] < 0
    assert inside


@needs_kernels
def test_a_result_keeps_its_numbers_when_the_next_cycle_reuses_the_buffers() -> None:
    """``step_rows`` writes the rows into buffers the next cycle of the same layout overwrites
    (module doc, "Buffers"): what a result keeps (``h``, ``qdot``: the fast path's clipped command
    included) is its own, and every kept result still equals the separate calls' of its state."""
    (case,) = select(["fr3_hand_table"])
    step, states = build(case, 80, 6)
    kept = []
    for state in states:
        res = step(*state)
        kept.append((res, res.h.copy(), res.qdot.copy()))
    assert {res.stage for res, _, _ in kept} >= {"fast", "primary"}
    assert len({res.h.shape for res, _, _ in kept}) < len(kept)  # layouts repeat: buffers are reused
    for (res, h, qdot), state in zip(kept, states):
        assert np.array_equal(res.h, h) and np.array_equal(res.qdot, qdot)
        step.fused, fused = None, step.fused
        try:
            assert _same(res, step(*state))
        finally:
            step.fused = fused


@needs_kernels
def test_buffers_of_the_wrong_shape_leave_the_cycle_to_the_separate_calls() -> None:
    """An output buffer whose shape is not the cycle's: ``step_rows`` writes nothing and says so,
    the separate calls answer (the same numbers), nothing raises."""
    model = RobotModel(geometry="fr3_hand")
    step = SafetyStep(model)
    fused = step.fused
    assert fused is not None
    kin = model.compute(model.q_mid)
    obstacles = SphereObstacles(kin.geometry.a[:2] + 0.05, np.zeros((2, 3)), np.full(2, 0.05), np.array([0, 1]))
    good = step(model.q_mid, np.full(7, 0.3), obstacles)
    (key,) = [key for key in fused._buffers if key[0] == 2]
    lo, hi, C, *rest = fused._buffers[key]
    fused._buffers[key] = (lo, hi, C[:-1], *rest)  # one row short
    assert fused.rows(model.q_mid, np.full(7, 0.3), obstacles, None, None, step.gamma_q, step.environment) is None
    assert _same(step(model.q_mid, np.full(7, 0.3), obstacles), good)
