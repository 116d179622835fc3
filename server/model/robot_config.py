"""Robot and eye numbers in one place: joint ranges, velocity limits, tool and eye geometry.

Sources: the SHER chain offsets and the snake offsets are the seed's (report, "Forward
Kinematics"). The seed gives only the snake's ±45° and calls its other limits placeholders;
the SHER values below are chosen from the published SHER design (about 100 mm of travel on
each linear stage and ±30° of roll and tilt, Üneri et al. 2010) and from what the virtual
RCM needs (see docs/kinematics.md, "Velocity limits").
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

JOINT_NAMES: tuple[str, ...] = ("q1", "q2", "q3", "q4", "q5", "q6", "q7")
"""The seven commanded joints, in the seed's matrix order (q1 = y stage, q2 = x stage)."""
JOINT_LABELS: tuple[str, ...] = (
    "q1 (y stage)",
    "q2 (x stage)",
    "q3 (z stage)",
    "q4 (roll)",
    "q5 (pitch)",
    "q6 (snake yaw)",
    "q7 (snake pitch)",
)
"""Each joint's name with what it moves (docs/kinematics.md), for alarms and the page."""

SNAKE_PAIRS = 12
"""Rolling joints in the snake; each is a pair of half-transforms with the same rotation."""

SNAKE_PAIR_OFFSETS_M = (0.00145, -0.0016)
"""Translations along z of the two half-transforms of one pair (seed, F_7a and F_7b)."""

SNAKE_TIP_OFFSET_M = -0.00195
"""Translation along z from the last pair to the tool tip (seed)."""


@dataclass(frozen=True)
class JointLimits:
    """Position range and speed limit of one commanded joint (SI units)."""

    lower: float
    upper: float
    max_velocity: float


def _default_limits() -> dict[str, JointLimits]:
    deg = math.pi / 180.0
    return {
        "q1": JointLimits(-0.05, 0.05, 0.1),
        "q2": JointLimits(-0.05, 0.05, 0.1),
        "q3": JointLimits(-0.05, 0.05, 0.1),
        "q4": JointLimits(-30 * deg, 30 * deg, 1.0),
        "q5": JointLimits(-30 * deg, 30 * deg, 1.0),
        "q6": JointLimits(-45 * deg, 45 * deg, 2.0),
        "q7": JointLimits(-45 * deg, 45 * deg, 2.0),
    }


@dataclass(frozen=True)
class ToolConfig:
    """Tool shaft and FBG sensor placement, along the shaft axis measured from frame "1_2".

    Positive distances go up the shaft (+z of "1_2"), away from the snake.
    """

    shaft_radius_m: float = 0.00045
    """The I²RIS is 0.9 mm across."""
    shaft_length_m: float = 0.05
    """Visible shaft above "1_2"; longer than any insertion."""
    fbg_I_m: float = 0.0005
    """FBG set I, on the shaft just above the snake: inside the eye once inserted."""
    fbg_II_m: float = 0.025
    """FBG set II, outside the eye for every insertion the limits allow."""
    fbg_III_m: float = 0.035
    """FBG set III; Δl = fbg_III_m - fbg_II_m."""


@dataclass(frozen=True)
class OrbitConfig:
    """The globe's suspension in the orbit: a rotational spring-damper about its centre.

    Robinson (1964, J. Physiol. 174: 245) found the globe in its orbit heavily overdamped,
    little affected by its own mass, with a mechanical bandwidth of about 1 Hz; its dominant
    time constant is about 0.2 s (viscosity over stiffness). The awake orbit's static
    stiffness is about 0.45 gf/deg plus 0.3 gf/deg of muscle tone at fixation (Quaia et al.
    2009, J. Neurophysiol., PMC1785298), i.e. 7 mN/deg tangential at the globe's surface.
    In surgery the speculum, the conjunctiva and the light pipe in a second port hold the
    globe as well; we take 0.0165 N·m/rad (about 2.5 times the awake orbit), so that 100 mN
    lateral at the port (11.5 mm from the centre) turns the eye by 4°, and keep Robinson's
    0.2 s for the damping. The mass is the globe's (7.5 g, a sphere of 12 mm radius).
    """

    stiffness_Nm_rad: float = 0.0165
    damping_Nms_rad: float = 0.0033
    mass_kg: float = 0.0075

    @property
    def inertia_kgm2(self) -> float:
        """A solid sphere of the globe's radius (12 mm): 2/5 m r²."""
        return 0.4 * self.mass_kg * 0.012**2


@dataclass(frozen=True)
class EyeConfig:
    """Eye phantom geometry (anatomical frame: origin at the globe centre, +z out of the cornea).

    The globe's rest pose is registered to the robot (the seed's assumption); the globe turns
    about its centre in the orbit (``orbit``), loaded by the tool and by the patient.
    """

    outer_radius_m: float = 0.012
    """Globe about 24 mm across."""
    wall_thickness_m: float = 0.001
    """Sclera and choroid."""
    retina_thickness_m: float = 0.00025
    """Retina on the inner wall; its inner surface (the ILM) is the "retina surface"."""
    limbus_radius_m: float = 0.00575
    """Cornea about 11.5 mm across."""
    port_behind_limbus_m: float = 0.004
    """Sclerotomy about 4 mm behind the limbus, measured along the globe's surface."""
    port_azimuth_rad: float = 0.0
    """Where around the optical axis the port sits (0: toward anatomical +x)."""
    lens_center_m: float = 0.0064
    """Lens centre on the optical axis, from the globe centre."""
    lens_semi_axes_m: tuple[float, float, float] = (0.0048, 0.0048, 0.0021)
    """Lens about 9.6 mm across and 4.2 mm thick."""
    lens_margin_m: float = 0.0005
    """Keep-out margin around the lens."""
    center_world_m: tuple[float, float, float] | None = None
    """Globe centre in the world; None registers it to the robot's home (see kinematics)."""
    home_tip_depth_m: float = 0.001
    """With center_world_m None: how far the home tip is inside the retina surface."""
    orbit: OrbitConfig = field(default_factory=OrbitConfig)
    """The globe turns about its centre on this spring-damper (server/plant/patient.py)."""

    @property
    def inner_radius_m(self) -> float:
        return self.outer_radius_m - self.wall_thickness_m

    @property
    def retina_radius_m(self) -> float:
        return self.inner_radius_m - self.retina_thickness_m

    @property
    def port_radius_m(self) -> float:
        """The RCM point sits in the middle of the wall."""
        return self.outer_radius_m - 0.5 * self.wall_thickness_m

    @property
    def port_polar_angle_rad(self) -> float:
        """Angle between the optical axis and the port, seen from the globe centre."""
        limbus = math.asin(self.limbus_radius_m / self.outer_radius_m)
        return limbus + self.port_behind_limbus_m / self.outer_radius_m


@dataclass(frozen=True)
class RobotConfig:
    """All robot numbers. One instance per process; immutable."""

    limits: dict[str, JointLimits] = field(default_factory=_default_limits)
    tool: ToolConfig = field(default_factory=ToolConfig)
    eye: EyeConfig = field(default_factory=EyeConfig)

    def lower(self) -> list[float]:
        return [self.limits[n].lower for n in JOINT_NAMES]

    def upper(self) -> list[float]:
        return [self.limits[n].upper for n in JOINT_NAMES]

    def max_velocity(self) -> list[float]:
        return [self.limits[n].max_velocity for n in JOINT_NAMES]
