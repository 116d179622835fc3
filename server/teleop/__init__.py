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

import importlib
from typing import TYPE_CHECKING, Any

from .feedback import ForceFeedback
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
from .validation import (
    DeviceSample,
    PoseValidator,
    RejectedSample,
    RejectionCounter,
    RejectReason,
    parse_pose_payload,
)
from .watchdog import InputState, InputWatchdog, WatchdogStatus

if TYPE_CHECKING:
    from .mapping import GoalPose, TeleopGoal, TeleopMapper
    from .tremor_filter import TremorFilter, cheby2_lowpass_sos

_HOME = {
    "GoalPose": "mapping",
    "TeleopGoal": "mapping",
    "TeleopMapper": "mapping",
    "TremorFilter": "tremor_filter",
    "cheby2_lowpass_sos": "tremor_filter",
}
"""Imported on first use (PEP 562): the mapping and the tremor filter bring scipy, MuJoCo
and the compiled kernels, which the configuration tree (``server.config``, loaded by the
page and the parse helper) does not need."""


def __getattr__(name: str) -> Any:
    module = _HOME.get(name)
    if module is None:
        raise AttributeError(f"module 'server.teleop' has no attribute {name!r}")
    return getattr(importlib.import_module(f"server.teleop.{module}"), name)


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
