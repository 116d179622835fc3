"""The shared light layer: the wire protocol and what every process needs to speak it.

Keys, payload schemas and codecs (``keys``, ``omni``, ``state``, ``commands``, re-exported
here), recordings (``recording``: topics, schemas, reading a pose stream back), secure mode
(``certs``) and pacing (``realtime``). The server, the haptics bridge, the web UI and the
client library all import this package; the bridge imports nothing else of ``server/``.
It imports nothing else of ``server/`` and loads neither MuJoCo nor viser (standard
library and msgspec; ``mcap`` and ``cryptography`` only when called), which
``tests/test_layering.py`` checks. See ``docs/protocol.md`` for every key, rate and
example payload, and ``docs/architecture.md`` ("Rules") for the layering.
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
from server.protocol.keys import DEFAULT_CONNECT, DEFAULT_PREFIX, Keys, is_session, new_session
from server.protocol.omni import (
    MAX_PAYLOAD_BYTES,
    MCAP_POSE_TOPIC,
    POSE_VERSION,
    POSE_VERSIONS,
    PROTOCOL_VERSION,
    SESSION_PATTERN,
    ForceMessage,
    PayloadError,
    PayloadFault,
    PoseMessage,
    decode_force,
    decode_pose,
    encode_force,
    encode_pose,
    pose_session,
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
    "SESSION_PATTERN",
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
    "is_session",
    "new_session",
    "parse_args",
    "parse_command",
    "pose_session",
]
