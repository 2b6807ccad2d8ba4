"""``sim``: a simulated person from a scenario file (or a built-in easy/medium/hard).

Each obstacle of the scenario is one body part (name, radius, priority from the scenario)
moving with its motion model (``shared.motion``); the spring-damper of the paper's Eq. 17
chases the end effector, taken from the newest ``RobotState.ee_position``.

Time: the scenario clock advances by the real elapsed time between reads (the service's
``now_ns``), and only while the control loop is closed: a robot state is known and it reports
an applied command (``last_command_stamp_ns`` set: the safety service is running). Until then
the person holds still at the scenario's start positions (velocity 0), and the scenario
"starts" when the first command reaches the robot, as in the in-process runs, where the filter
acts from the first step. (Started together, the bridge publishes states at once while the
safety service still warms up: a person moving then would walk into an arm nobody commands,
seen on a slow machine as 2-3 cm of "violation" before the first safety cycle.) The elapsed
time is integrated in substeps of at most the scenario's ``dt`` (10 ms for the built-ins), so
the Euler integration of the spring-damper behaves the same whatever the service rate, and a
gap longer than ``max_gap_s`` (a suspended process) is cut to it, so the person never leaps.

Models are stepped with ``step(t_end, h, ee)`` where ``t_end`` is the scenario time at the
end of the substep: the time-parametrised models (linear, waypoints) then give their
position *at* that time, consistent with the spring-damper, which integrates up to it.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from services.scenario import Scenario, ScenarioError, load_scenario
from shared.wire import DEFAULT_FRAME, BodyParts, RobotState

from .base import BodyPartSource, Clock, SourceError, spheres

__all__ = ["SimPersonSource"]


class SimPersonSource(BodyPartSource):
    """A simulated person: the obstacles of a scenario, as one tracked person (track id 0)."""

    name = "sim"

    def __init__(
        self,
        scenario: str | Path | Scenario = "hard",
        seed: int = 0,
        *,
        clock: Clock = time.time_ns,
        frame: str = DEFAULT_FRAME,
        max_gap_s: float = 1.0,
    ) -> None:
        super().__init__(clock, frame=frame)
        if isinstance(scenario, Scenario):
            self.scenario = scenario
        else:
            try:
                self.scenario = load_scenario(scenario, seed)
            except (ScenarioError, OSError) as exc:
                raise SourceError(f"scenario {str(scenario)!r}: {exc}") from exc
        if not self.scenario.obstacles:
            raise SourceError(f"scenario {self.scenario.name!r} has no obstacles: nothing to simulate")
        self.max_step_s = float(self.scenario.dt)
        self.max_gap_s = float(max_gap_s)
        self.names = [o.name for o in self.scenario.obstacles]
        self.radii = np.array([o.radius for o in self.scenario.obstacles], dtype=np.float64)
        self.priorities = np.array([o.priority for o in self.scenario.obstacles], dtype=np.int64)
        self.models = self.scenario.make_motions()
        self.t = 0.0  # scenario time, s
        self.positions = np.array([self._position_now(m) for m in self.models], dtype=np.float64)
        self.velocities = np.zeros_like(self.positions)
        self.reads = 0
        self._last_ns: int | None = None
        self._holding = True

    def _position_now(self, model) -> np.ndarray:
        """Where ``model`` is at ``self.t`` without advancing it."""
        pos = getattr(model, "position", None)  # stateful models (spring-damper) keep it
        if pos is not None:
            return np.array(pos, dtype=np.float64)
        return np.asarray(model.step(self.t, 0.0, None)[0], dtype=np.float64)

    def advance(self, dt: float, ee: np.ndarray) -> None:
        """Move every part by ``dt`` seconds of scenario time towards/with ``ee``."""
        dt = min(float(dt), self.max_gap_s)
        if dt <= 0.0:
            return
        n = max(1, int(np.ceil(dt / self.max_step_s - 1e-9)))
        h = dt / n
        for _ in range(n):
            t_end = self.t + h
            states = [m.step(t_end, h, ee) for m in self.models]
            self.t = t_end
        self.positions = np.array([s[0] for s in states], dtype=np.float64)
        self.velocities = np.array([s[1] for s in states], dtype=np.float64)

    def read(self, now_ns: int, robot_state: RobotState | None) -> BodyParts:
        last, self._last_ns = self._last_ns, now_ns
        self.reads += 1
        if robot_state is None or not robot_state.last_command_stamp_ns:
            self._holding = True
            self.velocities = np.zeros_like(self.positions)
        else:
            self._holding = False
            if last is not None:
                self.advance((now_ns - last) / 1e9, robot_state.ee_position)
        return spheres(
            self.clock(), self.names, self.positions.copy(), self.velocities.copy(), self.radii, self.priorities,
            frame=self.frame,
        )

    @property
    def detail(self) -> str:
        what = "waiting for a commanded robot (holding still)" if self._holding else f"t={self.t:.1f} s"
        return (
            f"simulated person, scenario {self.scenario.name} (seed {self.scenario.seed}), "
            f"{len(self.names)} parts, {what}"
        )
