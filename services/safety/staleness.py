"""What the safety service does with old or missing inputs (pure policy, no transport).

* **Robot state** older than ``robot_state_s`` (or never received): controlled stop. The filter
  cannot place the robot, so the only safe command is zero velocity (the bridge ramps down
  within the acceleration limit).
* **Body parts**: each part's age is the message age (source timestamp to now) plus the part's
  own ``ages_s`` (time since perception last measured it). Its *reaction time* is that age plus
  ``command_latency_s`` (filter + transport to the bridge + one bridge period): the age of the
  data when the command acts. ``services.safety.separation`` extrapolates and inflates every
  part by it, continuously (no step at any age). ``body_parts_soft_s`` only sets when the input
  is *reported* stale. Beyond ``body_parts_hard_s`` (or when no body parts ever arrived and they
  are required) the command is a controlled stop.
* **qdot_perf** older than ``qdot_perf_s``: treated as zero task velocity; avoidance goes on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from shared.config_fields import bounded
from shared.reason import Reason
from shared.wire import StopKind


@dataclass
class StalenessConfig:
    robot_state_s: float = bounded(0.05, gt=0.0, unit="s")
    qdot_perf_s: float = bounded(0.1, gt=0.0, unit="s")
    #: Body parts older than this are reported stale (the margin grows continuously anyway).
    body_parts_soft_s: float = bounded(0.1, gt=0.0, unit="s")
    body_parts_hard_s: float = bounded(0.5, gt=0.0, unit="s")
    #: Time from the filter's inputs to the command acting on the arm: filter (< 1 ms) +
    #: transport to the bridge (p99 ~5 ms measured, README) + one 1 kHz bridge period, rounded up.
    command_latency_s: float = bounded(0.008, ge=0.0, le=1.0, unit="s")
    #: Stop until perception has delivered at least once (no person data = unknown risk).
    require_body_parts: bool = True

    def validate(self) -> None:
        if self.body_parts_hard_s < self.body_parts_soft_s:
            raise ValueError("body_parts_hard_s must be >= body_parts_soft_s")


@dataclass
class Assessment:
    """The outcome of the policy for one cycle."""

    stop_reason: Reason[StopKind] | None  # None = go on filtering
    zero_task: bool  # qdot_perf stale or missing: use zero task velocity
    reaction_s: np.ndarray  # (k,) s: age of each part's data when the command acts
    stale: dict[str, bool]


def assess(
    config: StalenessConfig,
    state_age_s: float,
    perf_age_s: float,
    parts_age_s: float,
    part_ages_s: np.ndarray,
    part_names: list[str],
    have_parts: bool,
) -> Assessment:
    """Apply the policy. Ages are in seconds (``inf`` when never received)."""
    k = len(part_names)
    margin = np.zeros(k)  # no parts used: no reaction time
    stale = {
        "robot_state": not state_age_s <= config.robot_state_s,
        "qdot_perf": not perf_age_s <= config.qdot_perf_s,
        "body_parts": have_parts and not parts_age_s <= config.body_parts_soft_s,
    }
    if stale["robot_state"]:
        if not np.isfinite(state_age_s):
            return Assessment(Reason(StopKind.ROBOT_STATE_MISSING), True, margin, stale)
        return Assessment(Reason.noted(StopKind.ROBOT_STATE_STALE, f"{state_age_s:.3f} s"), True, margin, stale)
    if not have_parts:
        if config.require_body_parts:
            stale["body_parts"] = True
            return Assessment(Reason(StopKind.NO_BODY_PARTS), stale["qdot_perf"], margin, stale)
        return Assessment(None, stale["qdot_perf"], margin, stale)
    ages = parts_age_s + np.asarray(part_ages_s, dtype=float)
    if k and ages.max() > config.body_parts_hard_s or (k == 0 and parts_age_s > config.body_parts_hard_s):
        worst = float(ages.max()) if k else parts_age_s
        return Assessment(Reason.noted(StopKind.BODY_PARTS_STALE, f"{worst:.3f} s"), stale["qdot_perf"], margin, stale)
    if (ages > config.body_parts_soft_s).any():
        stale["body_parts"] = True
    return Assessment(None, stale["qdot_perf"], ages + config.command_latency_s, stale)
