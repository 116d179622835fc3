"""Constrained differential IK: tasks, constraints, limits, goal shaping and the guard."""

from server.ik.eye_boundary_limit import EyeBoundaryLimit
from server.ik.goal_shaping import GoalShaper, InvalidGoal, ShapedGoal
from server.ik.guard import OutputGuard
from server.ik.ik_config import GoalShapingConfig, IkConfig
from server.ik.insertion_limit import InsertionDepthLimit
from server.ik.rcm_task import RcmTask
from server.ik.solver import IkResult, TipIK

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
