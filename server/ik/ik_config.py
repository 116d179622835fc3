"""Configuration of the differential IK and of goal shaping."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from server.model.ranges import check_ranges


@dataclass(frozen=True)
class GoalShapingConfig:
    """The seed's getConstrainedGoal / getNewGoalOmni, with its open numbers chosen."""

    goal_margin_m: float = 0.0003
    """Goals are clamped this far inside the retina surface (and the lens keep-out); < 0
    lets them out of the sphere by as much (tests of the port's wall use it)."""
    cone_near_deg: float = 25.0
    """Half-angle of the direction cone around the retina normal at the goal margin."""
    cone_far_deg: float = 90.0
    """Half-angle once the goal is ``cone_far_m`` or more from the retina."""
    cone_far_m: float = 0.004
    reach_cone_deg: float = 45.0
    """Directions the ±45° snake reaches from the port: a cone around port → goal."""
    gain_per_s: float = 200.0
    """P gain moving the active goal toward the requested one."""
    max_speed_mm_s: float = 5.0
    """Cap on the active goal's speed far from the retina."""
    near_speed_mm_s: float = 0.5
    """Cap within ``slow_zone_m`` of the retina (membrane peeling runs at 0.1-0.5 mm/s)."""
    slow_zone_m: float = 0.0005
    slow_ramp_m: float = 0.0015
    """The cap ramps linearly from near to max speed over this distance past the slow zone."""
    max_turn_deg_s: float = 90.0
    """Cap on the active goal's direction change."""
    lens_slide_speed_mm_s: float = 1.5
    """Cap while the active goal slides along the lens keep-out (its straight step would
    enter it): at full speed the tool's roll swings fast along the curved surface, and at a
    250 Hz tick the FBG estimate read a false tip force and the RCM error passed 0.05 mm."""

    def __post_init__(self) -> None:
        check_ranges(
            self,
            positive=(
                "cone_near_deg",
                "cone_far_deg",
                "cone_far_m",
                "reach_cone_deg",
                "gain_per_s",
                "max_speed_mm_s",
                "near_speed_mm_s",
                "max_turn_deg_s",
                "lens_slide_speed_mm_s",
            ),
            non_negative=("slow_zone_m", "slow_ramp_m"),
        )


@dataclass(frozen=True)
class IkConfig:
    """One mink QP per control tick; all numbers SI unless named otherwise."""

    solver: str = "daqp"
    position_cost: float = 1.0
    direction_cost: float = 1e-3
    """Position outranks direction (mink squares costs): 1 µm of position error weighs
    like 1 mrad of direction error."""
    damping_cost: float = 1e-6
    """DampingTask cost; mink squares costs, so it adds 1e-12 on the Hessian's diagonal."""
    lm_damping: float = 1e-12
    max_dir_step_rad: float = 0.01
    """The IK's direction target is at most this far from the tip's direction (per tick),
    so an unreachable direction cannot pull the position: the residual it leaves is
    bounded, and with the costs above the position error it can cause is a few µm."""
    eye_margin_m: float = 0.0002
    """The tip and every snake point stay this far inside the retina surface (< 0 lets them
    press into it: the safety scenarios test the monitor so)."""
    port_exempt_m: float = 0.0015
    """Points closer than this to the port are in the wall: the RCM governs them."""
    bend_depth_m: float = 0.00245
    """Insertion of "1_2" past the port from which the snake may bend (its first hinge
    sits 1.45 mm up the shaft; the retina surface is 0.75 mm past the port; 0.25 mm spare)."""
    bend_per_depth_rad_m: float = (math.pi / 4) / 0.001
    """Bending allowed per metre of insertion past ``bend_depth_m``: full bend after 1 mm."""
    straight_tol_rad: float = 1e-6
    """Shallower than ``bend_depth_m`` a bend within this counts as straight (retraction is
    allowed; it moves the tip by nanometres)."""
    rcm_gain: float = 1.0
    guard_rcm_m: float = 1e-5
    """The output guard rejects a step that leaves the port farther than this."""
    shaping: GoalShapingConfig = field(default_factory=GoalShapingConfig)

    def __post_init__(self) -> None:
        import qpsolvers  # The IK's own dependency; imported here only to name the solvers.

        if self.solver not in qpsolvers.available_solvers:
            raise ValueError(
                f"solver {self.solver!r} is not installed: one of "
                f"{', '.join(qpsolvers.available_solvers)}"
            )
        check_ranges(
            self,
            positive=("max_dir_step_rad", "bend_depth_m", "bend_per_depth_rad_m", "guard_rcm_m"),
            non_negative=(
                "position_cost",
                "direction_cost",
                "damping_cost",
                "lm_damping",
                "port_exempt_m",
                "straight_tol_rad",
            ),
        )
        if not 0.0 < self.rcm_gain <= 1.0:
            raise ValueError(f"rcm_gain must be in (0, 1], got {self.rcm_gain}")
