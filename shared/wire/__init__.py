"""The wire contract: every Zenoh key, every message, and how messages become bytes.

One place for the bus format, so a reader can follow a message from the camera to the robot
through this package and four service files. Typical use::

    from shared.wire import Keys, RobotState, make_header, encode, decode, WireError

    keys = Keys("cell1")
    session.put(keys.robot_state, encode(RobotState(make_header(seq), q, dq, p_ee, "moving")))

    def on_sample(sample):
        try:
            msg = decode(sample.payload.to_bytes(), keys.message_type_for(str(sample.key_expr)))
        except WireError as e:        # count it, never crash, never use it
            bad[e.field] += 1
            return
        ...

See docs/wire.md for the table of keys and messages and the versioning policy.
"""

from .codec import (
    HEADER_FIELDS,
    MAX_PAYLOAD_BYTES,
    SUPPORTED_SCHEMAS,
    decode,
    encode,
    to_wire,
    validate,
    wire_fields,
)
from .errors import (
    DecodeError,
    MissingFieldError,
    PayloadTooLargeError,
    SchemaVersionError,
    TypeTagError,
    ValidationError,
    WireError,
)
from .keys import PREFIX, SERVICES, Keys
from .messages import (
    COMMAND_SOURCES,
    DEFAULT_FRAME,
    MAX_JOINTS,
    MAX_KEYPOINTS,
    MAX_PARTS,
    MAX_PRIORITY,
    MESSAGE_TYPES,
    NEVER_COMMANDED_AGE_S,
    ROBOT_MODES,
    SAFETY_MODES,
    SCHEMA_VERSION,
    STATUSES,
    BodyParts,
    Header,
    JointVelocityCommand,
    Message,
    PerceptionStatus,
    RecoverRequest,
    RobotState,
    SafetyStatus,
    make_header,
)
from .reasons import StopKind
from .statuses import RobotMode, Status

__all__ = [
    # keys
    "PREFIX",
    "SERVICES",
    "Keys",
    # messages
    "SCHEMA_VERSION",
    "DEFAULT_FRAME",
    "STATUSES",
    "Status",
    "COMMAND_SOURCES",
    "ROBOT_MODES",
    "RobotMode",
    "SAFETY_MODES",
    "NEVER_COMMANDED_AGE_S",
    "MAX_PARTS",
    "MAX_KEYPOINTS",
    "MAX_JOINTS",
    "MAX_PRIORITY",
    "MESSAGE_TYPES",
    "Header",
    "make_header",
    "Message",
    "BodyParts",
    "JointVelocityCommand",
    "RobotState",
    "SafetyStatus",
    "PerceptionStatus",
    "RecoverRequest",
    # reasons
    "StopKind",
    # codec
    "MAX_PAYLOAD_BYTES",
    "SUPPORTED_SCHEMAS",
    "HEADER_FIELDS",
    "encode",
    "decode",
    "validate",
    "to_wire",
    "wire_fields",
    # errors
    "WireError",
    "DecodeError",
    "PayloadTooLargeError",
    "SchemaVersionError",
    "ValidationError",
    "TypeTagError",
    "MissingFieldError",
]
