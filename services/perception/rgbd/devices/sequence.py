"""The ``recording`` device: an RGB-D sequence directory, written and played back."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from ...deproject import Intrinsics
from ...sources.base import Clock, FrameError, SourceError
from ..frame import RgbdFrame
from .base import RgbdDevice

__all__ = ["SEQUENCE_FORMAT", "SequenceDevice", "write_sequence"]

SEQUENCE_FORMAT = "hcbf-rgbd-sequence-1"


def write_sequence(
    path: str | Path,
    frames: Iterable[tuple[float, np.ndarray, np.ndarray]],
    intrinsics: Any,
    depth_scale: float = 0.001,
    fps: float = 30.0,
) -> Path:
    """Write an RGB-D sequence directory: ``[(t_s, rgb uint8 (H,W,3), depth_m (H,W)), ...]``.

    Layout::

        sequence.json   {"format": "hcbf-rgbd-sequence-1", "intrinsics": {fx, fy, cx, cy,
                         width, height}, "depth_scale": 0.001, "fps": 30,
                         "frames": [{"t": 0.0, "color": "color/000000.png",
                                     "depth": "depth/000000.png"}, ...]}
        color/*.png     8-bit colour (PNG's usual RGB order)
        depth/*.png     16-bit depth, metres = value * depth_scale, 0 = no depth

    ``t`` is the capture time in seconds (non-decreasing). NaN / negative depths become 0.
    """
    import cv2

    root = Path(path)
    (root / "color").mkdir(parents=True, exist_ok=True)
    (root / "depth").mkdir(parents=True, exist_ok=True)
    entries = []
    for i, (t, rgb, depth) in enumerate(frames):
        cname, dname = f"color/{i:06d}.png", f"depth/{i:06d}.png"
        if not cv2.imwrite(str(root / cname), cv2.cvtColor(np.asarray(rgb, dtype=np.uint8), cv2.COLOR_RGB2BGR)):
            raise OSError(f"cannot write {root / cname}")
        d = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
        raw = np.clip(np.round(d / depth_scale), 0, 65535).astype(np.uint16)
        if not cv2.imwrite(str(root / dname), raw):
            raise OSError(f"cannot write {root / dname}")
        entries.append({"t": float(t), "color": cname, "depth": dname})
    doc = {"format": SEQUENCE_FORMAT, "intrinsics": intrinsics.as_dict(), "depth_scale": depth_scale, "fps": fps,
           "frames": entries}
    (root / "sequence.json").write_text(json.dumps(doc, indent=1), encoding="utf-8")
    return root


class SequenceDevice(RgbdDevice):
    """A recorded RGB-D sequence (:func:`write_sequence`) played back.

    ``realtime``: frame ``i`` is due ``t_i - t_0`` after the first read and stamped with the
    clock when delivered (like the ``replay`` source); otherwise each read returns the next
    frame at once, stamped ``start + (t_i - t_0)``. At the end: ``None`` for ever (the camera
    "stopped"), unless ``loop``.
    """

    name = "recording"

    def __init__(self, path: str | Path, *, loop: bool = False, realtime: bool = True,
                 clock: Clock = time.time_ns) -> None:
        self.path = Path(path)
        f = self.path / "sequence.json" if self.path.is_dir() else self.path
        try:
            doc = json.loads(f.read_text(encoding="utf-8"))
        except FileNotFoundError:
            raise SourceError(f"camera.recording_path: no RGB-D sequence at {str(self.path)!r} "
                              "(a directory with sequence.json)") from None
        except (OSError, json.JSONDecodeError) as exc:
            raise SourceError(f"camera.recording_path: cannot read {str(f)!r}: {exc}") from None
        if not isinstance(doc, dict) or not isinstance(doc.get("frames"), list) or not doc["frames"]:
            raise SourceError(f"camera.recording_path: {str(f)!r} has no frames")
        self.root = f.parent
        try:
            self.intrinsics = Intrinsics.from_dict(doc.get("intrinsics") or {})
        except ValueError as exc:
            raise SourceError(f"camera.recording_path: {str(f)!r}: {exc}") from None
        self.depth_scale = float(doc.get("depth_scale", 0.001))
        if not (math.isfinite(self.depth_scale) and self.depth_scale > 0):
            raise SourceError(f"camera.recording_path: {str(f)!r}: depth_scale must be > 0")
        self.entries = doc["frames"]
        ts = []
        for i, e in enumerate(self.entries):
            if not isinstance(e, dict) or not {"t", "color", "depth"} <= set(e):
                raise SourceError(f"camera.recording_path: {str(f)!r} frames[{i}] needs t, color, depth")
            ts.append(float(e["t"]))
        self.t = np.array(ts) - ts[0]
        if np.any(np.diff(self.t) < 0):
            raise SourceError(f"camera.recording_path: {str(f)!r}: frame times must not decrease")
        self._fps = float(doc.get("fps", 0.0)) or ((len(ts) - 1) / self.t[-1] if self.t[-1] > 0 else 30.0)
        self.loop = loop
        self.realtime = realtime
        self.clock = clock
        self._next = 0
        self._base_ns: int | None = None
        self._period = float(self.t[-1]) + 1.0 / self._fps
        self.delivered = 0
        self.finished = False

    def _load(self, i: int, stamp_ns: int) -> RgbdFrame:
        import cv2

        e = self.entries[i]
        bgr = cv2.imread(str(self.root / e["color"]), cv2.IMREAD_COLOR)
        raw = cv2.imread(str(self.root / e["depth"]), cv2.IMREAD_UNCHANGED)
        if bgr is None or raw is None:
            raise FrameError(f"frame {i}: cannot read {e['color'] if bgr is None else e['depth']}")
        if raw.ndim != 2:
            raise FrameError(f"frame {i}: depth image must be single-channel 16-bit, got shape {raw.shape}")
        depth = raw.astype(np.float32) * np.float32(self.depth_scale)
        return RgbdFrame(stamp_ns, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), depth, self.intrinsics)

    def read(self, timeout_s: float) -> RgbdFrame | None:
        n = len(self.entries)
        if self._next >= n:
            if not self.loop:
                self.finished = True
                if timeout_s > 0:
                    time.sleep(min(timeout_s, 0.05))
                return None
            self._next = 0
            if self._base_ns is not None:
                self._base_ns += int(self._period * 1e9)
        i = self._next
        now = self.clock()
        if self._base_ns is None:
            self._base_ns = now
        due = self._base_ns + int(self.t[i] * 1e9)
        if self.realtime:
            wait = (due - now) / 1e9
            if wait > timeout_s:
                if timeout_s > 0:
                    time.sleep(timeout_s)
                return None
            if wait > 0:
                time.sleep(wait)
            stamp = self.clock()
        else:
            stamp = due
        self._next += 1
        self.delivered += 1
        return self._load(i, stamp)

    @property
    def fps(self) -> float:
        return self._fps

    @property
    def detail(self) -> str:
        state = "finished" if self.finished else f"frame {self._next}/{len(self.entries)}"
        return f"recording {self.path.name} ({self.intrinsics.width}x{self.intrinsics.height}, {state})"
