"""Median / p99 / max of a sample: the one summary the benchmarks, ``hcbf up``, the monitor
and ``hcbf replay`` report (NaN with ``samples: 0`` when there is nothing to summarise)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np


def sample_summary(values: Iterable[float], scale: float = 1.0) -> dict[str, float]:
    """``{"median", "p99", "max", "samples"}`` of ``values * scale``."""
    arr = np.asarray(list(values), dtype=float) * scale
    if arr.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"), "samples": 0}
    return {
        "median": float(np.median(arr)),
        "p99": float(np.percentile(arr, 99)),
        "max": float(arr.max()),
        "samples": int(arr.size),
    }
