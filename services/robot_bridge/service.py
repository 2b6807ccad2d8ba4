"""The robot bridge: qdot_safe -> watchdog + rate limiter -> arm; arm -> RobotState.

Wiring, every control period (``control_hz``, 1 kHz):

    input    hcbf/<cell>/safety/qdot_safe    JointVelocityCommand, source "safety" only
             (the ONLY input that moves the robot; qdot_perf is never subscribed)
    policy   services.robot_bridge.watchdog  fresh command or zero, then velocity clip and
                                             acceleration limit (never a jump)
    arm      services.robot_bridge.backends  read (q, dq), write qdot   ("sim" or "fr3")
    output   hcbf/<cell>/robot/state         RobotState at ``state_hz`` (250 Hz)

A command is used only if it decodes (``shared.wire``: finite, well-formed), comes from the
safety service, and has one velocity per joint; anything else is counted in
``bad.counts["qdot_safe"]``, logged once per burst and otherwise ignored, and the previous
command keeps ageing towards the watchdog timeout. On shutdown (SIGTERM/SIGINT) the bridge
ignores further commands, ramps the arm down to rest within the acceleration limit (still
publishing its state), and only then calls ``backend.stop()``.

The per-period work is small (a few numpy operations); the forward kinematics for
``ee_position`` runs only when a state is published. :meth:`RobotBridgeService.step` is the
whole period without transport, so tests drive it directly with their own clock.
"""

from __future__ import annotations

import logging
import sys
import threading
import time
from collections.abc import Sequence

import numpy as np

from services.robot_bridge.backends import Backend, BackendError, make_backend
from services.robot_bridge.config import RobotBridgeConfig
from services.robot_bridge.watchdog import Watchdog, WatchdogStep
from shared.bus import Bus
from shared.robot import limits
from shared.robot.model import RobotModel
from shared.service import Inbound, Service
from shared.wire import NEVER_COMMANDED_AGE_S, JointVelocityCommand, Keys, RobotState, encode, make_header

log = logging.getLogger("hcbf")

#: Longest shutdown ramp before ``backend.stop()`` takes over (s). From the FR3's top joint
#: speed (5.26 rad/s) the ramp at 10 rad/s^2 takes 0.526 s; the budget is twice the ramp the
#: current speed needs plus 0.25 s (a loaded machine runs the simulated ramp's periods late),
#: capped here.
STOP_BUDGET_S = 1.5
#: Measured joint speed (rad/s) below which the arm counts as at rest at shutdown.
REST_TOLERANCE = 1e-3


class RobotBridgeService(Service):
    """Robot bridge: drives the arm with qdot_safe only, through a watchdog and rate limiter."""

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
        self.watchdog = Watchdog(limits.V_MAX[:n], limits.A_MAX[:n], self.backend.period_s, config.watchdog_s)
        self.q0 = np.asarray(config.q0, dtype=float)
        self.q = self.q0.copy()
        self.dq = np.zeros(n)
        self.mode = "stopped"
        self.last_command_stamp_ns = 0
        self.last_body_parts_stamp_ns = 0
        self._ee = self.model.compute(self.q).ee_position
        self._state_period_ns = int(round(1e9 / config.state_hz))
        self._next_state_ns: int | None = None
        self._last_inbound: Inbound | None = None
        self._fault = ""
        self.periods = 0
        self.states = 0
        self.faults = 0
        self.commands_in = None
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
        self.commands_in = self.inbox(bus, keys.qdot_safe, JointVelocityCommand, "qdot_safe")
        self.state_out = bus.publisher(keys.robot_state)
        self.start_robot()
        log.info(
            "robot_bridge: backend %s started at q0=%s, control %.0f Hz, state %.0f Hz, watchdog %.0f ms",
            self.backend.name, np.round(self.q, 4).tolist(), self.config.control_hz,
            self.config.state_hz, 1e3 * self.config.watchdog_s,
        )

    def tick(self, now_ns: int) -> None:
        inbound = self.commands_in.poll()
        new = inbound if inbound is not None and inbound is not self._last_inbound else None
        self._last_inbound = inbound
        state = self.step(now_ns, new)
        if state is not None:
            self.state_out.put(encode(state))

    def teardown(self) -> None:
        """Ramp down to rest (publishing state), then release the arm."""
        if not self.backend.running:
            return
        self.watchdog.halt()
        budget_s = min(STOP_BUDGET_S, 2.0 * self.watchdog.limiter.time_to_rest() + 0.25)
        period_ns = max(1, int(round(self.backend.period_s * 1e9)))
        start = next_ns = time.monotonic_ns()
        deadline = start + int(budget_s * 1e9)
        while True:
            now = time.monotonic_ns()
            self._publish(self.step(now))
            at_rest = self.watchdog.limiter.at_rest and bool(np.all(np.abs(self.dq) < REST_TOLERANCE))
            if at_rest or now >= deadline:
                break
            next_ns += period_ns
            delay = next_ns - time.monotonic_ns()
            if delay > 0:
                time.sleep(delay / 1e9)
        self._publish(self.state(time.monotonic_ns()))
        ramp_s = (time.monotonic_ns() - start) / 1e9
        try:
            self.backend.stop()
        except BackendError as exc:
            log.error("robot_bridge: backend stop failed: %s", exc)
        log.info(
            "robot_bridge: stopped (ramp %.3f s%s); %d periods, %d states, commands accepted %d, "
            "rejected %s, faults %d",
            ramp_s, "" if at_rest else ", budget exhausted: backend brakes", self.periods, self.states,
            self.watchdog.accepted, self.bad.snapshot().get("qdot_safe", 0), self.faults,
        )
        violations = getattr(self.backend, "violations", None)
        if violations:
            log.warning("robot_bridge: backend contract violations: %s", violations)

    @classmethod
    def main(cls, argv: Sequence[str] | None = None) -> int:
        try:
            return super().main(argv)
        except BackendError as exc:  # e.g. backend "fr3" on a machine without the vendor library
            print(f"hcbf {cls.name}: {exc}", file=sys.stderr)
            return 1

    # -- one period (no transport: tested directly) ------------------------------------
    def start_robot(self) -> None:
        """Start the backend at ``q0`` and read where the arm is."""
        self.backend.start(self.q0)
        self.watchdog.limiter.reset()  # motions start at zero velocity
        self.q, self.dq = self.backend.read()

    def offer(self, message: JointVelocityCommand, recv_ns: int) -> bool:
        """Check a received qdot_safe; True if the watchdog accepted it."""
        if message.source != "safety":
            self.bad.record("qdot_safe", ValueError(f"qdot_safe from a non-safety source ({message.source!r})"))
            return False
        max_delay = self.config.max_command_delay_s
        delay_s = (time.time_ns() - message.header.stamp_ns) / 1e9
        if max_delay > 0 and delay_s > max_delay:
            self.bad.record("qdot_safe", ValueError(f"qdot_safe {delay_s:.3f} s old on arrival (> {max_delay} s)"))
            return False
        why = self.watchdog.offer(message.qdot, recv_ns)
        if why:
            self.bad.record("qdot_safe", ValueError(why))
            return False
        self.last_command_stamp_ns = message.header.stamp_ns
        self.last_body_parts_stamp_ns = message.body_parts_stamp_ns
        return True

    def step(self, now_ns: int, command: Inbound[JointVelocityCommand] | None = None) -> RobotState | None:
        """One control period at ``now_ns`` (monotonic ns): offer ``command`` if it is new,
        read the arm, run the watchdog and limiter, write the arm. Returns the RobotState to
        publish when one is due (every ``1 / state_hz``), else None."""
        if command is not None:
            self.offer(command.message, command.recv_ns)
        try:
            q, dq = self.backend.read()
            if self._fault:
                # Restart the ramp from the measured velocity: zero after an aborted motion,
                # the current speed after a transient glitch; never a jump either way.
                self.watchdog.limiter.reset(np.clip(dq, -self.watchdog.limiter.v_max, self.watchdog.limiter.v_max))
            decision: WatchdogStep = self.watchdog.step(now_ns)
            self.backend.write(decision.qdot)
        except BackendError as exc:
            self._on_fault(exc)
        else:
            self.q, self.dq, self.mode = q, dq, decision.mode
            if self._fault:
                log.info("robot_bridge: backend recovered from: %s", self._fault)
                self._fault = ""
        self.periods += 1
        if self._next_state_ns is None or now_ns >= self._next_state_ns:
            nxt = (now_ns if self._next_state_ns is None else self._next_state_ns) + self._state_period_ns
            self._next_state_ns = nxt if nxt > now_ns else now_ns + self._state_period_ns  # no bursts
            return self.state(now_ns)
        return None

    def state(self, now_ns: int) -> RobotState:
        """The RobotState for the last period (forward kinematics for ``ee_position`` here)."""
        try:
            self._ee = self.model.compute(self.q).ee_position
        except ValueError:  # non-finite q from a faulty backend: keep the last good position
            pass
        age = self.watchdog.age_s(now_ns)
        self.states += 1
        return RobotState(
            header=make_header(self.next_seq("robot_state")),
            q=self.q.copy(),
            dq=self.dq.copy(),
            ee_position=self._ee.copy(),
            mode=self.mode,
            command_age_s=min(age, NEVER_COMMANDED_AGE_S),
            backend=self.backend.name,
            last_command_stamp_ns=self.last_command_stamp_ns,
            last_body_parts_stamp_ns=self.last_body_parts_stamp_ns,
        )

    # -- helpers -------------------------------------------------------------------------
    def _publish(self, state: RobotState | None) -> None:
        if state is not None and self.state_out is not None:
            self.state_out.put(encode(state))

    def _on_fault(self, exc: BackendError) -> None:
        self.faults += 1
        self.mode = "fault"
        text = str(exc)
        if text != self._fault:
            log.error("robot_bridge: backend fault: %s", text)
            self._fault = text
