"""The ``<prefix>/state`` telemetry: one typed message, the server's whole public state.

The control loop builds a :class:`State` from its snapshot and encodes it with msgspec in its
own thread (a few tens of µs); the web UI, the client library and the tests decode the same
bytes into the same type. Lengths are in mm, forces in mN, directions are unit vectors in the
eye frame unless a name says ``world``. A number the server cannot give (a faulted force
estimate, NaN) is ``null``.

Schema version 3 (``v``; 3 added ``eye`` and ``task``). Decoders ignore fields they do not
know, so a newer server's extra fields do not break an older client; a missing field is an
error.
"""

from __future__ import annotations

import msgspec

from server.protocol.commands import MODES

STATE_VERSION = 3
"""Schema version carried in the ``v`` field of every state payload."""

SAFETY_STATES: tuple[str, ...] = ("NORMAL", "WARN", "HALT", "ESTOP")
"""``safety.state`` and an event's ``from`` / ``to`` (``server.safety.SafetyState``'s names)."""
INPUT_STATES: tuple[str, ...] = ("no_input", "ok", "hold", "lost")
"""``input.state`` (``server.teleop.watchdog.InputState``'s values)."""
MAX_STATE_BYTES = 1 << 16
"""State payloads larger than this are refused before decoding (one is about 3 kB)."""


class Alarm(msgspec.Struct, frozen=True):
    name: str
    message: str


class SafetyEventMsg(msgspec.Struct, frozen=True):
    """One transition of the safety state machine. ``seq`` counts from 1 per server run."""

    seq: int
    t: float
    from_state: str = msgspec.field(name="from")
    to_state: str = msgspec.field(name="to")
    cause: str
    values: dict[str, float | None]


class SafetyMsg(msgspec.Struct, frozen=True):
    state: str
    """NORMAL, WARN, HALT or ESTOP."""
    alarms: tuple[Alarm, ...]
    warnings: tuple[Alarm, ...]
    latched: tuple[Alarm, ...]
    """Alarms that hold HALT until acknowledged (with the message at the time)."""
    events: tuple[SafetyEventMsg, ...]
    """The newest few events; a reader keeps ``seq`` to see each one once."""
    event_seq: int
    """The newest event's ``seq`` (0 before the first)."""


class TipMsg(msgspec.Struct, frozen=True):
    p_eye_mm: tuple[float, float, float]
    dir: tuple[float, float, float]


class GoalMsg(msgspec.Struct, frozen=True):
    p_eye_mm: tuple[float, float, float]
    """The active (shaped, rate-limited) goal the IK tracks."""
    dir: tuple[float, float, float]
    target_p_eye_mm: tuple[float, float, float]
    """Where shaping lets the goal go (clamped, before the rate limit)."""
    requested_p_eye_mm: tuple[float, float, float]
    """What the input asked for (gizmo, trajectory point, mapped Omni)."""
    requested_dir: tuple[float, float, float]
    modifications: tuple[str, ...]
    """What shaping changed: retina_margin, lens, cone, reach, rate_limited, slow_zone,
    lens_path, safety_*."""
    speed_cap_mm_s: float


class ForcesMsg(msgspec.Struct, frozen=True):
    tip_mN: float | None
    """FBG estimate (what the safety monitor uses)."""
    sclera_mN: float | None
    true_tip_mN: float
    """Simulation ground truth."""
    true_sclera_mN: float
    f_world_tip_mN: tuple[float | None, float | None, float | None]
    f_world_sclera_mN: tuple[float | None, float | None, float | None]
    p_world_sclera_mm: tuple[float, float, float] | None
    """Where the shaft touches the sclera (world frame), if it does."""


class InputMsg(msgspec.Struct, frozen=True):
    source: str
    age_ms: float | None
    rejected: int
    state: str
    """ok, hold or lost (the Omni watchdog)."""
    bridge_alive: bool | None
    rtt_ms: float | None = None
    """Force -> pose round trip in omni mode (a v2 bridge echoes the force seq); null when
    unknown. Over 50 ms holds, over 100 ms disengages (``teleop.watchdog``)."""
    session: str | None = None
    """The input stream the server is locked onto: a bridge session id, ``"-"`` for the
    session-less (v1/v2) stream, null when none is locked."""
    foreign: int = 0
    """Pose payloads of other streams than the locked one, ignored, since start."""
    missed: int = 0
    """Poses of the locked stream never accepted, since start, by the ``seq`` gaps between
    accepted poses: shed by the bus (``shed``) or by Zenoh's ring during a long stall, lost
    on the way, device ticks the bridge skipped, or refused (those are counted under their
    reason too)."""
    shed: int = 0
    """Pose payloads of any stream drained but not validated, since start: a tick validates
    the newest 64 it drained and sheds the older (a flood; the locked stream's are in
    ``missed`` too)."""
    disengaged: str | None = None
    """Why teleoperation is not engaged in omni mode (the mapper's last reason: "waiting for
    the first clutch press and release", "round trip 101 ms", "input stream changed: ...");
    null while engaged or in another mode."""
    clutch_wanted: bool = False
    """The server waits for a clutch press and release of the locked stream to engage (omni
    mode, not engaged, its poses arriving, not halted): a bridge run with ``--auto-clutch``
    (the sim device's default) clicks its clutch when it sees this for its own session."""
    scripted: bool = False
    """The locked stream's bridge has a scripted device (sim, replay: it declared
    ``<prefix>/omni/alive/<session>/scripted``), so ``input/engage`` can ask it to click."""
    engage_requested: bool = False
    """The operator asked for a click (``input/engage``, the page's Engage button) in the
    last 2 s and the server still waits for one: a scripted bridge clicks on it even
    without ``--auto-clutch``."""


class LoopMsg(msgspec.Struct, frozen=True):
    rate_hz: float
    """Ticks per wall-clock second over the last second."""
    realtime_factor: float
    """Simulated seconds per wall-clock second over the last second (1.0 in real time)."""
    lag_ms: float
    """How far simulated time is behind the wall clock now."""
    tick_ms_p50: float
    tick_ms_p99: float
    ik_ms_p50: float
    ik_ms_p99: float
    deadline_misses: int
    """Ticks that ended after their slot, since start (``server/protocol/realtime.py``)."""
    dropped_ticks: int
    """Ticks given up because the backlog could not be caught up."""
    rt_sched: bool
    """The loop thread runs under SCHED_FIFO."""
    miss_pct: float = 0.0
    """Deadline misses over the last second, in percent of its ticks (the count above only
    grows; this says whether it is growing now)."""


class TrajectoryMsg(msgspec.Struct, frozen=True):
    name: str | None
    phase: str
    """idle, approach (toward the first point), run or done."""
    progress: float
    index: int
    count: int


class EyeMsg(msgspec.Struct, frozen=True):
    """The globe's pose (it turns about its centre) and the RCM policy."""

    quat: tuple[float, float, float, float]
    """True rotation from the registered pose, world frame, wxyz (simulation ground truth)."""
    est_quat: tuple[float, float, float, float]
    """The rotation the RCM policy believes (goals and eye constraints sit at it)."""
    angle_deg: float
    est_angle_deg: float
    motion: str
    """The patient's scripted motion: still, drift, oscillation, saccade or scripted."""
    rcm_policy: str
    """registered, adaptive or tracked."""
    rcm_offset_mm: tuple[float, float, float]
    """The RCM target's offset from the registered port (world)."""


class TaskMsg(msgspec.Struct, frozen=True):
    """The vessel-following task's live score (ground truth, true eye frame)."""

    active: bool
    vessel: str
    fixture: bool
    lateral_mm: float | None
    """The tip's lateral distance from the centreline now."""
    height_mm: float | None
    """The tip's height above the retina now."""
    lateral_mean_mm: float
    lateral_max_mm: float
    height_mean_mm: float
    progress: float
    """Fraction of the centreline covered (0..1)."""
    elapsed_s: float
    peak_tip_force_mN: float
    peak_sclera_force_mN: float
    alarms: int


class State(msgspec.Struct, frozen=True):
    """One ``<prefix>/state`` message."""

    v: int
    t: float
    """Simulated time, s."""
    tick: int
    mode: str
    """hold, gizmo, omni or trajectory."""
    engaged: bool
    safety: SafetyMsg
    q: tuple[float, ...]
    """The seven joints as simulated: q1..q3 m, q4..q7 rad."""
    q_cmd: tuple[float, ...]
    tip: TipMsg
    goal: GoalMsg
    forces: ForcesMsg
    rcm_err_mm: float
    retina_dist_mm: float
    """Tip's distance to the retina (positive inside)."""
    ik_guard: str | None
    input: InputMsg
    loop: LoopMsg
    trajectory: TrajectoryMsg
    recording: str | None
    max_speed_mm_s: float
    motion_scale: float
    feedback_N: tuple[float, float, float]
    eye: EyeMsg
    task: TaskMsg | None
    """Null until the vessel task has scored a tick."""
    recording_error: str | None = None
    """Why the last recording stopped by itself (a write failed: the disk full, the file
    system gone), with what it wrote and dropped; null otherwise, and again at the next
    ``record/start``."""


class StateError(ValueError):
    """A state payload that does not decode to :class:`State`."""


_encoder = msgspec.json.Encoder()
_decoder = msgspec.json.Decoder(State)


def encode_state(state: State) -> bytes:
    """Compact JSON (NaN and infinity become ``null``)."""
    return _encoder.encode(state)


def decode_state(payload: bytes | bytearray | memoryview | str) -> State:
    """Decode and type-check one state payload.

    Raises:
        StateError: If it is too large, not JSON, of another schema version, or mistyped.
    """
    if len(payload) > MAX_STATE_BYTES:
        raise StateError(f"state payload of {len(payload)} bytes > {MAX_STATE_BYTES}")
    try:
        state = _decoder.decode(payload)
    except (msgspec.DecodeError, ValueError, RecursionError) as e:
        raise StateError(f"not a state payload: {e}") from None
    if state.v != STATE_VERSION:
        raise StateError(f"state v={state.v}, this end speaks v={STATE_VERSION}")
    safety = state.safety
    words = [
        ("mode", state.mode, MODES),
        ("safety.state", safety.state, SAFETY_STATES),
        ("input.state", state.input.state, INPUT_STATES),
    ]
    for e in safety.events:
        words += [("safety.events.from", e.from_state, SAFETY_STATES)]
        words += [("safety.events.to", e.to_state, SAFETY_STATES)]
    for what, word, allowed in words:
        if word not in allowed:
            raise StateError(f"{what} {word[:40]!r} is not one of {', '.join(allowed)}")
    return state
