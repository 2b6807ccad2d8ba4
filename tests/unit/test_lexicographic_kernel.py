"""The staged solves of ``lexicographic`` mode in one compiled call (``kernels.lexicographic``)
against the Python driver (``HierarchicalCBFFilter._lexicographic_python``), its reference.

The compiled driver must give every cycle the same stage, status, attempts, counts and point, bit
for bit; where a stage needs ProxSuite, or the LP kernel finds no exact LP point, it hands the
cycle back to the Python driver with nothing it did kept (the working set, the previous active
set, the QP tally)."""

from __future__ import annotations

import numpy as np
import pytest

from hcbf.bench.filter import _random_state, all_cases, build
from services.safety import kernels
from services.safety.filter import FilterConfig
from services.safety.stage_lp import StageLP
from services.safety.step import SafetyStep
from shared.robot.model import RobotModel

needs_kernels = pytest.mark.skipif(not kernels.ENABLED, reason="numba kernels disabled")


def _fields(res) -> tuple:
    return (res.stage, res.status, res.attempts, res.deltas, res.iterations, res.qps, res.guessed, res.dual,
            res.imminent, res.qdot.tobytes())


class _Outcomes:
    """Wraps ``kernels.lexicographic`` as the filter calls it: counts its outcomes and checks that a
    hand-back leaves every array it was given as it was."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.real = kernels.lexicographic
        self.counts = {kernels.LEX_PYTHON: 0, kernels.LEX_ANSWER: 0, kernels.LEX_NONE: 0}
        monkeypatch.setattr(kernels, "lexicographic", self)

    def __call__(self, *args):
        before = [a.copy() for a in args if isinstance(a, np.ndarray)]
        out = self.real(*args)
        self.counts[out[0]] += 1
        if out[0] == kernels.LEX_PYTHON:
            after = [a for a in args if isinstance(a, np.ndarray)]
            # Every array but the attempts buffer (which the caller reads only up to the count).
            for was, now in zip(before[:-1], after[:-1]):
                assert was.tobytes() == now.tobytes(), "a hand-back changed the filter's state"
        return out


def _twins(step: SafetyStep) -> SafetyStep:
    """A second step like ``step`` whose filter runs the Python driver."""
    other = SafetyStep(step.model, step.config, environment=step.environment)
    other.filter.compiled_lexicographic = False
    return other


@needs_kernels
@pytest.mark.parametrize("label", ["paper_active", "fr3_hand_table", "large"])
def test_the_compiled_driver_is_the_python_driver_bit_for_bit(label: str, monkeypatch) -> None:
    (case,) = [c for c in all_cases() if c.label == label]
    step, states = build(case, 300, 4)
    reference = _twins(step)
    outcomes = _Outcomes(monkeypatch)
    stages = set()
    for i, state in enumerate(states):
        a, b = step(*state), reference(*state)
        assert _fields(a) == _fields(b), (i, a.attempts, b.attempts)
        stages.add(a.stage)
    # The compiled call answered (or handed to the hcbf chain) the staged cycles itself.
    assert outcomes.counts[kernels.LEX_ANSWER] > 100
    assert "lexicographic" in stages and "primary" in stages


@needs_kernels
@pytest.mark.parametrize("settings, branch", [
    ({"working_set_rounds": 1}, "primary:deferred"),  # stages out of rounds: deferral, partial answers
    ({"working_set_rounds": 2, "delta_max": {1: 0.05, 2: 0.02}}, "lex1:cap-infeasible"),  # caps that cannot hold
])
def test_the_rare_branches_are_the_python_drivers_too(settings: dict, branch: str, monkeypatch) -> None:
    # The default settings' cycles never defer the strict stage nor meet a cap: settings that
    # make stages fail (one or two working-set rounds) and caps that cannot hold take the
    # compiled driver through its deferred strict stage, failed later stages (partial answers,
    # a tracking stage that fails) and uncapped re-solves; every cycle as the Python driver's.
    model = RobotModel()
    cfg = FilterConfig(mode="lexicographic", **settings)
    step = SafetyStep(model, cfg)
    reference = _twins(step)
    outcomes = _Outcomes(monkeypatch)
    rng = np.random.default_rng(5)
    compiled = []
    for _ in range(400):
        q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
        before = outcomes.counts[kernels.LEX_PYTHON]
        a, b = step(q, qdot_perf, obstacles, kin=kin), reference(q, qdot_perf, obstacles, kin=kin)
        assert _fields(a) == _fields(b), (a.attempts, b.attempts)
        if outcomes.counts[kernels.LEX_PYTHON] == before:
            compiled.append(a)
    answered = [r.attempts for r in compiled]
    assert sum(branch in attempts for attempts in answered) >= 5, answered
    if branch == "primary:deferred":
        assert any(r.stage == "lexicographic_partial" for r in compiled)
        assert any(a[0] == "primary:deferred" and a[-1] == "primary:solved" for a in answered)


@needs_kernels
def test_a_stage_the_passes_do_not_certify_is_recentred_at_the_lp_point_in_the_compiled_call(monkeypatch) -> None:
    # fr3_hand state 77 of seed 3: its relaxed stage (level 2) is not certified by its passes and
    # is re-centred at the exact LP point (``lex2:lp``, ``kernels.stage_lp``): in the compiled
    # call itself, the same cycle as the Python driver's, which calls the same LP kernel.
    (case,) = [c for c in all_cases() if c.label == "fr3_hand"]
    step, states = build(case, 80, 3)
    reference = _twins(step)
    outcomes = _Outcomes(monkeypatch)
    for state in states:
        assert _fields(step(*state)) == _fields(reference(*state))
    before = dict(outcomes.counts)
    lp = step(*states[77])
    assert "lex2:lp" in lp.attempts, lp.attempts
    assert outcomes.counts[kernels.LEX_PYTHON] == 0
    assert outcomes.counts[kernels.LEX_ANSWER] == before[kernels.LEX_ANSWER] + 1


@needs_kernels
def test_without_the_lp_kernels_answer_the_cycle_goes_to_the_python_driver_and_highs(monkeypatch) -> None:
    # The LP kernel out of steps (a step cap of 0): the compiled call hands the cycle back, and
    # the Python driver takes HiGHS's LP point (``services.safety.stage_lp``), as the twin that
    # runs the Python driver throughout. The LP point, centre of one more pass, moves that pass's
    # answer by no more than the LPs' tolerances: the same stage and attempts as with the kernel.
    (case,) = [c for c in all_cases() if c.label == "fr3_hand"]
    step, states = build(case, 78, 3)
    with_kernel = step(*states[77])
    step, states = build(case, 78, 3)
    reference = _twins(step)
    step.filter._lp_steps = reference.filter._lp_steps = 0
    highs = []
    real = StageLP.solve
    monkeypatch.setattr(StageLP, "solve", lambda self, *a: highs.append(1) or real(self, *a))
    outcomes = _Outcomes(monkeypatch)
    for state in states:
        a, b = step(*state), reference(*state)
        assert _fields(a) == _fields(b)
    assert "lex2:lp" in a.attempts and a.attempts == with_kernel.attempts, a.attempts
    assert a.stage == with_kernel.stage and a.status == with_kernel.status
    np.testing.assert_allclose(a.qdot, with_kernel.qdot, atol=1e-7)
    assert outcomes.counts[kernels.LEX_PYTHON] >= 1 and len(highs) >= 2  # both filters asked HiGHS


@needs_kernels
def test_stages_that_need_proxsuite_go_to_the_python_driver_unchanged(monkeypatch) -> None:
    # Without the dual active-set method most QPs the guesses miss need ProxSuite: the compiled
    # call hands those cycles back (the wrapper checks it changed nothing), and every cycle is the
    # Python driver's, with and without the deferred strict stage.
    model = RobotModel()
    outcomes = _Outcomes(monkeypatch)
    for defer in (True, False):
        cfg = FilterConfig(mode="lexicographic", dual_active_set=False, lexicographic_defer=defer)
        step = SafetyStep(model, cfg)
        reference = _twins(step)
        rng = np.random.default_rng(11)
        for _ in range(150):
            q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
            a, b = step(q, qdot_perf, obstacles, kin=kin), reference(q, qdot_perf, obstacles, kin=kin)
            assert _fields(a) == _fields(b), (a.attempts, b.attempts)
    assert outcomes.counts[kernels.LEX_PYTHON] > 10 and outcomes.counts[kernels.LEX_ANSWER] > 10


@needs_kernels
def test_the_compiled_driver_keeps_one_signature() -> None:
    # Every cycle passes the same argument types (the attempts buffer, the cached layouts, the
    # tables): the warm-up's compiled version is the only one the loop ever uses.
    (case,) = [c for c in all_cases() if c.label == "fr3_hand_table"]
    step, states = build(case, 120, 3)  # state 77: a stage re-centred at the LP point
    step.filter.warm_up()
    before = set(kernels.lexicographic.signatures)
    # The Python driver's own call of the LP kernel (other tests of this process may have
    # called it with other types: what counts is that the loop adds none).
    lp = set(kernels.stage_lp.signatures)
    assert len(before) == 1 and lp
    for state in states:
        step(*state)
    step.filter.compiled_lexicographic = False  # the Python driver, which calls the LP kernel itself
    assert any("lex2:lp" in step(*state).attempts for state in states)
    assert set(kernels.lexicographic.signatures) == before
    assert set(kernels.stage_lp.signatures) == lp


@needs_kernels
def test_without_guesses_and_dual_method_the_python_driver_runs_alone(monkeypatch) -> None:
    # Every stage would need ProxSuite: the compiled call, which would hand every cycle back,
    # is not made.
    model = RobotModel()
    step = SafetyStep(model, FilterConfig(mode="lexicographic", polish_guess=False, dual_active_set=False))
    outcomes = _Outcomes(monkeypatch)
    rng = np.random.default_rng(3)
    stages = set()
    for _ in range(60):
        q, kin, qdot_perf, obstacles = _random_state(rng, model, 3)
        stages.add(step(q, qdot_perf, obstacles, kin=kin).stage)
    assert "primary" in stages and sum(outcomes.counts.values()) == 0
