"""The safety service: qdot_perf + body parts + robot state -> qdot_safe (and its status).

Wiring, every cycle at ``rate_hz``:

    inputs   hcbf/<cell>/robot/state              RobotState   (newest only)
             hcbf/<cell>/perception/body_parts    BodyParts    (newest only)
             hcbf/<cell>/controller/qdot_perf     JointVelocityCommand (newest only)
    policy   services.safety.staleness.assess     stop / zero task velocity / inflate radii
    filter   services.safety.step.SafetyStep      the hierarchical CBF QP
    outputs  hcbf/<cell>/safety/qdot_safe         JointVelocityCommand(source="safety")
             hcbf/<cell>/safety/status            SafetyStatus (at status_hz)

Only two things are ever published on qdot_safe: the filter's answer, or zero velocity (a
controlled stop: the bridge ramps down within the acceleration limit). A filter exception, a
missing or stale robot state, and missing or very stale body parts all give the stop; nothing
unfiltered and nothing non-finite is ever sent.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from services.safety.barrier import SphereObstacles
from services.safety.config import SafetyServiceConfig
from services.safety.environment import Environment
from services.safety.separation import separate_checked
from services.safety.staleness import assess
from services.safety.step import SafetyStep
from shared.robot.braking import settle_reach
from shared.bus import Bus
from shared.reason import Reason
from shared.robot.geometry import load_collision_model
from shared.robot.model import RobotModel
from shared.sequence import SequenceGuard
from shared.service import Inbox, Service
from shared.wire import (
    BodyParts,
    JointVelocityCommand,
    Keys,
    RobotMode,
    RobotState,
    SafetyStatus,
    Status,
    StopKind,
    encode,
    make_header,
)

log = logging.getLogger("hcbf")


def _per_name(names, values, pick) -> dict[str, float]:
    """One value per part name (several people may share names): ``pick`` combines them."""
    out: dict[str, float] = {}
    for n, v in zip(names, values):
        out[n] = float(v) if n not in out else float(pick(out[n], v))
    return out


def _episode(reason: Reason[StopKind]) -> str:
    """What a run of stops is logged once for: its kind (not the age that changes every cycle);
    for a filter error its whole text, so each different error is logged."""
    return reason.detail if reason.kind is StopKind.FILTER_ERROR else reason.kind.value


class SafetyService(Service):
    """Hierarchical CBF safety filter service."""

    name = "safety"
    config_class = SafetyServiceConfig

    def __init__(self, config: SafetyServiceConfig, stop_event=None) -> None:
        super().__init__(config, stop_event)
        self.model = RobotModel(geometry=load_collision_model(config.geometry, config.tool))
        self.step = SafetyStep(
            self.model, config.filter.to_filter_config(), environment=Environment.from_config(config.environment)
        )
        self.mode = config.filter.mode
        self._warm_up()
        self._status_every = max(1, int(round(config.rate_hz / config.status_hz)))
        # SafetyStep's window is dq +- a_max * dt: choose dt so that it is the jerk-limited reach.
        horizon = config.accel_window_s
        reach = float(settle_reach(horizon, config.shaping_max_acceleration, config.shaping_max_jerk))
        self._window_dt = reach / float(np.min(self.model.a_max)) if horizon > 0 else 0.0
        self._last_result = None
        #: Why the last cycle stopped; None while the filter's answers go out.
        self.last_stop: Reason[StopKind] | None = None
        self.commands = 0
        self.stops = 0
        self.parts_guard = SequenceGuard()
        self._speed_cache: dict[tuple[str, ...], np.ndarray] = {}

    def _speeds(self, names: list[str]) -> np.ndarray:
        """Each part's approach speed (``SeparationConfig.speeds``), cached per name list (the
        names rarely change between messages; the string matching cost ~20 us a cycle). The
        array is shared: nothing writes it."""
        key = tuple(names)
        speeds = self._speed_cache.get(key)
        if speeds is None:
            if len(self._speed_cache) > 64:
                self._speed_cache.clear()
            speeds = self._speed_cache[key] = self.config.separation.speeds(names)
        return speeds

    def _warm_up(self) -> None:
        """Filter calls before the loop starts: compile (or load) the numba kernels and create
        the QP objects, so no cycle is late for a first use (``HierarchicalCBFFilter.warm_up``:
        every stage once), then two real cycles: one on the fast path, one through the QP (a
        part on the last primitive: its row is violated at rest)."""
        self.step.filter.warm_up()
        q = self.model.q_mid
        last = self.model.compute(q).sphere_positions[-1:]
        separate_checked(last, np.zeros((1, 3)), np.array([0.05]), np.array([0.01]), np.array([1.6]))  # compile/load
        for offset in (0.3, 0.0):
            probe = SphereObstacles(last + offset, np.zeros((1, 3)), np.array([0.05]), np.array([0]), ["warm-up"])
            self.step(q, np.zeros(self.model.n), probe, dq=np.zeros(self.model.n), dt=0.004)

    # -- wiring ------------------------------------------------------------------------
    def setup(self, bus: Bus, keys: Keys) -> None:
        self.state_in = self.inbox(bus, keys.robot_state, RobotState, "robot_state")
        # One perception: body-part numbers must advance (shared.sequence); a restarted
        # perception (a new instance token) may restart them.
        bus.watch_liveliness(keys.instances("perception"), lambda key, alive: self.parts_guard.token_changed(key, alive))
        self.parts_in = Inbox(bus, keys.body_parts, BodyParts, "body_parts", self.bad,
                              admit=lambda m, recv_ns: self.parts_guard.admit(m.header.seq, recv_ns))
        self.perf_in = self.inbox(bus, keys.qdot_perf, JointVelocityCommand, "qdot_perf")
        self.out = bus.publisher(keys.qdot_safe)
        self.status_out = bus.publisher(keys.safety_status)

    def tick(self, now_ns: int) -> None:
        state = self.state_in.poll()
        parts = self.parts_in.poll()
        perf = self.perf_in.poll()
        want_status = self.ticks % self._status_every == 0
        command, status = self.cycle(now_ns, time.time_ns(), state, parts, perf, want_status)
        self.out.put(encode(command))
        self.commands += 1
        if status is not None:
            self.status_out.put(encode(status))

    def idle(self, timeout_s: float) -> None:
        # Wake as soon as a new body-part message arrives: the command computed from it then
        # leaves within the filter time instead of waiting up to one period.
        self.parts_in.wait(timeout_s)

    def teardown(self) -> None:
        # Leave the robot with an explicit stop rather than a silence it must time out on.
        if hasattr(self, "out"):
            self.out.put(encode(self._stop_command(Reason(StopKind.SHUTDOWN), None, None, None)[0]))

    # -- one cycle (no transport: tested directly) ----------------------------------------
    def cycle(self, now_ns: int, wall_ns: int, state, parts, perf, want_status: bool = True):
        """Decide this cycle's command from the newest inputs (``Inbound`` or None).

        Returns ``(command, status)``; ``status`` is None unless ``want_status`` (it is only
        published at ``status_hz``, and its sequence numbers count published messages)."""
        cfg = self.config
        if self.parts_guard.interleaved_recently(now_ns, cfg.second_publisher_hold_s):
            # Two publishers on body_parts (a stolen perception certificate next to the real
            # one): neither can be trusted to show where the person is.
            why = Reason.noted(StopKind.SECOND_PUBLISHER, f"{self.parts_guard.interleaved} non-advancing sequence numbers")
            return self._stop_command(why, state, parts, perf, {"body_parts": True}, want_status)
        # A state the bridge flags stale (not a measurement) or in mode fault (the robot is not
        # following commands) is treated as missing: stop. Mode "stopped" is a valid state (the
        # arm at rest, ready to follow): treating it as missing would never start the arm.
        if state is not None and (state.message.stale or state.message.mode == RobotMode.FAULT):
            kind = StopKind.ROBOT_FAULT if state.message.mode == RobotMode.FAULT else StopKind.ROBOT_STATE_STALE
            why = Reason.noted(kind, (state.message.fault or "state stale")[:120])
            return self._stop_command(why, state, parts, perf, {"robot_state": True}, want_status)
        state_age = self._age(state, now_ns, wall_ns)
        perf_age = self._age(perf, now_ns, wall_ns)
        parts_age = self._age(parts, now_ns, wall_ns)
        msg = parts.message if parts is not None else None
        decision = assess(
            cfg.staleness,
            state_age,
            perf_age,
            parts_age,
            msg.ages_s if msg is not None else np.zeros(0),
            msg.names if msg is not None else [],
            have_parts=msg is not None,
        )
        if decision.stop_reason is not None:
            return self._stop_command(decision.stop_reason, state, parts, perf, decision.stale, want_status)
        st: RobotState = state.message
        margins = np.zeros(0)
        qdot_perf = np.zeros(self.model.n) if decision.zero_task else perf.message.qdot
        try:
            if msg is not None and msg.k:
                # Separation over the reaction time (services/safety/separation.py). Decoded
                # parts are checked once, by the codec; the separated spheres by the kernel, else
                # here (a non-finite one: a named FilterInputError, a stop below).
                positions, radii, margins, checked = separate_checked(msg.positions, msg.velocities, msg.radii,
                                                                      decision.reaction_s, self._speeds(msg.names))
                obstacles = SphereObstacles.from_body_parts(msg, positions, radii, checked=checked)
            else:
                obstacles = SphereObstacles.empty()
            if st.q.shape != (self.model.n,) or qdot_perf.shape != (self.model.n,):
                raise ValueError(f"expected {self.model.n} joints, got q {st.q.shape}, qdot_perf {qdot_perf.shape}")
            window = self._window_dt
            result = self.step(st.q, qdot_perf, obstacles, dq=st.dq if window > 0 else None, dt=window or None)
        except Exception as exc:  # never crash, never send something unfiltered
            self.tick_errors += 1
            if self.tick_errors <= 3:
                log.exception("safety: filter failed")
            why = Reason(StopKind.FILTER_ERROR, f"{StopKind.FILTER_ERROR.value}: {type(exc).__name__}: {exc}")
            return self._stop_command(why, state, parts, perf, decision.stale, want_status)
        self._last_result = result
        if self.last_stop is not None:
            log.info("safety: resuming after stop (%s)", _episode(self.last_stop))
            self.last_stop = None
        command = JointVelocityCommand(
            header=make_header(self.next_seq("qdot_safe")),
            qdot=result.qdot,
            source="safety",
            status=result.status,
            body_parts_stamp_ns=msg.header.stamp_ns if msg is not None else 0,
            state_stamp_ns=st.header.stamp_ns,
            perf_seq=perf.message.header.seq if (perf is not None and not decision.zero_task) else -1,
        )
        if not want_status:
            return command, None
        min_h = _per_name(msg.names, result.min_h_per_obstacle().tolist(), min) if msg is not None and msg.k else {}
        status = SafetyStatus(
            header=make_header(self.next_seq("status")),
            mode=self.mode,
            status=result.status,
            deltas={int(k): float(v) for k, v in result.deltas.items()},
            min_h={k: float(v) for k, v in min_h.items()},
            solve_us=float(result.solve_us),
            iterations=int(result.iterations),
            stale=decision.stale,
            bad_messages=self.bad.snapshot(),
            stop_reason="",
            stage=result.stage,
            margins=_per_name(msg.names, margins.tolist(), max) if msg is not None and msg.k else {},
            environment_min_h={k: float(v) for k, v in result.environment_h.items()},
        )
        return command, status

    # -- helpers -------------------------------------------------------------------------
    @staticmethod
    def _age(inbound, now_ns: int, wall_ns: int) -> float:
        """Age of an input: since its source timestamp, and never less than since arrival."""
        if inbound is None:
            return float("inf")
        since_arrival = (now_ns - inbound.recv_ns) / 1e9
        since_source = (wall_ns - inbound.message.header.stamp_ns) / 1e9
        return max(since_arrival, since_source)

    def _stop_command(self, reason: Reason[StopKind], state, parts, perf, stale=None, want_status: bool = True):
        if self.last_stop is None or _episode(reason) != _episode(self.last_stop):
            log.warning("safety: controlled stop: %s", reason)
        self.last_stop = reason
        self.stops += 1
        command = JointVelocityCommand(
            header=make_header(self.next_seq("qdot_safe")),
            qdot=np.zeros(self.model.n),
            source="safety",
            status=Status.STOP,
            body_parts_stamp_ns=parts.message.header.stamp_ns if parts is not None else 0,
            state_stamp_ns=state.message.header.stamp_ns if state is not None else 0,
            perf_seq=-1,
        )
        if not want_status:
            return command, None
        status = SafetyStatus(
            header=make_header(self.next_seq("status")),
            mode=self.mode,
            status=Status.STOP,
            stale=stale or {},
            bad_messages=self.bad.snapshot(),
            stop_reason=str(reason)[:200],
        )
        return command, status
