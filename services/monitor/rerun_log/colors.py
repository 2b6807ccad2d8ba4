"""The monitor's colours: priority levels, barrier values, commands and the arm."""

from __future__ import annotations

import numpy as np

__all__ = ["h_colors", "priority_color"]

#: Priority level -> colour (0 red, 1 blue, 2 green as in the paper's figures), then a cycle.
_PRIORITY_COLORS = [
    (230, 40, 40),
    (40, 100, 235),
    (40, 180, 70),
    (235, 150, 30),
    (160, 70, 210),
    (0, 170, 170),
    (200, 200, 60),
    (240, 110, 180),
]
_PERF_COLOR = (255, 150, 30)
_SAFE_COLOR = (30, 120, 255)
_ARM_COLOR = (180, 180, 190)


def priority_color(level: int) -> tuple[int, int, int]:
    return _PRIORITY_COLORS[int(level) % len(_PRIORITY_COLORS)]


def h_colors(h: np.ndarray, h_safe: float) -> np.ndarray:
    """RGB (uint8, (m, 3)) per barrier value: red at h <= 0, yellow at h_safe / 2, green >= h_safe."""
    h = np.asarray(h, dtype=float)
    x = np.clip(np.where(np.isfinite(h), h, h_safe) / max(h_safe, 1e-9), 0.0, 1.0)
    red = np.where(x < 0.5, 1.0, 2.0 * (1.0 - x))
    green = np.where(x < 0.5, 2.0 * x, 1.0)
    rgb = np.stack([red, green * 0.8, np.full_like(x, 0.1)], axis=-1)
    return (rgb * 255).astype(np.uint8)
