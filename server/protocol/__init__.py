"""The wire protocol: keys, payload schemas and codecs, shared by every process.

The server, the haptics bridge, the web UI and the client library all import this package
and nothing else of each other. It loads neither MuJoCo nor viser (standard library and
msgspec only). See ``docs/protocol.md`` for every key, rate and example payload.
"""

from server.protocol.commands import (
    GOAL_RANGE_MM,
    MAX_COMMAND_BYTES,
    MAX_SPEED_RANGE_MM_S,
    MODES,
    MOTION_SCALE_RANGE,
    PATH_NAMES,
    REGISTRY,
    CommandError,
    CommandSpec,
    parse_args,
    parse_command,
)
from server.protocol.omni import (
    DEFAULT_CONNECT,
    DEFAULT_PREFIX,
    MAX_PAYLOAD_BYTES,
    MCAP_POSE_TOPIC,
    POSE_VERSION,
    POSE_VERSIONS,
    PROTOCOL_VERSION,
    ForceMessage,
    Keys,
    PayloadError,
    PayloadFault,
    PoseMessage,
    decode_force,
    decode_pose,
    encode_force,
    encode_pose,
)
from server.protocol.state import (
    STATE_VERSION,
    Alarm,
    SafetyEventMsg,
    State,
    StateError,
    decode_state,
    encode_state,
)

__all__ = [
    "DEFAULT_CONNECT",
    "DEFAULT_PREFIX",
    "GOAL_RANGE_MM",
    "MAX_COMMAND_BYTES",
    "MAX_PAYLOAD_BYTES",
    "MAX_SPEED_RANGE_MM_S",
    "MCAP_POSE_TOPIC",
    "MODES",
    "MOTION_SCALE_RANGE",
    "PATH_NAMES",
    "POSE_VERSION",
    "POSE_VERSIONS",
    "PROTOCOL_VERSION",
    "REGISTRY",
    "STATE_VERSION",
    "Alarm",
    "CommandError",
    "CommandSpec",
    "ForceMessage",
    "Keys",
    "PayloadError",
    "PayloadFault",
    "PoseMessage",
    "SafetyEventMsg",
    "State",
    "StateError",
    "decode_force",
    "decode_pose",
    "decode_state",
    "encode_force",
    "encode_pose",
    "encode_state",
    "parse_args",
    "parse_command",
]
