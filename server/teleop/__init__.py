"""Teleoperation input chain: pure Python/numpy, no Zenoh, time passed in.

The parts and how they fit, per control tick (``now`` in server seconds). In the server the
bus offers each pose payload to ``server/control/input_stream.py`` (one locked stream, validated on
arrival) and the loop (``server/loop/control.py``, ``_watch_input`` and ``_teleop_goal``)
runs the rest; the sketch shows the order::

    validator = PoseValidator(cfg.validation)
    watchdog = InputWatchdog(cfg.watchdog)
    mapper = TeleopMapper(cfg.mapping, cfg.tremor_filter)
    feedback = ForceFeedback(cfg.feedback, R_eye_device=cfg.mapping.R_eye_device)

    # bus: for each received pose payload (liveliness callback -> watchdog.on_liveliness)
    try:
        sample = validator.accept(payload, now); watchdog.on_sample(now)
    except RejectedSample as e:
        ...  # counted in validator.rejections; alarm if validator.input_alarm(now)

    status = watchdog.check(now)
    if status.state is InputState.LOST and mapper.engaged:
        mapper.disengage(status.reason)
    elif status.state is InputState.HOLD:
        mapper.hold()
    elif status.state is InputState.OK and sample is not None:
        goal = mapper.update(sample, current_goal)  # None until engaged
    f_dev = feedback.compute(requested_p_eye=..., shaped_p_eye=..., tip_force_eye_N=...,
                             dt_s=dt, engaged=mapper.engaged,
                             stale=status.state is not InputState.OK, clutched=mapper.clutched)
"""

from .feedback import ForceFeedback
from .mapping import GoalPose, TeleopGoal, TeleopMapper
from .teleop_config import (
    DEFAULT_R_EYE_DEVICE,
    FeedbackConfig,
    MappingConfig,
    TeleopConfig,
    TremorFilterConfig,
    ValidationConfig,
    WatchdogConfig,
    WorkspaceConfig,
)
from .tremor_filter import TremorFilter, cheby2_lowpass_sos
from .validation import (
    DeviceSample,
    PoseValidator,
    RejectedSample,
    RejectionCounter,
    RejectReason,
    parse_pose_payload,
)
from .watchdog import InputState, InputWatchdog, WatchdogStatus

__all__ = [
    "DEFAULT_R_EYE_DEVICE",
    "DeviceSample",
    "FeedbackConfig",
    "ForceFeedback",
    "GoalPose",
    "InputState",
    "InputWatchdog",
    "MappingConfig",
    "PoseValidator",
    "RejectReason",
    "RejectedSample",
    "RejectionCounter",
    "TeleopConfig",
    "TeleopGoal",
    "TeleopMapper",
    "TremorFilter",
    "TremorFilterConfig",
    "ValidationConfig",
    "WatchdogConfig",
    "WatchdogStatus",
    "WorkspaceConfig",
    "cheby2_lowpass_sos",
    "parse_pose_payload",
]
