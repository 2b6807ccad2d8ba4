"""Buffers of samples sent to rerun as columns (one ``send_columns`` per entity and flush)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class _Series:
    times: list[int] = field(default_factory=list)
    values: list[float] = field(default_factory=list)


class _SceneColumns:
    """Frames of one 3D entity, buffered and sent as columns (one ``send_columns`` per flush).

    Each frame holds ``n`` instances; every field is a per-instance array (or list, for
    strips and labels). Fields that never change are logged once, statically, instead.
    """

    def __init__(self, archetype: Any) -> None:
        self.archetype = archetype
        self.times: list[int] = []
        self.lengths: list[int] = []
        self.fields: dict[str, list[Any]] = {}

    def add(self, t_ns: int, n: int, **fields: Any) -> None:
        self.times.append(int(t_ns))
        self.lengths.append(int(n))
        for name, value in fields.items():
            self.fields.setdefault(name, []).append(value)

    def columns(self) -> Any:
        kwargs: dict[str, Any] = {}
        for name, parts in self.fields.items():
            if name in ("strips", "labels"):
                kwargs[name] = [x for part in parts for x in part]
            else:
                kwargs[name] = np.concatenate([np.asarray(part) for part in parts])
        return self.archetype.columns(**kwargs).partition(self.lengths)

    def clear(self) -> None:
        self.times.clear()
        self.lengths.clear()
        self.fields.clear()
