"""Validation of incoming pose payloads: every bad sample is refused and counted.

A sample is accepted only if, in this order of checks:

1. it follows the wire schema (``server.protocol.decode_pose``): UTF-8
   JSON object, ``v`` 1, 2 or 3, exactly the known fields with the right types and
   shapes, all numbers finite;
2. its quaternion norm is within ``quat_norm_tol`` of 1 (it is then normalized);
3. its position lies inside the device workspace box plus margin;
4. its ``seq`` is greater than the last accepted one;
5. its ``seq`` is not further ahead than the time since the last accepted sample allows
   (``seq_gap``: a sender counts device ticks, it cannot be a billion ahead);
6. its position moved at most ``n * max_jump_m`` from the last accepted
   sample, where ``n`` is the sequence gap (dropped samples allow more motion).

Which stream a sample belongs to (the session lock) is decided before, in
``server.control.input_stream``: a validator only ever sees its one stream.

A refused sample never reaches the mapping. ``RejectionCounter`` counts
refusals by reason and reports a sustained fault (more than ``alarm_count``
within ``alarm_window_s``), on which the server raises an input alarm.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
import numpy.typing as npt

from server.protocol import PayloadError, PayloadFault, decode_pose

from .teleop_config import ValidationConfig, WorkspaceConfig


class RejectReason(StrEnum):
    """Why a pose sample was refused. The first six mirror ``PayloadFault``."""

    MALFORMED = PayloadFault.MALFORMED.value
    BAD_VERSION = PayloadFault.BAD_VERSION.value
    MISSING_FIELD = PayloadFault.MISSING_FIELD.value
    UNEXPECTED_FIELD = PayloadFault.UNEXPECTED_FIELD.value
    WRONG_TYPE = PayloadFault.WRONG_TYPE.value
    NON_FINITE = PayloadFault.NON_FINITE.value
    NON_UNIT_QUATERNION = "non_unit_quaternion"
    OUT_OF_WORKSPACE = "out_of_workspace"
    SEQ_NOT_INCREASING = "seq_not_increasing"
    SEQ_GAP = "seq_gap"
    JUMP = "jump"


class RejectedSample(ValueError):
    """A pose sample was refused.

    Attributes:
        reason: Which rule it broke.
        detail: Human-readable description with the offending values.
    """

    def __init__(self, reason: RejectReason, detail: str) -> None:
        super().__init__(f"{reason.value}: {detail}")
        self.reason = reason
        self.detail = detail


@dataclass(frozen=True)
class DeviceSample:
    """An accepted pose sample.

    Attributes:
        seq: Sender's sequence number.
        t_ns: Sender's monotonic clock at the read (not comparable to ours).
        p_m: Stylus position, device frame, metres, shape (3,).
        q_wxyz: Stylus orientation, device frame, normalized, shape (4,).
        clutch: Clutch held.
        grip: Grip held.
        v: Pose schema version (2 echoes ``force_seq``, 3 names its ``session``).
        force_seq: (v2, v3) newest force ``seq`` the bridge had received, None before one.
        session: (v3) the sender's session id, None for a session-less pose.
    """

    seq: int
    t_ns: int
    p_m: np.ndarray
    q_wxyz: np.ndarray
    clutch: bool
    grip: bool
    v: int = 1
    force_seq: int | None = None
    session: str | None = None


def parse_pose_payload(
    payload: bytes | bytearray | memoryview | str,
    *,
    last_seq: int | None,
    last_p_m: npt.ArrayLike | None,
    workspace: WorkspaceConfig,
    max_jump_m: float,
    quat_norm_tol: float = 1e-3,
    max_seq_gap: int | None = None,
) -> DeviceSample:
    """Parse and check one pose payload against the stream so far.

    Args:
        payload: Raw payload bytes.
        last_seq: Sequence number of the last accepted sample (None: first).
        last_p_m: Position of the last accepted sample (None: no jump check).
        workspace: Plausible position box.
        max_jump_m: Largest position change per sequence step.
        quat_norm_tol: Allowed deviation of the quaternion norm from 1.
        max_seq_gap: Largest ``seq - last_seq`` accepted (None: any).

    Raises:
        RejectedSample: If any rule is broken (see module docstring).
    """
    try:
        msg = decode_pose(payload)
    except PayloadError as e:
        raise RejectedSample(RejectReason(e.fault.value), e.detail) from None
    w, x, y, z = msg.q_wxyz
    norm = math.sqrt(w * w + x * x + y * y + z * z)
    if abs(norm - 1.0) > quat_norm_tol:
        raise RejectedSample(
            RejectReason.NON_UNIT_QUATERNION, f"|q| = {norm:.6f}, tolerance {quat_norm_tol}"
        )
    px, py, pz = msg.p_m
    if not workspace.contains_xyz(px, py, pz):
        shown = [round(px, 4), round(py, 4), round(pz, 4)]
        raise RejectedSample(RejectReason.OUT_OF_WORKSPACE, f"p_m = {shown} outside the box")
    if last_seq is not None and msg.seq <= last_seq:
        raise RejectedSample(RejectReason.SEQ_NOT_INCREASING, f"seq {msg.seq} after {last_seq}")
    if last_seq is not None and max_seq_gap is not None and msg.seq - last_seq > max_seq_gap:
        raise RejectedSample(
            RejectReason.SEQ_GAP,
            f"seq {msg.seq} is {msg.seq - last_seq} after {last_seq}, at most {max_seq_gap} now",
        )
    p = np.array(msg.p_m)
    q = np.array(msg.q_wxyz)
    if last_p_m is not None:
        steps = msg.seq - last_seq if last_seq is not None else 1
        lx, ly, lz = np.asarray(last_p_m, dtype=float).tolist()
        jump = math.sqrt((px - lx) ** 2 + (py - ly) ** 2 + (pz - lz) ** 2)
        if jump > max_jump_m * steps:
            raise RejectedSample(
                RejectReason.JUMP,
                f"moved {jump * 1e3:.2f} mm in {steps} sample(s), "
                f"bound {max_jump_m * 1e3:.1f} mm per sample",
            )
    return DeviceSample(
        seq=msg.seq,
        t_ns=msg.t_ns,
        p_m=p,
        q_wxyz=q / norm,
        clutch=msg.clutch,
        grip=msg.grip,
        v=msg.v,
        force_seq=msg.force_seq,
        session=msg.session,
    )


class RejectionCounter:
    """Counts refused samples by reason and detects sustained faults.

    Args:
        window_s: Length of the sliding window.
        alarm_count: ``sustained`` is True when more than this many refusals
            fall within the window.
    """

    def __init__(self, *, window_s: float = 1.0, alarm_count: int = 20) -> None:
        self.window_s = window_s
        self.alarm_count = alarm_count
        self._counts: collections.Counter[RejectReason] = collections.Counter()
        self._recent: collections.deque[float] = collections.deque()

    def record(self, reason: RejectReason, t_s: float) -> None:
        """Count one refusal at time ``t_s`` (server clock, seconds)."""
        self._counts[reason] += 1
        self._recent.append(t_s)
        self._expire(t_s)

    def _expire(self, t_s: float) -> None:
        while self._recent and self._recent[0] <= t_s - self.window_s:
            self._recent.popleft()

    @property
    def counts(self) -> dict[RejectReason, int]:
        """Refusals per reason since construction."""
        return dict(self._counts)

    @property
    def total(self) -> int:
        """All refusals since construction."""
        return sum(self._counts.values())

    def recent(self, t_s: float) -> int:
        """Refusals within the window ending at ``t_s``."""
        self._expire(t_s)
        return len(self._recent)

    def sustained(self, t_s: float) -> bool:
        """Whether the refusal rate is an input fault worth an alarm."""
        return self.recent(t_s) > self.alarm_count


class PoseValidator:
    """Stateful front end of ``parse_pose_payload`` for one pose stream.

    Keeps the last accepted sequence number and position, counts refusals,
    and accepts a restarted bridge (lower ``seq``) once the old stream has
    been silent for ``stream_restart_after_s``.

    Args:
        config: Validation rules.
    """

    def __init__(self, config: ValidationConfig | None = None) -> None:
        self.config = config or ValidationConfig()
        self.rejections = RejectionCounter(
            window_s=self.config.alarm_window_s, alarm_count=self.config.alarm_count
        )
        self.last_sample: DeviceSample | None = None
        self.last_gap = 0
        """Sequence numbers skipped by the last accepted sample (``seq`` minus the previous
        accepted one, minus 1; 0 for the first sample of a stream or after a restart)."""
        self._last_accept_s = -math.inf

    def reset(self) -> None:
        """Forget the stream (e.g. the bridge's liveliness token came back)."""
        self.last_sample = None
        self._last_accept_s = -math.inf

    def accept(self, payload: bytes | bytearray | memoryview | str, t_s: float) -> DeviceSample:
        """Validate one payload received at ``t_s`` (server clock, seconds).

        Raises:
            RejectedSample: If the sample is refused (it is counted first).
        """
        if t_s - self._last_accept_s > self.config.stream_restart_after_s:
            self.reset()
        last = self.last_sample
        cfg = self.config
        elapsed = t_s - self._last_accept_s
        max_gap = cfg.seq_gap_slack + int(cfg.max_seq_rate_hz * elapsed) if last else None
        try:
            sample = parse_pose_payload(
                payload,
                last_seq=None if last is None else last.seq,
                last_p_m=None if last is None else last.p_m,
                workspace=cfg.workspace,
                max_jump_m=cfg.max_jump_m,
                quat_norm_tol=cfg.quat_norm_tol,
                max_seq_gap=max_gap,
            )
        except RejectedSample as e:
            self.rejections.record(e.reason, t_s)
            raise
        self.last_gap = 0 if last is None else sample.seq - last.seq - 1
        self.last_sample = sample
        self._last_accept_s = t_s
        return sample

    def input_alarm(self, t_s: float) -> bool:
        """Whether refusals are sustained at ``t_s``."""
        return self.rejections.sustained(t_s)
