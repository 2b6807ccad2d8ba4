"""The interface every RGB-D device (camera driver or recording) implements."""

from __future__ import annotations

from abc import ABC, abstractmethod

from ..frame import RgbdFrame

__all__ = ["RgbdDevice"]


class RgbdDevice(ABC):
    """Where RGB-D frames come from. ``start()``, ``read(timeout_s)`` repeatedly, ``close()``."""

    name = "device"

    def start(self) -> None:  # noqa: B027 - optional hook
        """Open the device (raise :class:`SourceError` if it cannot be opened)."""

    @abstractmethod
    def read(self, timeout_s: float) -> RgbdFrame | None:
        """The next frame, waiting at most ``timeout_s``; ``None`` if none came in time."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release the device; idempotent."""

    @property
    def fps(self) -> float:
        return 0.0

    @property
    def detail(self) -> str:
        return self.name
