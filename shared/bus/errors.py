"""The one error of the bus package."""

from __future__ import annotations

__all__ = ["BusError"]


class BusError(RuntimeError):
    """The session could not be opened (no router within the timeout, cancelled, bad config)."""
