"""The robot bridge: qdot_safe -> gate -> watchdog -> shaping stage -> arm; arm -> RobotState.

Wiring:

    input    hcbf/<cell>/safety/qdot_safe   JointVelocityCommand, decoded and admitted on the
             transport's thread (``gate``: source "safety", exactly one safety liveliness
             token, advancing sequence numbers, clock guards); the control thread only takes
             the newest admitted command. qdot_perf is never subscribed.
    input    hcbf/<cell>/robot/recover      RecoverRequest (operator): acted on in mode fault only
    period   (control_hz = 1 kHz, the control thread)
             watchdog  fresh command (arrival <= watchdog_s ago, its state <= max_state_age_s
                       old on this bridge's clock) or None
             shaping   the ONE place the motion limits are enforced: jerk-limited stream
             backend   read (q, dq), write the shaped velocity       (sim | franky | pylibfranka)
    output   hcbf/<cell>/robot/state        RobotState at ``state_hz`` (250 Hz)

Faults are latched (mode ``fault``, ``RobotState.fault`` says why) and never clear by
themselves: a robot/backend error (reflex, lost connection: the robot has aborted the motion,
the state is flagged ``stale`` when it cannot be read) or interleaved qdot_safe sequences (a
second publisher: the bridge brakes through the shaping stage and reports it). Only a
``RecoverRequest`` in mode fault clears it (``backend.recover()`` for a robot fault); the held
command is forgotten, so the arm moves again only on a new command from safety.

Mode ``stopped`` means: at rest under the bridge's control, ready to follow a command (the
state at start-up, before any command). It is a real measurement; the safety service treats
only ``stale`` states and mode ``fault`` as missing.

:meth:`RobotBridgeService.step` is the whole period without transport, so tests and
``hcbf bench bridge`` drive it directly with their own clock.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from services.robot_bridge.backends import Backend, BackendError, make_backend
from services.robot_bridge.config import RobotBridgeConfig
from services.robot_bridge.gate import CommandGate, GateRejectKind
from services.robot_bridge.shaping import MotionShaper, ShapingLimits
from services.robot_bridge.watchdog import Watchdog, WatchdogRejectKind
from shared.bus import Bus, Received
from shared.reason import Reason
from shared.robot.model import RobotModel
from shared.service import Inbound, Service
from shared.wire import (
    NEVER_COMMANDED_AGE_S,
    JointVelocityCommand,
    Keys,
    RecoverRequest,
    RobotMode,
    RobotState,
    WireError,
    decode,
    encode,
    make_header,
)

log = logging.getLogger("hcbf")

#: Longest shutdown ramp before ``backend.stop()`` takes over (s): the shaped stop from the
#: FR3's top speed takes ~0.53 s; a loaded machine runs the simulated ramp's periods late.
STOP_BUDGET_S = 1.5
#: Measured joint speed (rad/s) below which the arm counts as at rest at shutdown.
REST_TOLERANCE = 1e-3


@dataclass(frozen=True)
class Admitted:
    """A decoded qdot_safe that passed the gate, and when it arrived (monotonic ns)."""

    message: JointVelocityCommand
    recv_ns: int


class RobotBridgeService(Service):
    """Robot bridge: drives the arm with qdot_safe only, through one jerk-limited shaping stage."""

    name = "robot_bridge"
    config_class = RobotBridgeConfig

    def __init__(
        self,
        config: RobotBridgeConfig,
        stop_event: threading.Event | None = None,
        *,
        backend: Backend | None = None,
        model: RobotModel | None = None,
    ) -> None:
        super().__init__(config, stop_event)
        self.backend = backend if backend is not None else make_backend(config.backend, config)
        self.model = model if model is not None else RobotModel()
        n = self.backend.n_joints
        if self.model.n != n:
            raise ValueError(f"robot model has {self.model.n} joints, backend {self.backend.name!r} has {n}")
        self.shaping_limits = ShapingLimits.fr3(config.max_acceleration, config.max_jerk, config.velocity_scale)
        self.shaper = MotionShaper(self.shaping_limits, self.backend.period_s)
        self.watchdog = Watchdog(n, config.watchdog_s, config.max_state_age_s)
        self.gate = CommandGate(config.require_safety_token, config.max_command_delay_s)
        self.q0 = np.asarray(config.q0, dtype=float)
        self.q = self.q0.copy()
        self.dq = np.zeros(n)
        self.mode = RobotMode.STOPPED
        self.fault = ""
        self.robot_fault = False  # the backend aborted: no writes until recovered
        self.stale = False
        self.last_command_stamp_ns = 0
        self.last_body_parts_stamp_ns = 0
        #: This bridge's wall clock as an offset on the monotonic one: state stamps and the
        #: command age at the point of use are on one clock, testable with a fake monotonic one.
        self.wall_offset_ns = time.time_ns() - time.monotonic_ns()
        self._ee = self.model.compute(self.q).ee_position
        self._state_period_ns = int(round(1e9 / config.state_hz))
        self._next_state_ns: int | None = None
        self._slot_lock = threading.Lock()
        self._slot: Admitted | None = None
        self._pending_fault: Reason[GateRejectKind] | None = None  # latched on the control thread
        self._recover_requested: RecoverRequest | None = None
        self.periods = 0
        self.states = 0
        self.faults = 0
        self.recoveries = 0
        self.state_out = None

    # -- wiring ------------------------------------------------------------------------
    def run(self, bus: Bus) -> None:
        if self.config.exclusive:
            key = self.keys.liveliness(self.name)
            if bus.alive_now(key, timeout=1.0):
                raise BackendError(
                    f"another robot_bridge is already alive in cell {self.config.bus.cell!r} ({key}); "
                    "refusing to start a second one, which would drive the same arm"
                )
        super().run(bus)

    def setup(self, bus: Bus, keys: Keys) -> None:
        self.state_out = bus.publisher(keys.robot_state)
        # Per-session tokens: the merged alive/safety cannot tell one safety from two.
        bus.watch_liveliness(keys.instances("safety"), lambda key, alive: self.gate.token_changed(alive, key))
        bus.subscribe(keys.qdot_safe, self._on_qdot_safe)
        bus.subscribe(keys.robot_recover, self._on_recover)
        self.start_robot()
        log.info(
            "robot_bridge: backend %s started at q=%s, control %.0f Hz, state %.0f Hz, watchdog %.0f ms, "
            "state age %.0f ms, shaping a<=%g j<=%g",
            self.backend.name, np.round(self.q, 4).tolist(), self.config.control_hz, self.config.state_hz,
            1e3 * self.config.watchdog_s, 1e3 * self.config.max_state_age_s,
            self.config.max_acceleration, self.config.max_jerk,
        )

    def _on_qdot_safe(self, sample: Received) -> None:
        """Transport thread: decode and admit, so the control thread never decodes."""
        try:
            message = decode(sample.payload, JointVelocityCommand)
        except WireError as exc:
            self.bad.record("qdot_safe", exc)
            return
        admitted = self.admit(message, sample.recv_ns)
        if admitted is not None:
            with self._slot_lock:
                self._slot = admitted

    def _on_recover(self, sample: Received) -> None:
        try:
            request = decode(sample.payload, RecoverRequest)
        except WireError as exc:
            self.bad.record("robot_recover", exc)
            return
        with self._slot_lock:
            self._recover_requested = request

    def idle(self, timeout_s: float) -> None:
        if not self.backend.paces_loop:  # pylibfranka: readOnce waits for the robot's cycle
            super().idle(timeout_s)

    def tick(self, now_ns: int) -> None:
        with self._slot_lock:
            admitted, self._slot = self._slot, None
        self._publish(self.step(now_ns, admitted))

    def teardown(self) -> None:
        """Brake to rest through the shaping stage (publishing state), then release the arm."""
        if not self.backend.running:
            return
        self.watchdog.halt()
        budget_s = min(STOP_BUDGET_S, 2.0 * self.shaper.time_to_rest() + 0.25)
        period_ns = max(1, int(round(self.backend.period_s * 1e9)))
        start = next_ns = time.monotonic_ns()
        deadline = start + int(budget_s * 1e9)
        at_rest = True
        was_at_rest = False
        while not self.robot_fault:
            now = time.monotonic_ns()
            self._publish(self.step(now))
            # At rest: the zero command was written in an earlier period and the arm reads still.
            at_rest = was_at_rest and self.shaper.at_rest and bool(np.all(np.abs(self.dq) < REST_TOLERANCE))
            was_at_rest = self.shaper.at_rest
            if at_rest or now >= deadline:
                break
            next_ns += period_ns
            delay = next_ns - time.monotonic_ns()
            if delay > 0 and not self.backend.paces_loop:
                time.sleep(delay / 1e9)
        if not self.robot_fault:  # one more period so the state read reflects the zero command
            if not self.backend.paces_loop:
                time.sleep(self.backend.period_s)
            self.step(time.monotonic_ns())
        self._publish(self.state(time.monotonic_ns()))
        ramp_s = (time.monotonic_ns() - start) / 1e9
        try:
            self.backend.stop()
        except BackendError as exc:
            log.error("robot_bridge: backend stop failed: %s", exc)
        log.info(
            "robot_bridge: stopped (ramp %.3f s%s); %d periods, %d states, commands accepted %d, "
            "rejected %s, gate %s, faults %d",
            ramp_s, "" if at_rest else ", budget exhausted: backend brakes", self.periods, self.states,
            self.watchdog.accepted, self.bad.snapshot().get("qdot_safe", 0), self.gate.rejected, self.faults,
        )
        violations = getattr(self.backend, "violations", None)
        if violations:
            log.warning("robot_bridge: backend contract violations: %s", violations)

    @classmethod
    def main(cls, argv: Sequence[str] | None = None) -> int:
        try:
            return super().main(argv)
        except BackendError as exc:  # vendor package missing, robot unreachable
            print(f"hcbf {cls.name}: {exc}", file=sys.stderr)
            return 1

    # -- commands (any thread) ---------------------------------------------------------
    def wall_ns(self, now_ns: int) -> int:
        return now_ns + self.wall_offset_ns

    def admit(self, message: JointVelocityCommand, recv_ns: int) -> Admitted | None:
        """Gate a decoded qdot_safe; None if rejected (counted; interleaving latches a fault)."""
        why = self.gate.admit(
            message.source, message.header.seq, message.header.stamp_ns, message.state_stamp_ns, self.wall_ns(recv_ns)
        )
        if why is not None:
            self.bad.record("qdot_safe", ValueError(str(why)))
            if why.kind is GateRejectKind.INTERLEAVED:
                self._pending_fault = why
            return None
        return Admitted(message, recv_ns)

    def offer(self, message: JointVelocityCommand, recv_ns: int) -> bool:
        """Gate and hand a command to the watchdog (same thread); True if accepted."""
        admitted = self.admit(message, recv_ns)
        return admitted is not None and self._accept(admitted)

    def _accept(self, admitted: Admitted) -> bool:
        if self.mode == RobotMode.FAULT:
            self.watchdog.reject(Reason(WatchdogRejectKind.FAULT))
            return False
        m = admitted.message
        why = self.watchdog.offer(m.qdot, admitted.recv_ns, m.state_stamp_ns)
        if why is not None:
            self.bad.record("qdot_safe", ValueError(str(why)))
            return False
        self.last_command_stamp_ns = m.header.stamp_ns
        self.last_body_parts_stamp_ns = m.body_parts_stamp_ns
        return True

    # -- one period (no transport: tested directly) ------------------------------------
    def start_robot(self) -> None:
        """Start the backend at ``q0`` and read where the arm is; the stream starts at rest."""
        self.backend.start(self.q0)
        self.q, self.dq = self.backend.read()
        self.shaper.reset(self.q)

    def step(self, now_ns: int, command: Inbound | Admitted | None = None) -> RobotState | None:
        """One control period at ``now_ns`` (monotonic ns). ``command``: a new admitted command
        (``Admitted``) or a decoded one still to be gated (``Inbound``, tests). Returns the
        RobotState to publish when one is due (every ``1 / state_hz``), else None."""
        if isinstance(command, Admitted):
            self._accept(command)
        elif command is not None:
            self.offer(command.message, command.recv_ns)
        if self._pending_fault is not None:
            self._latch(str(self._pending_fault), robot=False)
            self._pending_fault = None
        self._maybe_recover(now_ns)
        if self.robot_fault:
            self._read_while_faulted()
        else:
            try:
                q, dq = self.backend.read()
                target = None if self.mode == RobotMode.FAULT else self.watchdog.target(now_ns, self.wall_ns(now_ns))
                for _ in range(max(1, int(self.backend.elapsed_periods))):
                    sample = self.shaper.step(target)
                self.backend.write(sample.velocity)
            except BackendError as exc:
                self._latch(str(exc), robot=True)
                self.stale = True
            else:
                self.q, self.dq, self.stale = q, dq, False
                if self.mode != RobotMode.FAULT:
                    if target is not None:
                        self.mode = RobotMode.MOVING if (np.any(target) or not self.shaper.at_rest) else RobotMode.STOPPED
                    else:
                        self.mode = RobotMode.STOPPED if self.shaper.at_rest else RobotMode.STOPPING
        self.periods += 1
        if self._next_state_ns is None or now_ns >= self._next_state_ns:
            nxt = (now_ns if self._next_state_ns is None else self._next_state_ns) + self._state_period_ns
            self._next_state_ns = nxt if nxt > now_ns else now_ns + self._state_period_ns  # no bursts
            return self.state(now_ns)
        return None

    def state(self, now_ns: int) -> RobotState:
        """The RobotState for the last period, stamped on this bridge's clock."""
        if not self.stale:
            try:
                self._ee = self.model.compute(self.q).ee_position
            except ValueError:  # non-finite q from a faulty backend
                self.stale = True
        age = self.watchdog.age_s(now_ns)
        self.states += 1
        return RobotState(
            header=make_header(self.next_seq("robot_state"), stamp_ns=self.wall_ns(now_ns)),
            q=self.q.copy(),
            dq=self.dq.copy(),
            ee_position=self._ee.copy(),
            mode=self.mode,
            command_age_s=min(age, NEVER_COMMANDED_AGE_S),
            backend=self.backend.name,
            last_command_stamp_ns=self.last_command_stamp_ns,
            last_body_parts_stamp_ns=self.last_body_parts_stamp_ns,
            stale=self.stale,
            fault=self.fault[:200],
            clock_offset_s=self.gate.clock.offset_s,
        )

    # -- faults ------------------------------------------------------------------------
    def _latch(self, why: str, robot: bool) -> None:
        if self.mode != RobotMode.FAULT:
            self.faults += 1
            log.error("robot_bridge: FAULT (latched until `hcbf robot recover`): %s", why)
            self.fault = why
        self.mode = RobotMode.FAULT
        self.watchdog.forget()
        if robot:
            self.robot_fault = True
            self.shaper.reset(self.q)  # the robot aborted the motion: it is braking to rest

    def _read_while_faulted(self) -> None:
        """Report the arm where it can still be read; otherwise the state stays flagged stale."""
        try:
            q, dq = self.backend.read()
        except BackendError:
            self.stale = True
            return
        self.q, self.dq, self.stale = q, dq, False

    def _maybe_recover(self, now_ns: int) -> None:
        with self._slot_lock:
            request, self._recover_requested = self._recover_requested, None
        if request is None:
            return
        if self.mode != RobotMode.FAULT:
            log.info("robot_bridge: recover request (%r) ignored: mode %s, not fault", request.reason, self.mode)
            return
        if self.robot_fault:
            try:
                self.backend.recover()
                self.q, self.dq = self.backend.read()
            except BackendError as exc:
                log.error("robot_bridge: recovery failed, still in fault: %s", exc)
                self.fault = f"{self.fault} | recovery failed: {exc}"[:200]
                return
            self.shaper.reset(self.q)
        elif not self.shaper.at_rest:
            log.info("robot_bridge: recover request ignored: still braking")
            return
        log.warning("robot_bridge: recovered from fault %r by operator request (%r)", self.fault, request.reason)
        self.recoveries += 1
        self.robot_fault = False
        self.fault = ""
        self.stale = False
        self.mode = RobotMode.STOPPED
        self.watchdog.forget()

    def request_recover(self, reason: str = "test") -> None:
        """Same as a RecoverRequest arriving on robot/recover (tests, benchmarks)."""
        with self._slot_lock:
            self._recover_requested = RecoverRequest(header=make_header(0), reason=reason)

    def _publish(self, state: RobotState | None) -> None:
        if state is not None and self.state_out is not None:
            self.state_out.put(encode(state))
