"""Adversarial qdot_safe streams driven through the whole bridge against a backend's fake.

Used by ``hcbf bench bridge`` and the tests. Each case is a list of events on a 1 ms grid; the
bridge (:meth:`RobotBridgeService.step`) runs one period per ms on a manual clock, with the
franky / pylibfranka backend on its fake FCI or the sim backend watched by an FCI checker, and
every command that reaches the arm is checked as libfranka would. Per case: reflexes, the
largest finite-difference acceleration and jerk per joint, and the time from the arrival of
the last command that moved the arm to rest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from services.robot_bridge.backends import SimBackend
from services.robot_bridge.config import RobotBridgeConfig
from services.robot_bridge.fakes.fci import FciArm
from services.robot_bridge.service import Admitted, RobotBridgeService
from shared.robot import limits
from shared.wire import JointVelocityCommand, make_header

MS = 1_000_000


@dataclass
class Event:
    """At ``t_ms``: a command (``qdot``; NaN allowed), or a safety token change."""

    t_ms: float
    qdot: np.ndarray | None = None
    seq: int | None = None
    state_age_ms: float = 3.0
    stamp_offset_ms: float = 0.0
    token: bool | None = None


def _stream(v, t0: float, t1: float, hz: float, seq0: int = 0, **kw) -> list[Event]:
    ts = np.arange(t0, t1, 1000.0 / hz)
    return [Event(float(t), np.asarray(v, dtype=float), seq0 + i, **kw) for i, t in enumerate(ts)]


def recorded_events(path) -> list[Event]:
    """A recording's ``qdot_safe`` (``hcbf record`` format) as events on the 1 ms grid: each
    command at its recorded arrival time, with its sequence number and its recorded state age
    (arrival minus ``state_stamp_ns``: the point-of-use check sees what it saw live). The
    recording's end is a safety service that stops talking."""
    from pathlib import Path

    from shared.recording import read_recording
    from shared.wire import decode

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"recorded bridge case {path} is missing; record one with "
                                f"python -m hcbf.bench.recorded --record {path}")
    events: list[Event] = []
    t0 = None
    for rec in read_recording(path):
        if not rec.key.endswith("/safety/qdot_safe"):
            continue
        msg = decode(rec.payload, JointVelocityCommand)
        t0 = rec.recv_ns if t0 is None else t0
        age_ms = (rec.recv_ns - msg.state_stamp_ns) / 1e6 if msg.state_stamp_ns else 3.0
        events.append(Event((rec.recv_ns - t0) / 1e6, np.asarray(msg.qdot, dtype=float), msg.header.seq,
                            state_age_ms=float(np.clip(age_ms, 0.0, 1e3))))
    if not events:
        raise ValueError(f"{path}: no qdot_safe records (key hcbf/<cell>/safety/qdot_safe)")
    return events


def cases(recorded=None) -> dict[str, list[Event]]:
    """The adversarial suite; with ``recorded`` (a recording path) also ``recorded_stack_run``."""
    vmax = limits.V_MAX * 0.999
    c: dict[str, list[Event]] = {}
    c["step_max_velocity"] = _stream(vmax, 0, 700, 250)
    c["reversal_max_velocity"] = _stream(vmax, 0, 600, 250) + _stream(-vmax, 600, 1300, 250, seq0=1000)
    nan = np.full(7, np.nan)
    c["nan_burst"] = _stream(vmax / 2, 0, 300, 250) + _stream(nan, 300, 360, 1000, seq0=1000) + _stream(
        vmax / 2, 360, 700, 250, seq0=2000
    )
    for gap in (10, 100, 500):
        c[f"dropout_{gap}ms"] = _stream(vmax / 2, 0, 300, 250) + _stream(-vmax / 2, 300 + gap, 800 + gap, 250, seq0=1000)
    c["flood_2khz"] = _stream(vmax / 3, 0, 500, 2000)
    c["late_state_stamps"] = _stream(vmax / 3, 0, 300, 250, state_age_ms=80.0)
    c["future_stamps"] = _stream(vmax / 3, 0, 300, 250, stamp_offset_ms=1000.0)
    restart = _stream(vmax / 2, 0, 300, 250, seq0=500)
    restart += [Event(300.0, token=False), Event(320.0, token=True)]
    restart += _stream(-vmax / 2, 330, 700, 250, seq0=0)
    c["safety_restart_mid_motion"] = restart
    rng = np.random.default_rng(10)
    c["random_jumps"] = [Event(float(t), rng.uniform(-1, 1, 7) * vmax, i) for i, t in enumerate(np.arange(0, 800, 4.0))]
    if recorded is not None:
        c["recorded_stack_run"] = recorded_events(recorded)
    return c


@dataclass
class CaseResult:
    reflex_errors: int
    errors: list[str]
    max_abs_acc: np.ndarray
    max_abs_jerk: np.ndarray
    time_to_rest_ms: float | None  # from the arrival of the last command that moved the arm
    ideal_rest_ms: float | None
    missed_cycle_rate: float
    periods: int
    faults: list[str] = field(default_factory=list)


class _WatchedSim(SimBackend):
    """The sim backend with an FCI checker on every command it receives."""

    def __init__(self, q0, clock) -> None:
        super().__init__(q0, 1e-3, clock=clock)
        self.fci = FciArm(q0)

    def start(self, q0=None) -> None:
        super().start(q0)
        self.fci.start_motion()

    def write(self, qdot) -> None:
        super().write(qdot)
        self.fci.cycle(np.asarray(qdot, dtype=float))


def make_bridge(backend: str, now: list[int]) -> tuple[RobotBridgeService, FciArm, Callable[[], None]]:
    """A bridge on a manual clock; returns it, the FCI that checks it, and the per-ms tick of
    the fake robot (franky's loop runs on the robot's clock)."""
    cfg = RobotBridgeConfig(backend=backend, fake_robot=backend != "sim")
    if backend == "sim":
        be = _WatchedSim(cfg.q0, lambda: now[0])
        return RobotBridgeService(cfg, backend=be), be.fci, lambda: None
    if backend == "franky":
        from services.robot_bridge.backends.franky_backend import FrankyBackend
        from services.robot_bridge.fakes.franky import FakeFranky

        fake = FakeFranky(cfg.q0)
        return RobotBridgeService(cfg, backend=FrankyBackend(cfg, fake)), fake.arm, lambda: fake.advance(1)
    from services.robot_bridge.backends.pylibfranka_backend import PylibfrankaBackend
    from services.robot_bridge.fakes.pylibfranka import FakeLibfranka

    fake = FakeLibfranka(cfg.q0)
    return RobotBridgeService(cfg, backend=PylibfrankaBackend(cfg, fake)), fake.arm, lambda: None


def run_case(backend: str, events: list[Event], tail_ms: int = 800) -> CaseResult:
    now = [10**12]
    bridge, fci, robot_tick = make_bridge(backend, now)
    bridge.gate.token_changed(True)
    bridge.start_robot()
    events = sorted(events, key=lambda e: e.t_ms)
    end_ms = int(max((e.t_ms for e in events), default=0)) + tail_ms
    i = 0
    last_moving_cmd_ns: int | None = None
    rest_ns: int | None = None
    peak = np.zeros(7)
    t0 = now[0]
    for k in range(end_ms):
        robot_tick()
        admitted = None
        while i < len(events) and events[i].t_ms <= k:
            e = events[i]
            i += 1
            if e.token is not None:
                bridge.gate.token_changed(e.token)
                continue
            recv = t0 + int(e.t_ms * MS)
            wall = bridge.wall_ns(recv)
            msg = JointVelocityCommand(
                header=make_header(e.seq, stamp_ns=wall + int(e.stamp_offset_ms * MS)),
                qdot=np.asarray(e.qdot, dtype=float), source="safety", status="ok",
                state_stamp_ns=wall - int(e.state_age_ms * MS),
            )
            a = bridge.admit(msg, recv)
            if a is not None and np.all(np.isfinite(msg.qdot)):
                admitted = a
        bridge.step(now[0], admitted)
        if admitted is not None and bridge.watchdog.target(now[0], bridge.wall_ns(now[0])) is not None:
            last_moving_cmd_ns = admitted.recv_ns
            rest_ns = None
            peak = np.maximum(np.abs(bridge.shaper.velocity), np.abs(bridge.watchdog.target(now[0], bridge.wall_ns(now[0]))))
        if last_moving_cmd_ns is not None and rest_ns is None and bridge.shaper.at_rest and now[0] > last_moving_cmd_ns:
            rest_ns = now[0]
        now[0] += MS
    # The fastest any joint may be moving when the watchdog fires: towards the target, at most
    # the larger of its current speed and the target's.
    speed = float(np.max(peak))
    rest = None if (last_moving_cmd_ns is None or rest_ns is None) else (rest_ns - last_moving_cmd_ns) / 1e6
    ideal = None
    if last_moving_cmd_ns is not None:
        ideal = 1e3 * (bridge.config.watchdog_s + _stop_s(bridge, speed))
    errors = [fci.error] if fci.error else []
    return CaseResult(
        reflex_errors=len(errors), errors=errors, max_abs_acc=fci.max_abs_acc.copy(),
        max_abs_jerk=fci.max_abs_jerk.copy(), time_to_rest_ms=rest, ideal_rest_ms=ideal,
        missed_cycle_rate=fci.missed_cycle_rate, periods=end_ms, faults=[bridge.fault] if bridge.fault else [],
    )


def _stop_s(bridge: RobotBridgeService, speed: float) -> float:
    from shared.robot import braking

    lim = bridge.shaping_limits
    return float(braking.stop_time(speed, 0.0, float(lim.a_max[0]), float(lim.j_max[0])))
