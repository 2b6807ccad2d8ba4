"""The kinematic arm's compiled step against its NumPy reference, bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from shared.robot import kernels
from shared.robot.kinematic import KinematicArm
from shared.robot.model import RobotModel

pytestmark = pytest.mark.skipif(not kernels.ENABLED, reason="numba kernels disabled (HCBF_KERNELS=0 or no numba)")

MODEL = RobotModel()
Q0 = np.array([0.0, -0.3, 0.0, -2.2, 0.0, 2.0, 0.785])


def _pair(q0=Q0):
    fast, ref = KinematicArm.for_model(MODEL, q0), KinematicArm.for_model(MODEL, q0)
    ref.use_kernels = False
    return fast, ref


def _commands(rng, n):
    """Commands that cover every branch: in the box, far beyond v_max (clipped and rate
    limited), held towards the joint limits for 300 periods (clamped: limit hits), non-finite
    and mis-shaped."""
    out = []
    push = np.ones(7)
    for k in range(n):
        if k % 600 == 0:
            push = rng.choice([-1.0, 1.0], 7)
        kind = k % 10
        if kind == 7:
            c = rng.uniform(-1, 1, 7)
            c[rng.integers(7)] = rng.choice([np.nan, np.inf, -np.inf])
        elif kind == 8:
            c = np.zeros(6)
        elif k % 600 < 300:
            c = 50.0 * push
        else:
            c = rng.uniform(-3, 3, 7) * MODEL.v_max
        out.append(c)
    return out


def test_compiled_step_equals_the_reference_bit_for_bit():
    rng = np.random.default_rng(11)
    near = np.where(np.arange(7) % 2 == 0, MODEL.q_max - 0.05, MODEL.q_min + 0.05)
    fast, ref = _pair(near)
    for dt in (0.001, 0.004):
        for cmd in _commands(rng, 6000):
            qf = fast.step(cmd, dt)
            qr = ref.step(cmd, dt)
            assert qf.tobytes() == qr.tobytes() and fast.dq.tobytes() == ref.dq.tobytes(), (cmd, dt)
    assert fast.limit_hits == ref.limit_hits > 100  # the commands did drive joints into the limits
    assert fast.non_finite_commands == ref.non_finite_commands == 2 * 1200


def test_a_joint_clamped_at_its_limit_stops_and_the_others_move_on():
    q0 = MODEL.q_max - 1e-4
    fast, ref = _pair(q0)
    cmd = MODEL.v_max.copy()
    fast.dq = MODEL.v_max.copy()
    ref.dq = MODEL.v_max.copy()
    fast.step(cmd, 0.001)
    ref.step(cmd, 0.001)
    assert np.array_equal(fast.q, MODEL.q_max) and np.all(fast.dq == 0.0)
    assert fast.q.tobytes() == ref.q.tobytes() and fast.dq.tobytes() == ref.dq.tobytes()
    assert fast.limit_hits == ref.limit_hits == 1


def test_read_only_and_strided_commands_take_the_one_compiled_signature():
    fast, ref = _pair()
    wide = np.arange(14.0) * 0.05
    ro = np.full(7, 0.2)
    ro.flags.writeable = False
    for cmd in (wide[::2], ro, [0.1] * 7, np.full(7, 1, dtype=np.int64)):
        fast.step(cmd, 0.001)
        ref.step(cmd, 0.001)
        assert fast.q.tobytes() == ref.q.tobytes() and fast.dq.tobytes() == ref.dq.tobytes()
    assert len(kernels.arm_step.signatures) == 1, kernels.arm_step.signatures


def test_the_step_does_not_write_into_arrays_the_caller_holds():
    fast, _ = _pair()
    q_before, dq_before = fast.q, fast.dq
    q_copy, dq_copy = q_before.copy(), dq_before.copy()
    fast.step(np.full(7, 0.5), 0.001)
    assert np.array_equal(q_before, q_copy) and np.array_equal(dq_before, dq_copy)
    assert fast.q is not q_before
