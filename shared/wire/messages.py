"""Message dataclasses: what travels on the bus, defined once.

The classes here are plain records; they do not validate on construction (so building one in
a 1 kHz loop stays cheap). Each field is declared once, with its wire kind
(:mod:`shared.wire.kinds`: type, shape, range, choices); :mod:`shared.wire.codec` derives the
checks from these, on *both* sides: ``encode`` refuses to put a bad message on the wire and
``decode`` refuses to hand a bad one to a service. ``codec.validate(msg)`` runs the same checks
without encoding.

Conventions shared by all messages:

* Every message starts with a :class:`Header` (schema version, source time stamp, per-publisher
  sequence number, frame). Use :func:`make_header` to fill it.
* Vectors are ``numpy`` ``float64`` arrays (integer arrays are ``int64``); decoded messages
  always hold arrays of exactly the documented shape and dtype. Lists are accepted when
  encoding.
* Units: metres, seconds, radians, m/s, rad/s. Positions and velocities are expressed in
  ``header.frame`` (default ``"base"``, the robot base frame).
* Time stamps are integers in nanoseconds of the ``time.time_ns()`` clock; ``0`` means "none".
* Messages compare equal (``==``) field by field, arrays by shape and value; they are
  unhashable because they are mutable.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from .kinds import (
    MAX_KEY_LEN,
    MAX_TEXT_LEN,
    Bool,
    By,
    Float,
    FloatRows,
    FloatVec,
    Int,
    IntVec,
    Map,
    Size,
    Str,
    StrList,
    wire,
)
from .statuses import RobotMode, Status

__all__ = [
    "SCHEMA_VERSION",
    "DEFAULT_FRAME",
    "STATUSES",
    "COMMAND_SOURCES",
    "ROBOT_MODES",
    "SAFETY_MODES",
    "NEVER_COMMANDED_AGE_S",
    "MAX_PARTS",
    "MAX_KEYPOINTS",
    "MAX_JOINTS",
    "MAX_PRIORITY",
    "Header",
    "make_header",
    "Message",
    "BodyParts",
    "JointVelocityCommand",
    "RobotState",
    "SafetyStatus",
    "PerceptionStatus",
    "RecoverRequest",
    "MESSAGE_TYPES",
]

#: Version of the wire schema written by this code. Any change to a field (name, type, unit,
#: meaning, range) is a new version; see docs/wire.md for the policy.
SCHEMA_VERSION: int = 2

#: Frame used when none is given: the robot base frame.
DEFAULT_FRAME: str = "base"

#: Outcome of one safety-filter cycle (``JointVelocityCommand.status`` from safety and
#: ``SafetyStatus.status``): the values of :class:`~shared.wire.statuses.Status` (``ok``,
#: ``relaxed``, ``degraded``, ``infeasible``, ``stop``, ``hold``; meanings there).
STATUSES: tuple[str, ...] = tuple(s.value for s in Status)

#: Who produced a joint-velocity command; the controller leaves ``status`` empty.
COMMAND_SOURCES: tuple[str, ...] = ("controller", "safety")

#: ``RobotState.mode``: the values of :class:`~shared.wire.statuses.RobotMode` (``moving``,
#: ``stopping``, ``stopped``, ``fault``: latched, ``hcbf robot recover`` clears it).
ROBOT_MODES: tuple[str, ...] = tuple(m.value for m in RobotMode)

#: Known ``SafetyStatus.mode`` values (informative; the codec accepts any short identifier so a
#: new filter variant does not need a schema change): hierarchical CBF, plain CBF, no filtering.
SAFETY_MODES: tuple[str, ...] = ("hcbf", "cbf", "passthrough")

#: ``RobotState.command_age_s`` before the first command: large but finite, because the wire
#: never carries non-finite numbers.
NEVER_COMMANDED_AGE_S: float = 1e9

#: Size limits: bound the work a hostile or buggy publisher can cause.
MAX_PARTS: int = 256
MAX_KEYPOINTS: int = 256
MAX_JOINTS: int = 32
#: Body-part priorities are 0 (highest, e.g. the head) .. MAX_PRIORITY (lowest).
MAX_PRIORITY: int = 15

# Array sizes and strings shared by several fields (a size's first argument is said in errors).
_XYZ = Size("x, y, z", n=3)
_JOINTS = Size("joints", lo=1, hi=MAX_JOINTS)
_PER_PART = Size("one per part, k = len(names)", like="names")
_NAME = Str()  # 1..MAX_NAME_LEN characters
_TEXT = Str(max_len=MAX_TEXT_LEN, allow_empty=True)  # free text, may be empty
_LONG_KEY = Str(max_len=MAX_KEY_LEN)  # map keys that may be key expressions


@dataclass(frozen=True, slots=True)
class Header:
    """Common header of every message.

    ``stamp_ns`` is when the *data* was produced at the source (``time.time_ns()``), not when
    it was sent, so latency can be measured end to end. ``seq`` counts messages per publisher
    (from 0) so gaps and reordering are visible.
    """

    stamp_ns: int = wire(Int())
    seq: int = wire(Int())
    frame: str = wire(_NAME, default=DEFAULT_FRAME)
    schema: int = SCHEMA_VERSION  # checked first, by the codec (a version it reads), before the type


def make_header(seq: int, frame: str = DEFAULT_FRAME, stamp_ns: int | None = None) -> Header:
    """Header for the current schema version, stamped now unless ``stamp_ns`` is given."""
    return Header(stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns, seq=seq, frame=frame)


def _zeros3() -> np.ndarray:
    return np.zeros(3)


def _empty_points() -> np.ndarray:
    return np.zeros((0, 3))


def _field_equal(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.shape == b.shape and bool(np.array_equal(a, b))
    return bool(a == b)


class Message:
    """Base class of all messages; gives array-aware equality.

    Subclasses set ``TYPE``, the type tag written on the wire.
    """

    __slots__ = ()
    TYPE: ClassVar[str] = ""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        return all(
            _field_equal(getattr(self, f.name), getattr(other, f.name))
            for f in dataclasses.fields(self)  # type: ignore[arg-type]
        )

    __hash__ = None  # type: ignore[assignment]


@dataclass(eq=False, slots=True)
class BodyParts(Message):
    """The person (or people) near the robot, as spheres: what the safety filter avoids.

    One entry per part, ``k`` parts (0 <= k <= MAX_PARTS); all per-part arrays have length
    ``k``. Parts of several people are concatenated and told apart by ``track_ids``.
    ``priorities`` order the constraints (0 = highest, never relaxed, e.g. the head).
    ``ages_s`` say how old each part's last measurement is, so the filter can inflate or drop
    parts that were predicted rather than seen. ``keypoints`` are raw skeleton points for
    visualisation only; the filter ignores them.
    """

    TYPE: ClassVar[str] = "body_parts"

    header: Header
    names: list[str] = wire(StrList(Size(f"at most {MAX_PARTS} parts", hi=MAX_PARTS)))  # (k,), defines k
    #: (k,) person track id; -1 if the source does not track.
    track_ids: np.ndarray = wire(IntVec(_PER_PART, lo=-1))
    positions: np.ndarray = wire(FloatRows(_PER_PART))  # (k, 3) m, sphere centres
    velocities: np.ndarray = wire(FloatRows(_PER_PART))  # (k, 3) m/s
    radii: np.ndarray = wire(FloatVec(_PER_PART, lo=0.0))  # (k,) m
    priorities: np.ndarray = wire(IntVec(_PER_PART, hi=MAX_PRIORITY))  # (k,), 0 = highest
    ages_s: np.ndarray = wire(FloatVec(_PER_PART, lo=0.0))  # (k,) s since the part was last measured
    confidences: np.ndarray = wire(FloatVec(_PER_PART, lo=0.0, hi=1.0))  # (k,)
    keypoints: np.ndarray = wire(  # (K, 3) m
        FloatRows(Size("one per keypoint name", like="keypoint_names")), default_factory=_empty_points
    )
    keypoint_names: list[str] = wire(  # (K,), defines K
        StrList(Size(f"at most {MAX_KEYPOINTS}", hi=MAX_KEYPOINTS)), default_factory=list
    )

    @property
    def k(self) -> int:
        """Number of parts."""
        return len(self.names)

    @property
    def people(self) -> int:
        """Distinct track ids (untracked parts, id -1, count as one person together)."""
        return int(len(np.unique(np.asarray(self.track_ids)))) if self.k else 0


@dataclass(eq=False, slots=True)
class JointVelocityCommand(Message):
    """Joint velocities for the arm: ``qdot_perf`` (controller) or ``qdot_safe`` (safety).

    The same type on both keys so the safety filter is a drop-in stage between controller and
    bridge. The safety filter fills ``status`` and the provenance stamps
    (``body_parts_stamp_ns``, ``state_stamp_ns``, ``perf_seq``: what this command was computed
    from) so the bridge and monitor can measure end-to-end latency; the controller leaves
    ``status`` empty and fills ``p_des``/``pdot_des`` (desired end-effector position/velocity,
    for tracking-error plots).
    """

    TYPE: ClassVar[str] = "joint_velocity_command"

    header: Header
    qdot: np.ndarray = wire(FloatVec(_JOINTS))  # (n,) rad/s
    source: str = wire(Str(COMMAND_SOURCES))
    #: "" from the controller (it claims no safety status), one of STATUSES from safety.
    status: str = wire(Str(By("source", {"controller": ("",), "safety": STATUSES})), default="")
    body_parts_stamp_ns: int = wire(Int(), default=0)  # stamp of the BodyParts used, 0 if none
    state_stamp_ns: int = wire(Int(), default=0)  # stamp of the RobotState used, 0 if none
    perf_seq: int = wire(Int(lo=-1), default=-1)  # seq of the qdot_perf filtered, -1 if none
    p_des: np.ndarray = wire(FloatVec(_XYZ), default_factory=_zeros3)  # (3,) m
    pdot_des: np.ndarray = wire(FloatVec(_XYZ), default_factory=_zeros3)  # (3,) m/s


@dataclass(eq=False, slots=True)
class RobotState(Message):
    """Measured arm state published by the robot bridge.

    ``command_age_s`` is the time since the last applied command (NEVER_COMMANDED_AGE_S before
    the first one) so every subscriber can see the watchdog's view. ``last_body_parts_stamp_ns``
    is copied from the last applied ``qdot_safe`` and closes the latency loop camera -> robot.
    """

    TYPE: ClassVar[str] = "robot_state"

    header: Header
    q: np.ndarray = wire(FloatVec(_JOINTS))  # (n,) rad
    dq: np.ndarray = wire(FloatVec(Size("n = len(q)", like="q")))  # (n,) rad/s
    ee_position: np.ndarray = wire(FloatVec(_XYZ))  # (3,) m
    mode: str = wire(Str(ROBOT_MODES))
    command_age_s: float = wire(Float(lo=0.0), default=NEVER_COMMANDED_AGE_S)  # s
    backend: str = wire(_NAME, default="sim")  # e.g. "sim", "franky", "pylibfranka"
    last_command_stamp_ns: int = wire(Int(), default=0)  # header stamp of the last qdot_safe applied, 0: none
    last_body_parts_stamp_ns: int = wire(Int(), default=0)  # its body_parts_stamp_ns, 0 if none
    #: True when q/dq could not be read from the backend this period: they are the last known
    #: values, not a measurement at ``header.stamp_ns``. Subscribers treat a stale state as missing.
    stale: bool = wire(Bool(), default=False)
    fault: str = wire(_TEXT, default="")  # why the bridge is in mode "fault" ("" otherwise)
    #: Estimated offset (s) of the commanding safety host's clock minus this bridge's clock,
    #: NTP-style from the command and state stamps; 0 before the first command.
    clock_offset_s: float = wire(Float(), default=0.0)


@dataclass(eq=False, slots=True)
class SafetyStatus(Message):
    """Per-cycle diagnostics of the safety filter (for the monitor, logs and evaluations).

    ``deltas`` maps priority level -> relaxation used (0 where strict); ``min_h`` maps body-part
    name -> smallest barrier value over robot spheres (negative = violated); ``stale`` maps
    input name -> whether it is currently stale; ``bad_messages`` counts rejected payloads per
    key or input name.
    """

    TYPE: ClassVar[str] = "safety_status"

    header: Header
    mode: str = wire(_NAME)  # e.g. one of SAFETY_MODES (an open set)
    status: str = wire(Str(STATUSES))
    deltas: dict[int, float] = wire(
        Map(Int(hi=MAX_PRIORITY), Float(lo=0.0), MAX_PRIORITY + 1), default_factory=dict
    )
    min_h: dict[str, float] = wire(Map(_NAME, Float(), MAX_PARTS), default_factory=dict)
    solve_us: float = wire(Float(lo=0.0), default=0.0)  # QP solve time, microseconds
    iterations: int = wire(Int(), default=0)  # QP iterations
    stale: dict[str, bool] = wire(Map(_LONG_KEY, Bool()), default_factory=dict)
    bad_messages: dict[str, int] = wire(Map(_LONG_KEY, Int()), default_factory=dict)
    stop_reason: str = wire(_TEXT, default="")  # "" unless status == "stop" (or a stop is latched)
    #: Filter stage that produced the command: fast | primary | secondary | last_resort | stop
    #: (or a mode-specific stage name); "" when no filter ran (hold / stop by a guard).
    stage: str = wire(Str(allow_empty=True), default="")
    #: Body-part name -> radius inflation (m) used this cycle (separation margin v_h * T_r).
    margins: dict[str, float] = wire(Map(_NAME, Float(lo=0.0), MAX_PARTS), default_factory=dict)
    #: Static workspace obstacle name -> smallest barrier value over the robot geometry.
    environment_min_h: dict[str, float] = wire(Map(_NAME, Float()), default_factory=dict)


@dataclass(eq=False, slots=True)
class PerceptionStatus(Message):
    """Health of the perception service: which source, how fast, whether it is stale."""

    TYPE: ClassVar[str] = "perception_status"

    header: Header
    source: str = wire(_NAME)  # e.g. "sim", "replay", "rgbd", "zed"
    fps: float = wire(Float(lo=0.0), default=0.0)  # measured frame rate
    stale: bool = wire(Bool(), default=False)
    people: int = wire(Int(), default=0)  # people currently tracked
    bad_frames: int = wire(Int(), default=0)  # frames dropped as unusable since start
    detail: str = wire(_TEXT, default="")  # free text for humans


@dataclass(eq=False, slots=True)
class RecoverRequest(Message):
    """An operator's request to clear a latched robot fault (``hcbf robot recover``).

    The bridge acts on it only in mode ``fault``; it never resumes motion by itself. Who may
    publish it is decided by the router's access control (identity ``operator``), not by any
    field here.
    """

    TYPE: ClassVar[str] = "recover_request"

    header: Header
    reason: str = wire(_TEXT, default="")  # free text for the audit trail


#: Type tag -> class, for every message type of this schema version.
MESSAGE_TYPES: dict[str, type[Message]] = {
    cls.TYPE: cls
    for cls in (BodyParts, JointVelocityCommand, RobotState, SafetyStatus, PerceptionStatus, RecoverRequest)
}
