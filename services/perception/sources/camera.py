"""A camera-backed body-part source: grab and process in a worker thread, ``read`` hands over.

Threading: with ``threaded=True`` (the service) a worker thread grabs and processes frames
and :meth:`CameraSource.read` only hands over the newest result (the pose model takes ~30 ms,
longer than the 60 Hz service period); with ``threaded=False`` (tests, benchmarks) ``read``
grabs and processes one frame itself. A camera that stops delivering makes ``read`` return
``None`` (the service goes stale); device errors and bad frames (:class:`FrameError`) are
counted and raised from ``read`` once each (the service logs them), never published.
"""

from __future__ import annotations

import threading
import time
from abc import abstractmethod
from typing import Any

from shared.wire import DEFAULT_FRAME, BodyParts, RobotState

from .base import BodyPartSource, Clock, FrameError, SourceError

__all__ = ["CameraSource"]


class CameraSource(BodyPartSource):
    """A camera-backed source: grab + process in a worker thread, ``read`` hands over results.

    Subclasses implement ``_open()``, ``_grab(timeout_s)`` (an item or ``None``),
    ``_process(item)`` (update the tracker; raise ``FrameError`` for a bad item),
    ``_output(publish_ns)`` (the body parts, in ``self.frame``) and ``_close()``.
    """

    def __init__(self, clock: Clock = time.time_ns, *, frame: str = DEFAULT_FRAME, threaded: bool = True,
                 grab_timeout_s: float = 0.5) -> None:
        super().__init__(clock, frame=frame)
        self.threaded = threaded
        self.grab_timeout_s = grab_timeout_s
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._new = False
        self._pending_error: BaseException | None = None
        self.frames_in = 0
        self.frames_processed = 0
        self.frame_errors = 0
        self.device_errors = 0
        self.last_error = ""
        self.last_capture_ns: int | None = None
        self._started = False
        self._fps_window: list[float] = []

    # -- subclass hooks ----------------------------------------------------------------
    @abstractmethod
    def _open(self) -> None: ...

    @abstractmethod
    def _grab(self, timeout_s: float) -> Any: ...

    @abstractmethod
    def _process(self, item: Any) -> None: ...

    @abstractmethod
    def _output(self, publish_ns: int) -> BodyParts: ...

    def _close(self) -> None:  # noqa: B027
        pass

    # -- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        if self._started:
            return
        self._open()
        self._started = True
        if self.threaded:
            self._stop.clear()
            self._thread = threading.Thread(target=self._worker, name=f"hcbf-{self.name}-camera", daemon=True)
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        thread, self._thread = self._thread, None
        if thread is not None:
            thread.join(timeout=5.0)
        if self._started:
            self._started = False
            self._close()

    def _step(self, timeout_s: float) -> bool:
        """Grab and process one item; True when the tracker got a new frame."""
        try:
            item = self._grab(timeout_s)
        except FrameError as exc:
            self._record(exc, frame=True)
            return False
        except Exception as exc:  # a device error: counted, the loop goes on
            self._record(exc, frame=False)
            if self.threaded:
                self._stop.wait(0.05)
            return False
        if item is None:
            return False
        self.frames_in += 1
        try:
            with self._lock:
                self._process(item)
                self._new = True
                self.frames_processed += 1
                now = time.monotonic()
                self._fps_window = [t for t in self._fps_window if now - t < 2.0] + [now]
        except FrameError as exc:
            self._record(exc, frame=True)
            return False
        except Exception as exc:
            self._record(exc, frame=True)
            return False
        return True

    def _record(self, exc: BaseException, frame: bool) -> None:
        with self._lock:
            if frame:
                self.frame_errors += 1
            else:
                self.device_errors += 1
            self.last_error = f"{type(exc).__name__}: {exc}"
            self._pending_error = exc

    def _worker(self) -> None:
        while not self._stop.is_set():
            self._step(self.grab_timeout_s)

    def read(self, now_ns: int, robot_state: RobotState | None) -> BodyParts | None:
        if not self._started:
            raise SourceError(f"source {self.name!r} read before start()")
        if not self.threaded:
            self._step(0.0)
        with self._lock:
            if not self._new:
                err, self._pending_error = self._pending_error, None
                if err is not None:
                    raise err
                return None
            self._new = False
            self._pending_error = None
            return self._output(self.clock())

    @property
    def measured_fps(self) -> float:
        w = self._fps_window
        return (len(w) - 1) / (w[-1] - w[0]) if len(w) > 1 and w[-1] > w[0] else 0.0

    def _counts(self) -> str:
        parts = [f"{self.frames_processed} frames", f"{self.measured_fps:.1f} fps"]
        if self.frame_errors:
            parts.append(f"{self.frame_errors} bad frames")
        if self.device_errors:
            parts.append(f"{self.device_errors} device errors")
        if self.last_error and (self.frame_errors or self.device_errors):
            parts.append(f"last: {self.last_error[:200]}")
        return ", ".join(parts)
