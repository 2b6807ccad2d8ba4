"""What the safety service does with old or missing inputs (pure policy, no transport).

* **Robot state** older than ``robot_state_s`` (or never received): controlled stop. The filter
  cannot place the robot, so the only safe command is zero velocity (the bridge ramps down
  within the acceleration limit).
* **Body parts**: each part's age is the message age (source timestamp to now) plus the part's
  own ``ages_s`` (time since perception last measured it). Beyond ``body_parts_soft_s`` a part's
  radius grows by the ISO 13855 approach speed times its age (1.6 m/s for the body, 2.0 m/s
  for hands and arms): wherever the person moved meanwhile, they are still inside the sphere.
  Beyond ``body_parts_hard_s`` (or when no body parts ever arrived and they are required) the
  command is a controlled stop.
* **qdot_perf** older than ``qdot_perf_s``: treated as zero task velocity; avoidance goes on.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: ISO 13855 approach speeds (m/s).
BODY_APPROACH_SPEED = 1.6
HAND_APPROACH_SPEED = 2.0


@dataclass
class StalenessConfig:
    robot_state_s: float = 0.05
    qdot_perf_s: float = 0.1
    body_parts_soft_s: float = 0.1
    body_parts_hard_s: float = 0.5
    body_speed: float = BODY_APPROACH_SPEED
    hand_speed: float = HAND_APPROACH_SPEED
    #: A part whose name contains one of these (case-insensitive) uses ``hand_speed``.
    hand_parts: list[str] = field(default_factory=lambda: ["hand", "wrist", "finger", "thumb", "forearm", "elbow"])
    #: Stop until perception has delivered at least once (no person data = unknown risk).
    require_body_parts: bool = True

    def validate(self) -> None:
        for name in ("robot_state_s", "qdot_perf_s", "body_parts_soft_s", "body_parts_hard_s", "body_speed", "hand_speed"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise ValueError(f"{name} must be > 0, got {value}")
        if self.body_parts_hard_s < self.body_parts_soft_s:
            raise ValueError("body_parts_hard_s must be >= body_parts_soft_s")


@dataclass
class Assessment:
    """The outcome of the policy for one cycle."""

    stop_reason: str  # "" = go on filtering
    zero_task: bool  # qdot_perf stale or missing: use zero task velocity
    radius_margin: np.ndarray  # (k,) m added to each body part's radius
    stale: dict[str, bool]


def approach_speeds(names: list[str], config: StalenessConfig) -> np.ndarray:
    patterns = [p.lower() for p in config.hand_parts]
    return np.array(
        [config.hand_speed if any(p in n.lower() for p in patterns) else config.body_speed for n in names]
    )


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
    margin = np.zeros(k)
    stale = {
        "robot_state": not state_age_s <= config.robot_state_s,
        "qdot_perf": not perf_age_s <= config.qdot_perf_s,
        "body_parts": have_parts and not parts_age_s <= config.body_parts_soft_s,
    }
    if stale["robot_state"]:
        reason = "robot state missing" if not np.isfinite(state_age_s) else f"robot state stale ({state_age_s:.3f} s)"
        return Assessment(reason, True, margin, stale)
    if not have_parts:
        if config.require_body_parts:
            stale["body_parts"] = True
            return Assessment("no body parts received yet", stale["qdot_perf"], margin, stale)
        return Assessment("", stale["qdot_perf"], margin, stale)
    ages = parts_age_s + np.asarray(part_ages_s, dtype=float)
    if k and ages.max() > config.body_parts_hard_s or (k == 0 and parts_age_s > config.body_parts_hard_s):
        worst = float(ages.max()) if k else parts_age_s
        return Assessment(f"body parts stale ({worst:.3f} s)", stale["qdot_perf"], margin, stale)
    old = ages > config.body_parts_soft_s
    if old.any():
        stale["body_parts"] = True
        margin = np.where(old, approach_speeds(part_names, config) * ages, 0.0)
    return Assessment("", stale["qdot_perf"], margin, stale)
