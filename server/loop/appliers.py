"""The command appliers: each registered command (``server.protocol.commands.REGISTRY``)
applied to the loop and its arm, at the top of a tick, in the tick's thread.

Arguments arrive parsed and prepared (``server.app.command_service``): ranges checked,
files read off the tick. An applier returns the reply; ``ControlLoop.apply`` refuses a
moving command during E-STOP before it gets here and turns an exception into an error.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from server.app.command_service import Reply, error, ok
from server.control.paths import PathPoint, make_path
from server.protocol.commands import REGISTRY
from server.safety import SafetyState

if TYPE_CHECKING:
    from server.loop.control import ControlLoop

ENGAGE_REQUEST_S = 2.0
"""How long an ``input/engage`` request stands (the Engage button): a scripted bridge
clicks while the server waits for a click and the request stands."""

Args = dict[str, Any]


def _mode(loop: ControlLoop, a: Args) -> Reply:
    loop.arm.set_mode(a["mode"])
    return ok()


def _estop(loop: ControlLoop, a: Args) -> Reply:
    reason = a["reason"] or "E-STOP"
    loop.arm.safety.estop(f"{reason} (by {a['by']})" if a["by"] else reason)
    return ok()


def _reset(loop: ControlLoop, a: Args) -> Reply:
    arm = loop.arm
    arm.safety.reset()
    arm.freeze_at_tip()  # After a reset, hold where the tool is.
    arm.mode = "hold"
    return ok()


def _ack(loop: ControlLoop, a: Args) -> Reply:
    loop.arm.safety.acknowledge()
    return ok()


def _goal(loop: ControlLoop, a: Args) -> Reply:
    arm = loop.arm
    current = arm.current_goal()
    d = current[1] if a["dir"] is None else np.array(a["dir"])
    arm.set_mode("gizmo")
    arm.gizmo_goal = (np.array(a["p_eye_mm"]) * 1e-3, d)
    return ok()


def _trajectory(loop: ControlLoop, a: Args) -> Reply:
    if a.get("path_points") is not None:  # Built off the tick (command_service.prepare).
        points, name = a["path_points"], a.get("label") or "points"
    elif a["points"] is not None:
        points = [PathPoint(np.array(p) * 1e-3, np.array(d)) for p, d in a["points"]]
        name = a.get("label") or "points"
    elif a["path"].endswith(".json"):
        return error("path files are read by the command's sender, not in the tick")
    else:
        name = a["path"]
        named = loop.named_paths.get(name)
        points = list(named) if named is not None else make_path(name, loop.eye)
    loop.arm.trajectory.start(name, points)
    loop.arm.mode = "trajectory"
    return ok(points=len(points))


def _stop_trajectory(loop: ControlLoop, a: Args) -> Reply:
    arm = loop.arm
    arm.trajectory.stop()
    if arm.mode == "trajectory":
        arm.mode = "hold"
    return ok()


def _scale(loop: ControlLoop, a: Args) -> Reply:
    loop.arm.mapper.set_motion_scale(a["scale"])
    return ok()


def _max_speed(loop: ControlLoop, a: Args) -> Reply:
    loop.arm.shaper.set_max_speed(a["max_speed_mm_s"])
    return ok()


def _eye_motion(loop: ControlLoop, a: Args) -> Reply:
    """Start the motion. A fixed RCM cannot follow a moving eye: under the registered
    policy a moving eye switches it to tracked, unless ``keep_policy``.

    Not to adaptive: a 5° saccade while only the snake is in the port (the README's
    goal 0 0 -3) moves the port 1 mm with no sclera force to adapt to, and the shaft
    entering it then met 260 mN within 0.2 s under either policy, past the 120 mN alarm.
    """
    motion = a["motion"]
    loop.robot.start_motion(motion)
    policy = loop.arm.rcm_policy
    if motion == "still" or policy.policy != "registered" or a.get("keep_policy"):
        return ok(rcm_policy=policy.policy)
    policy.set_policy("tracked")
    note = (
        "RCM policy registered -> tracked: a fixed RCM cannot follow the moving eye, "
        "it would press the sclera. Choose registered again to keep it."
    )
    loop.arm.safety.note(f"eye motion {motion}: {note}")
    return ok(rcm_policy="tracked", note=note)


def _rcm_policy(loop: ControlLoop, a: Args) -> Reply:
    loop.arm.rcm_policy.set_policy(a["policy"])
    return ok()


def _task_start(loop: ControlLoop, a: Args) -> Reply:
    task = loop.arm.task
    if a["fixture"] is not None:
        task.fixture = a["fixture"]
    task.reset(loop.t)
    task.active = True
    return ok(vessel=task.vessel.name)


def _task_stop(loop: ControlLoop, a: Args) -> Reply:
    loop.arm.task.active = False
    return ok(**loop.arm.task.summary())


def _task_fixture(loop: ControlLoop, a: Args) -> Reply:
    loop.arm.task.fixture = a["on"]
    return ok()


def _record_start(loop: ControlLoop, a: Args) -> Reply:
    recorder = a.get("recorder")
    if recorder is None:
        return error("record/start opens its file in the command's sender, not in the tick")
    if loop.recorder is not None:
        threading.Thread(target=recorder.close, name="recorder-close").start()
        return error(f"already recording to {loop.recorder.path}")
    loop.recorder = recorder
    loop.recording_error = None
    return ok(path=str(recorder.path))


def _record_stop(loop: ControlLoop, a: Args) -> Reply:
    if loop.recorder is None:
        return error("not recording")
    recorder, loop.recorder = loop.recorder, None
    # Flushing may take a while: never in the control loop's thread.
    threading.Thread(target=recorder.close, name="recorder-close", daemon=False).start()
    return ok(path=str(recorder.path), written=recorder.count, dropped=recorder.dropped)


def _input_switch(loop: ControlLoop, a: Args) -> Reply:
    arm = loop.arm
    failed = arm.teleop_input.switch(a["session"])
    if failed is not None:
        return error(failed)
    if arm.mapper.engaged:
        arm.mapper.disengage("input stream switched: press and release the clutch")
    locked = arm.teleop_input.session
    return ok(session=None if locked is None else locked or "-")


def _input_engage(loop: ControlLoop, a: Args) -> Reply:
    arm = loop.arm
    if arm.mode != "omni":
        return error("not in omni mode: choose omni first")
    if arm.mapper.engaged:
        return ok(engaged=True)
    if arm.teleop_input.session is None:
        return error("no input stream: start a haptics bridge")
    if not arm.teleop_input.scripted:
        return error("the Omni is a real device: press and release its clutch")
    if arm.safety.state >= SafetyState.HALT:
        return error(f"{arm.safety.state.name}: acknowledge or reset first")
    arm.engage_until_s = loop.t + ENGAGE_REQUEST_S
    return ok(engaged=False)


def check_recording(loop: ControlLoop) -> str | None:
    """The recording's path; a recording whose writes failed is stopped here (closed
    off the tick) and its reason kept in ``recording_error``."""
    recorder = loop.recorder
    if recorder is None:
        return None
    if recorder.failed is None:
        return str(recorder.path)
    loop.recorder = None
    loop.recording_error = (
        f"{recorder.path} stopped: {recorder.failed} ({recorder.count} messages written, "
        f"{recorder.dropped} dropped)"
    )
    threading.Thread(target=recorder.close, name="recorder-close", daemon=False).start()
    return None


def apply_command(loop: ControlLoop, name: str, args: Args) -> Reply:
    """Apply one validated command now (the tick's thread only): a moving command is
    refused during E-STOP, and an applier's exception becomes the reply's error."""
    if loop.arm.safety.state == SafetyState.ESTOP and REGISTRY[name].moves:
        return error("E-STOP is active: reset first")
    try:
        return APPLIERS[name](loop, args)
    except Exception as e:  # A command must never stop the tick.
        return error(f"{name} failed: {type(e).__name__}: {str(e)[:200]}")


def drain_commands(loop: ControlLoop) -> None:
    """Apply every queued command (the top of a tick), each reply to its ticket."""
    q = loop.commands.queue
    while not q.empty():
        c, ticket = q.get_nowait()
        reply = apply_command(loop, c.name, c.args)
        ticket.set({**reply, "dropped": c.dropped} if c.dropped else reply)


APPLIERS: dict[str, Callable[[ControlLoop, Args], Reply]] = {
    "mode": _mode,
    "estop": _estop,
    "reset": _reset,
    "ack": _ack,
    "goal": _goal,
    "trajectory/start": _trajectory,
    "trajectory/stop": _stop_trajectory,
    "scale": _scale,
    "max_speed": _max_speed,
    "record/start": _record_start,
    "record/stop": _record_stop,
    "input/switch": _input_switch,
    "input/engage": _input_engage,
    "eye/motion": _eye_motion,
    "rcm/policy": _rcm_policy,
    "task/start": _task_start,
    "task/stop": _task_stop,
    "task/fixture": _task_fixture,
}
assert APPLIERS.keys() == REGISTRY.keys(), "every registered command has its applier"

__all__ = [
    "APPLIERS",
    "ENGAGE_REQUEST_S",
    "apply_command",
    "check_recording",
    "drain_commands",
]
