"""Separation that covers the whole reaction time (ISO 13855 / ISO/TS 15066 style).

A body part measured at time ``t_s`` is used by a command that acts until ``t_a``; the reaction
time ``T_r = t_a - t_s`` is the data's age on arrival at the filter plus the filter, the transport
to the bridge and one bridge period. Meanwhile the person may have moved. For each part the
filter therefore uses (wave 2 decision)::

    p' = p + clip_norm(v, v_h) T_r            extrapolated with the tracked velocity
    R' = R + v_h T_r                          inflated by the approach speed over T_r

with the approach speed ``v_h`` of ISO 13855 (2.0 m/s hands and arms, 1.6 m/s otherwise,
configurable per part). The margin grows continuously with age (no step at any age); beyond a
maximum age the safety service stops instead. Braking is not part of the margin: the barrier
accounts for what the robot does after the command. With ideal perception (``T_r = 0``) nothing
changes, which keeps the paper's experiments exact.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.safety import kernels
from shared.config_fields import bounded, check_bounds
from shared.robot.kernels import plain

#: ISO 13855 approach speeds (m/s).
BODY_APPROACH_SPEED = 1.6
HAND_APPROACH_SPEED = 2.0
#: Parts whose name contains one of these (case-insensitive) move like hands and arms.
HAND_PARTS = ("hand", "wrist", "finger", "thumb", "forearm", "elbow", "arm")


@dataclass
class SeparationConfig:
    body_speed: float = bounded(BODY_APPROACH_SPEED, gt=0.0, unit="m/s")
    hand_speed: float = bounded(HAND_APPROACH_SPEED, gt=0.0, unit="m/s")
    hand_parts: list[str] = field(default_factory=lambda: list(HAND_PARTS))
    #: Per-part speed overrides {name: m/s}, checked before the name patterns.
    part_speeds: dict[str, float] = bounded(default_factory=dict, gt=0.0, unit="m/s")

    def validate(self) -> None:
        check_bounds(self)  # also when built without the config loader

    def speeds(self, names: list[str]) -> np.ndarray:
        """Approach speed ``v_h`` of each named part (m/s)."""
        patterns = [p.lower() for p in self.hand_parts]
        out = np.empty(len(names))
        for i, n in enumerate(names):
            if n in self.part_speeds:
                out[i] = float(self.part_speeds[n])
            else:
                out[i] = self.hand_speed if any(p in n.lower() for p in patterns) else self.body_speed
        return out


def separate(
    positions: np.ndarray,
    velocities: np.ndarray,
    radii: np.ndarray,
    reaction_s: np.ndarray | float,
    speeds: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(positions', radii', margins)`` for reaction times ``reaction_s`` (per part or one)."""
    P = np.asarray(positions, dtype=float).reshape(-1, 3)
    k = P.shape[0]
    T = np.broadcast_to(np.maximum(np.asarray(reaction_s, dtype=float), 0.0), (k,))
    vh = np.asarray(speeds, dtype=float).reshape(k)
    V = np.asarray(velocities, dtype=float).reshape(k, 3)
    norm = np.linalg.norm(V, axis=1)
    scale = np.where(norm > vh, vh / np.where(norm > 0, norm, 1.0), 1.0)
    margins = vh * T
    return P + (V * scale[:, None]) * T[:, None], np.asarray(radii, dtype=float) + margins, margins


def separate_checked(
    positions: np.ndarray,
    velocities: np.ndarray,
    radii: np.ndarray,
    reaction_s: np.ndarray,
    speeds: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """:func:`separate` and whether its outputs are known to be finite with radii >= 0: one
    compiled pass (``kernels.separation``, the same numbers) for writable C-contiguous float64
    ``(k, 3)`` and ``(k,)`` arrays (a decoded message's, per-part reaction times: the service's
    cycle), else :func:`separate` with ``False`` (unchecked: the caller checks)."""
    k = positions.shape[0] if type(positions) is np.ndarray else -1
    if (kernels.ENABLED and k >= 0 and plain(positions, (k, 3)) and plain(velocities, (k, 3))
            and plain(radii, (k,)) and plain(reaction_s, (k,)) and plain(speeds, (k,))):
        out_p, out_r, out_m = np.empty((k, 3)), np.empty(k), np.empty(k)
        ok = bool(kernels.separation(positions, velocities, radii, reaction_s, speeds, out_p, out_r, out_m))
        return out_p, out_r, out_m, ok
    return (*separate(positions, velocities, radii, reaction_s, speeds), False)

