"""The MuJoCo model of SHER + I²RIS + eye phantom, generated as MJCF from the seed's numbers.

``build_mjcf`` writes the model from ``RobotConfig``; ``assets/sher_iris_eye.xml`` is its
output for the default configuration (a test checks they agree). Frames follow the seed's
F1..F12 literally: every F_k = [R, p] is a body with ``pos = p`` and, where R depends on a
joint, a hinge at the body origin, so the body frame *is* the seed's frame.

The four-bar is the seed URDF's mirrored joints: hinges q5 (F8), q5b = -q5 (F9) and
q5c = q5 (F10), coupled by joint equalities. The snake is 12 rolling joints, each two
half-transforms (24 hinges), coupled so that every hinge turns by q6/12 (y) or q7/12 (x).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import mujoco
import numpy as np

from server.eye import EyeGeometry, register_eye
from server.kinematics import snake_axes
from server.robot_config import (
    JOINT_NAMES,
    SNAKE_PAIR_OFFSETS_M,
    SNAKE_PAIRS,
    SNAKE_TIP_OFFSET_M,
    RobotConfig,
)

ASSETS = Path(__file__).resolve().parent.parent / "assets"
MJCF_PATH = ASSETS / "sher_iris_eye.xml"
MESH_DIR = ASSETS / "meshes"

SNAKE_BODIES: tuple[str, ...] = tuple(
    f"snake_{k + 1:02d}{half}" for k in range(SNAKE_PAIRS) for half in "ab"
)
SNAKE_JOINTS: tuple[str, ...] = tuple(f"j_{b}" for b in SNAKE_BODIES)
SNAKE_MASTER = {"y": SNAKE_JOINTS[0], "x": SNAKE_JOINTS[2]}
"""The first hinge of each axis; q6 (q7) is SNAKE_PAIRS times its angle."""
SITES = (
    "tip",
    "snake_base",
    "shaft_top",
    "sclerotomy",
    "fbg_I",
    "fbg_II",
    "fbg_III",
    "eye_center",
)

_LINK = 'rgba="0.75 0.77 0.8 1"'
_DARK = 'rgba="0.35 0.37 0.42 1"'
_TOOL = 'rgba="0.85 0.65 0.2 1"'


def _f(values) -> str:
    return " ".join(f"{float(v):.9g}" for v in values)


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R, dtype=float).reshape(9))
    return quat


def _snake_axis(joint: str) -> str:
    return snake_axes()[SNAKE_JOINTS.index(joint) // 2]


def _snake_xml(config: RobotConfig) -> str:
    """Nested bodies of the snake, each a half-transform of the seed."""
    radius = config.tool.shaft_radius_m
    bend = {"y": config.limits["q6"], "x": config.limits["q7"]}
    lines: list[str] = []
    axes = snake_axes()
    for k in range(SNAKE_PAIRS):
        axis = "0 1 0" if axes[k] == "y" else "1 0 0"
        lo, hi = bend[axes[k]].lower / SNAKE_PAIRS, bend[axes[k]].upper / SNAKE_PAIRS
        for half, offset in enumerate(SNAKE_PAIR_OFFSETS_M):
            name = SNAKE_BODIES[2 * k + half]
            lines.append(f'<body name="{name}" pos="0 0 {offset:.9g}" gravcomp="1">')
            lines.append(
                f'<joint name="j_{name}" type="hinge" axis="{axis}" '
                f'range="{lo:.12g} {hi:.12g}" armature="1e-6" damping="1e-6"/>'
            )
            # Each half carries half a link: a disc of the 0.9 mm tube around its hinge.
            lines.append(
                f'<geom type="cylinder" size="{radius:.9g} 0.0004" mass="5e-6" '
                f'rgba="{"0.85 0.65 0.2 1" if half else "0.7 0.5 0.15 1"}"/>'
            )
    lines.append(f'<site name="tip" pos="0 0 {SNAKE_TIP_OFFSET_M:.9g}" size="0.0002"/>')
    lines.append(
        f'<geom name="tip_geom" type="capsule" size="{radius * 0.9:.9g}" '
        f'fromto="0 0 0 0 0 {SNAKE_TIP_OFFSET_M:.9g}" mass="1e-5" {_TOOL}/>'
    )
    lines.extend("</body>" for _ in range(2 * SNAKE_PAIRS))
    return "\n".join(lines)


def build_mjcf(config: RobotConfig | None = None, meshdir: str | None = None) -> str:
    """MJCF text of the full model for ``config`` (defaults serve a new user).

    ``meshdir`` defaults to the absolute mesh folder; ``write_mjcf`` uses a relative one.
    """
    config = config or RobotConfig()
    eye = register_eye(config)
    lim = config.limits
    tool = config.tool
    r = tool.shaft_radius_m
    shaft = tool.shaft_length_m

    def jrange(name: str) -> str:
        return f'range="{lim[name].lower:.9g} {lim[name].upper:.9g}"'

    q5r = jrange("q5")
    eye_xml = _eye_xml(eye)
    snake = _snake_xml(config)
    equalities = [
        '<joint joint1="q5b" joint2="q5" polycoef="0 -1 0 0 0" solref="0.002 1"/>',
        '<joint joint1="q5c" joint2="q5" polycoef="0 1 0 0 0" solref="0.002 1"/>',
    ]
    for joint in SNAKE_JOINTS:
        master = SNAKE_MASTER[_snake_axis(joint)]
        if joint != master:
            equalities.append(
                f'<joint joint1="{joint}" joint2="{master}" polycoef="0 1 0 0 0" solref="0.002 1"/>'
            )
    xml = f"""<mujoco model="sher_iris_eye">
  <compiler angle="radian" autolimits="true" meshdir={quoteattr(meshdir or str(MESH_DIR))}/>
  <option timestep="0.001" integrator="Euler" gravity="0 0 -9.81">
    <flag contact="disable"/>
  </option>
  <visual><global offwidth="640" offheight="480"/></visual>
  <default>
    <geom contype="0" conaffinity="0" density="0"/>
    <joint damping="0"/>
  </default>
  <asset>
    <mesh name="eye_globe" file="eye_globe.stl"/>
    <mesh name="eye_cornea" file="eye_cornea.stl"/>
    <mesh name="eye_retina" file="eye_retina.stl"/>
    <mesh name="eye_lens" file="eye_lens.stl"/>
    <mesh name="eye_port" file="eye_port.stl"/>
  </asset>
  <worldbody>
    <light pos="0.3 0.3 1.0" dir="-0.3 -0.3 -1"/>
    <body name="base_plate" gravcomp="1">
      <geom type="box" pos="0 0.06 0.00635" size="0.08 0.1 0.00635" mass="2" {_DARK}/>
      <body name="linear_1" pos="0 0 0.0127" gravcomp="1">
        <geom type="box" pos="0 0.06 0.02" size="0.05 0.09 0.02" mass="1" {_LINK}/>
        <body name="spacer" pos="0 0 0.04725" gravcomp="1">
          <joint name="q1" type="slide" axis="0 1 0" {jrange("q1")} armature="2"/>
          <geom type="box" pos="0 0.06 0.00635" size="0.05 0.07 0.00635" mass="0.5" {_DARK}/>
          <body name="linear_2" pos="0 0 0.0127" gravcomp="1">
            <geom type="box" pos="0 0.06 0.02" size="0.09 0.05 0.02" mass="1" {_LINK}/>
            <body name="z_stage" pos="0 0.0075 0.04725" gravcomp="1">
              <joint name="q2" type="slide" axis="1 0 0" {jrange("q2")} armature="2"/>
              <geom type="box" pos="0 0.03 0.08" size="0.03 0.03 0.08" mass="1" {_LINK}/>
              <body name="linear_3" pos="0 0.058 0.15858" gravcomp="1">
                <geom type="box" pos="0 0.02 -0.05" size="0.02 0.02 0.05" mass="0.5" {_DARK}/>
                <body name="rotary_stage" pos="0 0.04725 0" gravcomp="1">
                  <joint name="q3" type="slide" axis="0 0 1" {jrange("q3")} armature="2"/>
                  <geom type="cylinder" pos="0 0.03 0" euler="1.5708 0 0" size="0.03 0.03"
                        mass="0.5" {_LINK}/>
                  <body name="SHER_base" pos="0 0.063 0" gravcomp="1">
                    <joint name="q4" type="hinge" axis="0 1 0" {jrange("q4")} armature="0.05"/>
                    <geom type="box" pos="0 0.15 0.0075" size="0.012 0.15 0.0075" mass="0.5"
                          {_LINK}/>
                    <body name="SHER_horizontal1" pos="0 0.304 0.015" gravcomp="1">
                      <joint name="q5" type="hinge" axis="1 0 0" {q5r} armature="0.02"/>
                      <geom type="capsule" fromto="0 0 0 0 -0.023 0.048" size="0.006"
                            mass="0.1" {_DARK}/>
                      <body name="SHER_vertical1" pos="0 -0.023 0.048" gravcomp="1">
                        <joint name="q5b" type="hinge" axis="1 0 0" armature="0.02"/>
                        <geom type="capsule" fromto="0 0 0 0 0.12 -0.015" size="0.006"
                              mass="0.1" {_LINK}/>
                        <body name="IRIS" pos="0 0.120 -0.015" gravcomp="1">
                          <joint name="q5c" type="hinge" axis="1 0 0" armature="0.02"/>
                          <geom type="box" pos="0 0.011 -0.02" size="0.008 0.012 0.02"
                                mass="0.1" {_DARK}/>
                          <body name="Snake_1" pos="0 0.02177 -0.07628" gravcomp="1">
                            <geom type="capsule" fromto="0 -0.02177 0.07628 0 0 0" size="0.003"
                                  mass="0.05" {_LINK}/>
                            <body name="1_2" pos="0 0.02177 -0.07628" gravcomp="1">
                              <geom type="capsule" fromto="0 -0.02177 0.07628 0 0 {shaft:.9g}"
                                    size="0.002" mass="0.02" {_DARK}/>
                              <geom name="shaft" type="cylinder" size="{r:.9g} {shaft / 2:.9g}"
                                    pos="0 0 {shaft / 2:.9g}" mass="0.002" {_TOOL}/>
                              <site name="snake_base" size="0.0002"/>
                              <site name="shaft_top" pos="0 0 {shaft:.9g}" size="0.0002"/>
                              <site name="fbg_I" pos="0 0 {tool.fbg_I_m:.9g}" size="0.0002"/>
                              <site name="fbg_II" pos="0 0 {tool.fbg_II_m:.9g}" size="0.0002"/>
                              <site name="fbg_III" pos="0 0 {tool.fbg_III_m:.9g}" size="0.0002"/>
{snake}
                            </body>
                          </body>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
{eye_xml}
  </worldbody>
  <equality>
    {chr(10).join("    " + e for e in equalities).strip()}
  </equality>
  <actuator>
    {chr(10).join("    " + a for a in _servos()).strip()}
  </actuator>
</mujoco>
"""
    return xml


SERVO_GAINS: dict[str, tuple[float, float]] = {
    "q1": (2.0e5, 2.0e3),
    "q2": (2.0e5, 2.0e3),
    "q3": (2.0e5, 2.0e3),
    "q4": (4.0e3, 40.0),
    "q5": (6.0e3, 60.0),
    "q6": (0.4, 4.0e-3),
    "q7": (0.4, 4.0e-3),
}
"""Position-servo (kp, kv) per commanded joint: about 200 rad/s, critically damped for
the joint's inertia (stage armature, links; the snake's 12 coupled hinges)."""


def _servos() -> list[str]:
    joints = ("q1", "q2", "q3", "q4", "q5", SNAKE_MASTER["y"], SNAKE_MASTER["x"])
    return [
        f'<position name="servo_{name}" joint="{joint}" kp="{kp:.9g}" kv="{kv:.9g}"/>'
        for name, joint, (kp, kv) in zip(JOINT_NAMES, joints, SERVO_GAINS.values(), strict=True)
    ]


def _eye_xml(eye: EyeGeometry) -> str:
    quat = _quat_from_matrix(eye.R_world_anat)
    port_local = eye.R_world_anat.T @ (eye.port_world - eye.center_world)
    return f"""    <body name="eye" pos="{_f(eye.center_world)}" quat="{_f(quat)}">
      <geom name="eye_globe" type="mesh" mesh="eye_globe" rgba="0.95 0.92 0.88 0.25"/>
      <geom name="eye_cornea" type="mesh" mesh="eye_cornea" rgba="0.7 0.85 1.0 0.2"/>
      <geom name="eye_retina" type="mesh" mesh="eye_retina" rgba="0.85 0.35 0.3 0.55"/>
      <geom name="eye_lens" type="mesh" mesh="eye_lens" rgba="0.6 0.8 1.0 0.35"/>
      <geom name="eye_port" type="mesh" mesh="eye_port" rgba="0.1 0.8 0.3 1"/>
      <site name="eye_center" size="0.0003"/>
      <site name="sclerotomy" pos="{_f(port_local)}" size="0.0003"/>
    </body>"""


@dataclass(frozen=True)
class JointMap:
    """Map between the seven commanded joints q and MuJoCo's qpos (qpos = C·q)."""

    C: np.ndarray
    """(nq, 7) constant coupling matrix."""
    qpos_index: np.ndarray
    """qpos address of each commanded joint's MuJoCo joint (q6, q7: their first hinge)."""
    scale: np.ndarray
    """q = scale * qpos[qpos_index]."""

    def to_qpos(self, q: np.ndarray) -> np.ndarray:
        return self.C @ q

    def from_qpos(self, qpos: np.ndarray) -> np.ndarray:
        return self.scale * np.asarray(qpos)[self.qpos_index]


def joint_map(model: mujoco.MjModel) -> JointMap:
    """Coupling of every MuJoCo joint to the commanded joints."""
    C = np.zeros((model.nq, 7))

    def adr(name: str) -> int:
        return int(model.jnt_qposadr[model.joint(name).id])

    for i, name in enumerate(("q1", "q2", "q3", "q4")):
        C[adr(name), i] = 1.0
    C[adr("q5"), 4], C[adr("q5b"), 4], C[adr("q5c"), 4] = 1.0, -1.0, 1.0
    for joint in SNAKE_JOINTS:
        C[adr(joint), 5 if _snake_axis(joint) == "y" else 6] = 1.0 / SNAKE_PAIRS
    masters = (SNAKE_MASTER["y"], SNAKE_MASTER["x"])
    index = np.array([adr(n) for n in ("q1", "q2", "q3", "q4", "q5", *masters)])
    scale = np.array([1.0, 1.0, 1.0, 1.0, 1.0, SNAKE_PAIRS, SNAKE_PAIRS])
    return JointMap(C, index, scale)


def write_mjcf(path: Path = MJCF_PATH, config: RobotConfig | None = None) -> Path:
    """Write the model next to its meshes (``assets/sher_iris_eye.xml`` by default)."""
    path.write_text(build_mjcf(config, meshdir="meshes"))
    return path


def load_model(config: RobotConfig | None = None) -> mujoco.MjModel:
    """Compile the model for ``config``."""
    return mujoco.MjModel.from_xml_string(build_mjcf(config))


__all__ = [
    "JOINT_NAMES",
    "MJCF_PATH",
    "SITES",
    "SNAKE_BODIES",
    "SNAKE_JOINTS",
    "JointMap",
    "build_mjcf",
    "joint_map",
    "load_model",
    "write_mjcf",
]
