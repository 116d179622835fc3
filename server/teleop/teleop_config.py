"""Typed configuration of the teleoperation input chain, with working defaults.

Vectors and matrices are tuples so the tree is immutable and maps one to one
onto TOML tables and arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

DEFAULT_R_EYE_DEVICE: Mat3 = (
    (1.0, 0.0, 0.0),
    (0.0, 0.0, -1.0),
    (0.0, 1.0, 0.0),
)
"""Device x (right) -> eye x, device y (up) -> eye z, device z (toward the
operator) -> eye -y. The eye frame is x right, y away from the operator, z up;
columns are the device axes written in the eye frame."""


def _check_positive(**values: float) -> None:
    for name, value in values.items():
        if not value > 0.0:
            raise ValueError(f"{name} must be > 0, got {value}")


@dataclass(frozen=True)
class WorkspaceConfig:
    """Box of plausible device positions (device frame, metres).

    Attributes:
        center_m: Centre of the device workspace.
        half_extent_m: Half sizes of the nominal Omni workspace (160 x 120 x 70 mm).
        margin_m: Extra tolerance on every side before a sample is refused.
    """

    center_m: Vec3 = (0.0, 0.0, 0.0)
    half_extent_m: Vec3 = (0.080, 0.060, 0.035)
    margin_m: float = 0.020

    def __post_init__(self) -> None:
        if min(self.half_extent_m) <= 0.0 or self.margin_m < 0.0:
            raise ValueError("workspace half extents must be > 0 and margin >= 0")

    def contains(self, p_m: np.ndarray) -> bool:
        """Whether ``p_m`` lies inside the box grown by the margin."""
        x, y, z = np.asarray(p_m, dtype=float).tolist()
        return self.contains_xyz(x, y, z)

    def contains_xyz(self, x: float, y: float, z: float) -> bool:
        """``contains`` on three floats (the 1 kHz validator's form)."""
        (cx, cy, cz), (hx, hy, hz), m = self.center_m, self.half_extent_m, self.margin_m
        return abs(x - cx) <= hx + m and abs(y - cy) <= hy + m and abs(z - cz) <= hz + m


@dataclass(frozen=True)
class ValidationConfig:
    """Rules for accepting pose samples.

    Attributes:
        workspace: Plausible position box.
        max_jump_m: Largest position change between consecutive sequence
            numbers; a gap of n sequence numbers allows n times this.
        quat_norm_tol: Allowed deviation of the quaternion norm from 1.
        stream_restart_after_s: After this long without an accepted sample a
            lower sequence number is taken as a restarted bridge.
        alarm_window_s: Window of the sustained-rejection alarm.
        alarm_count: Alarm when more than this many samples are refused
            within the window.
        max_seq_rate_hz: ``seq`` advances at most this fast (the bridge counts its device
            ticks, 1 kHz): a sample further ahead than ``seq_gap_slack`` plus this rate
            times the time since the last accepted one is refused (``seq_gap``), so one
            forged ``seq = 2^62`` cannot make every later sample "not increasing".
        seq_gap_slack: Sequence steps allowed on top of the rate (a burst after a stall).
        foreign_warn_s: A sample or token of another input stream than the locked one
            raises the ``foreign_stream`` warning for this long.
    """

    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    max_jump_m: float = 0.010
    quat_norm_tol: float = 1e-3
    stream_restart_after_s: float = 0.25
    alarm_window_s: float = 1.0
    alarm_count: int = 20
    max_seq_rate_hz: float = 2000.0
    seq_gap_slack: int = 1000
    foreign_warn_s: float = 1.0

    def __post_init__(self) -> None:
        if self.seq_gap_slack < 1:
            raise ValueError(f"seq_gap_slack must be >= 1, got {self.seq_gap_slack}")
        _check_positive(
            max_seq_rate_hz=self.max_seq_rate_hz,
            foreign_warn_s=self.foreign_warn_s,
            max_jump_m=self.max_jump_m,
            quat_norm_tol=self.quat_norm_tol,
            stream_restart_after_s=self.stream_restart_after_s,
            alarm_window_s=self.alarm_window_s,
        )


@dataclass(frozen=True)
class TremorFilterConfig:
    """Chebyshev type II low-pass applied to the device position and stylus direction.

    Attributes:
        enabled: False passes samples through unchanged.
        sample_rate_hz: Rate of the device stream the filter is stepped at.
        order: Filter order (even, >= 2).
        stopband_edge_hz: Lowest frequency of the stopband.
        stopband_attenuation_dB: Minimum attenuation from the stopband edge up.
    """

    enabled: bool = True
    sample_rate_hz: float = 1000.0
    order: int = 4
    stopband_edge_hz: float = 6.0
    stopband_attenuation_dB: float = 20.0

    def __post_init__(self) -> None:
        if self.order < 2 or self.order % 2:
            raise ValueError(f"order must be even and >= 2, got {self.order}")
        _check_positive(
            sample_rate_hz=self.sample_rate_hz,
            stopband_edge_hz=self.stopband_edge_hz,
            stopband_attenuation_dB=self.stopband_attenuation_dB,
        )
        if self.stopband_edge_hz >= self.sample_rate_hz / 2:
            raise ValueError("stopband_edge_hz must be below the Nyquist frequency")


@dataclass(frozen=True)
class MappingConfig:
    """Device-to-eye mapping.

    Attributes:
        motion_scale: Eye displacement per device displacement (seed: 0.015 / 0.13).
        R_eye_device: Rotation taking device-frame vectors to the eye frame.
        stylus_axis: Direction of the stylus tip in the stylus frame.
    """

    motion_scale: float = 0.115
    R_eye_device: Mat3 = DEFAULT_R_EYE_DEVICE
    stylus_axis: Vec3 = (0.0, 0.0, -1.0)

    def __post_init__(self) -> None:
        _check_positive(motion_scale=self.motion_scale)
        R = np.asarray(self.R_eye_device, dtype=float)
        if R.shape != (3, 3) or not np.allclose(R @ R.T, np.eye(3), atol=1e-6):
            raise ValueError("R_eye_device must be a 3x3 orthonormal matrix")
        if np.linalg.det(R) < 0:
            raise ValueError("R_eye_device must be a proper rotation (det +1)")
        if not np.linalg.norm(self.stylus_axis) > 0:
            raise ValueError("stylus_axis must be non-zero")


@dataclass(frozen=True)
class WatchdogConfig:
    """Staleness thresholds of the device stream.

    Attributes:
        hold_after_s: Input older than this holds the goal.
        disengage_after_s: Input older than this disengages teleoperation.
        rtt_hold_s: A force -> pose round trip longer than this holds the goal.
        rtt_disengage_after_s: A round trip longer than ``rtt_hold_s`` for this long
            disengages teleoperation (a slow link: over 50 ms disengages within 100 ms).
        rtt_disengage_s: A round trip longer than this disengages at once. Above 100 ms:
            one scheduling stall of a busy 2-core machine (a browser on it) reached 100 ms
            and, with that as the limit, disengaged a healthy link (bench/realtime.py).
    """

    hold_after_s: float = 0.020
    disengage_after_s: float = 0.250
    rtt_hold_s: float = 0.050
    rtt_disengage_after_s: float = 0.080
    rtt_disengage_s: float = 0.250

    def __post_init__(self) -> None:
        _check_positive(
            hold_after_s=self.hold_after_s,
            rtt_hold_s=self.rtt_hold_s,
            rtt_disengage_after_s=self.rtt_disengage_after_s,
        )
        if not self.disengage_after_s > self.hold_after_s:
            raise ValueError("disengage_after_s must exceed hold_after_s")
        if not self.rtt_disengage_s > self.rtt_hold_s:
            raise ValueError("rtt_disengage_s must exceed rtt_hold_s")


@dataclass(frozen=True)
class FeedbackConfig:
    """Force feedback to the device.

    Attributes:
        fixture_stiffness_N_per_mm: Spring between the requested and the
            shaped goal, newtons per millimetre of eye-frame offset.
        tip_force_gain: Device force per estimated tip force (7.5 mN -> 1.5 N).
        max_force_N: Saturation of the force magnitude (Omni continuous max).
        max_force_rate_N_s: Largest change of the force vector per second.
    """

    fixture_stiffness_N_per_mm: float = 2.0
    tip_force_gain: float = 200.0
    max_force_N: float = 3.3
    max_force_rate_N_s: float = 50.0

    def __post_init__(self) -> None:
        if self.fixture_stiffness_N_per_mm < 0 or self.tip_force_gain < 0:
            raise ValueError("feedback gains must be >= 0")
        _check_positive(max_force_N=self.max_force_N, max_force_rate_N_s=self.max_force_rate_N_s)


@dataclass(frozen=True)
class TeleopConfig:
    """Everything the teleoperation input chain needs."""

    validation: ValidationConfig = field(default_factory=ValidationConfig)
    tremor_filter: TremorFilterConfig = field(default_factory=TremorFilterConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    watchdog: WatchdogConfig = field(default_factory=WatchdogConfig)
    feedback: FeedbackConfig = field(default_factory=FeedbackConfig)
