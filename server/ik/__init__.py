"""Constrained differential IK: tasks, constraints, limits, goal shaping and the guard.

The configuration (``IkConfig``, ``GoalShapingConfig``) is imported at once; the rest on
first use (PEP 562), so that the configuration tree (``server.config``), which the page
and the parse helper load, does not bring MuJoCo, mink and the compiled kernels with it.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

from server.ik.ik_config import GoalShapingConfig, IkConfig

if TYPE_CHECKING:
    from server.ik.eye_boundary_limit import EyeBoundaryLimit
    from server.ik.goal_shaping import GoalShaper, InvalidGoal, ShapedGoal
    from server.ik.guard import OutputGuard
    from server.ik.insertion_limit import InsertionDepthLimit
    from server.ik.rcm_task import RcmTask
    from server.ik.solver import IkResult, TipIK

_HOME = {
    "EyeBoundaryLimit": "eye_boundary_limit",
    "GoalShaper": "goal_shaping",
    "InvalidGoal": "goal_shaping",
    "ShapedGoal": "goal_shaping",
    "OutputGuard": "guard",
    "InsertionDepthLimit": "insertion_limit",
    "RcmTask": "rcm_task",
    "IkResult": "solver",
    "TipIK": "solver",
}
"""The module of each name imported on first use."""


def __getattr__(name: str) -> Any:
    module = _HOME.get(name)
    if module is None:
        raise AttributeError(f"module 'server.ik' has no attribute {name!r}")
    return getattr(importlib.import_module(f"server.ik.{module}"), name)


__all__ = [
    "EyeBoundaryLimit",
    "GoalShaper",
    "GoalShapingConfig",
    "IkConfig",
    "IkResult",
    "InsertionDepthLimit",
    "InvalidGoal",
    "OutputGuard",
    "RcmTask",
    "ShapedGoal",
    "TipIK",
]
