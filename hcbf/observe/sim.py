"""``hcbf sim --rerun OUT.rrd``: the in-process loop written through the monitor's logger.

:class:`SimRerunRecorder` is an ``on_step`` callback for :func:`hcbf.sim.run_simulation`; each
step (a :class:`hcbf.sim.StepRecord`) becomes the same calls the monitor makes for the bus
messages (robot state, body parts, qdot_perf, qdot_safe, safety status), on the timeline
``time`` as a duration since the start of the run::

    with SimRerunRecorder("run.rrd", model=model) as rec:
        run_simulation(scenario, "hcbf", on_step=rec, model=model)
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from shared.robot.model import RobotModel

from services.monitor.rerun_log import CellLogger, open_stream

__all__ = ["SimRerunRecorder"]


class SimRerunRecorder:
    """Callable ``on_step(StepRecord)`` writing a rerun recording of the run."""

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        model: RobotModel | None = None,
        scene_hz: float = 25.0,
        epsilon: float = 0.0,
        mode: str = "hcbf",
        recording_id: str | None = None,
    ) -> None:
        self.path = Path(path)
        self.mode = mode
        self.stream = open_stream(save=self.path, recording_id=recording_id or f"hcbf-sim-{self.path.stem}")
        # A model of its own: the logger's kinematics must not disturb the loop's Pinocchio data.
        own = RobotModel(model.urdf_path, geometry=model.geometry) if model is not None else RobotModel()
        self.logger = CellLogger(self.stream, model=own, time_kind="duration", scene_hz=scene_hz, epsilon=epsilon)
        self.steps = 0
        self._closed = False

    def __call__(self, rec) -> None:  # rec: hcbf.sim.StepRecord
        t_ns = int(round(rec.t * 1e9))
        lg = self.logger
        obs = rec.obstacles
        lg.robot_state(t_ns, rec.q, ee=rec.ee)
        lg.body_parts(t_ns, obs.names, obs.positions, obs.velocities, obs.radii, obs.priorities)
        lg.command(t_ns, "controller", rec.qdot_perf, p_des=rec.p_des)
        lg.command(t_ns, "safety", rec.qdot_safe)
        result = rec.result
        min_h = result.min_h_per_obstacle() if len(obs.names) else np.zeros(0)
        lg.safety_status(
            t_ns,
            result.status,
            deltas={int(k): float(v) for k, v in result.deltas.items()},
            min_h={n: float(v) for n, v in zip(obs.names, np.asarray(min_h).tolist())},
            solve_us=result.solve_us,
            iterations=result.iterations,
            mode=self.mode,
            margins={n: float(v) for n, v in zip(obs.names, np.asarray(rec.margins).tolist())},
        )
        self.steps += 1
        if lg.pending() > 20000:
            lg.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.logger.close()

    def __enter__(self) -> SimRerunRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
