"""The MuJoCo model of SHER + I²RIS + eye phantom, built as a ``mujoco.MjSpec`` from the seed's
numbers.

``build_spec`` builds the model from ``RobotConfig``; ``load_model`` compiles it (full double
precision) and ``build_mjcf`` is MuJoCo's MJCF of it. ``assets/sher_iris_eye.xml`` is that
MJCF for the default configuration (a test checks they agree); MuJoCo's writer keeps six
significant digits, so the file is the model to about 1e-7 (the eye's orientation, the joint
ranges). Frames follow the seed's
F1..F12 literally: every F_k = [R, p] is a body with ``pos = p`` and, where R depends on a
joint, a hinge at the body origin, so the body frame *is* the seed's frame.

The four-bar is the seed URDF's mirrored joints: hinges q5 (F8), q5b = -q5 (F9) and
q5c = q5 (F10), coupled by joint equalities. The snake is 12 rolling joints, each two
half-transforms (24 hinges), coupled so that every hinge turns by q6/12 (y) or q7/12 (x).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

from server.model.eye import EyeGeometry, register_eye
from server.model.kinematics import snake_axes
from server.model.robot_config import (
    JOINT_NAMES,
    SNAKE_PAIR_OFFSETS_M,
    SNAKE_PAIRS,
    SNAKE_TIP_OFFSET_M,
    RobotConfig,
)

ASSETS = Path(__file__).resolve().parents[2] / "assets"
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

_LINK = (0.75, 0.77, 0.8, 1.0)
_DARK = (0.35, 0.37, 0.42, 1.0)
_TOOL = (0.85, 0.65, 0.2, 1.0)
_SITE_SIZE = 0.0002

_BOX = mujoco.mjtGeom.mjGEOM_BOX
_CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
_CYLINDER = mujoco.mjtGeom.mjGEOM_CYLINDER
_MESH = mujoco.mjtGeom.mjGEOM_MESH
_SLIDE = mujoco.mjtJoint.mjJNT_SLIDE
_HINGE = mujoco.mjtJoint.mjJNT_HINGE
_X, _Y, _Z = (1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)
EYE_MESHES = ("eye_globe", "eye_cornea", "eye_retina", "eye_lens", "eye_port")
EYE_JOINTS = ("eye_rx", "eye_ry", "eye_rz")
"""The globe's three hinges about its centre, about world x, y, z at the registered pose
(last in qpos and qvel, after the robot's 31 joints; the coupling C leaves them at 0)."""


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(R, dtype=float).reshape(9))
    return quat


def _snake_axis(joint: str) -> str:
    return snake_axes()[SNAKE_JOINTS.index(joint) // 2]


def _body(parent: mujoco.MjsBody, name: str, pos) -> mujoco.MjsBody:
    """A body compensating its own weight (the robot holds its pose when unpowered)."""
    return parent.add_body(name=name, pos=pos, gravcomp=1.0)


def _site(body: mujoco.MjsBody, name: str, pos=(0.0, 0.0, 0.0), size: float = _SITE_SIZE):
    site = body.add_site(name=name, pos=pos)
    site.size[0] = size  # As MJCF's size="…": the other entries keep their defaults.
    return site


def _add_snake(shaft: mujoco.MjsBody, config: RobotConfig) -> None:
    """Nested bodies of the snake, each a half-transform of the seed."""
    radius = config.tool.shaft_radius_m
    bend = {"y": config.limits["q6"], "x": config.limits["q7"]}
    body = shaft
    for k, axis_name in enumerate(snake_axes()):
        axis = _Y if axis_name == "y" else _X
        lim = bend[axis_name]
        lo, hi = lim.lower / SNAKE_PAIRS, lim.upper / SNAKE_PAIRS
        for half, offset in enumerate(SNAKE_PAIR_OFFSETS_M):
            name = SNAKE_BODIES[2 * k + half]
            body = _body(body, name, (0.0, 0.0, offset))
            body.add_joint(
                name=f"j_{name}",
                type=_HINGE,
                axis=axis,
                range=(lo, hi),
                armature=1e-6,
                damping=(1e-6, 0.0, 0.0),  # MuJoCo 4: damping and its polynomial.
            )
            # Each half carries half a link: a disc of the 0.9 mm tube around its hinge.
            body.add_geom(
                type=_CYLINDER,
                size=(radius, 0.0004, 0.0),
                mass=5e-6,
                rgba=_TOOL if half else (0.7, 0.5, 0.15, 1.0),
            )
    _site(body, "tip", (0.0, 0.0, SNAKE_TIP_OFFSET_M))
    body.add_geom(
        name="tip_geom",
        type=_CAPSULE,
        size=(radius * 0.9, 0.0, 0.0),
        fromto=(0.0, 0.0, 0.0, 0.0, 0.0, SNAKE_TIP_OFFSET_M),
        mass=1e-5,
        rgba=_TOOL,
    )


def _add_robot(world: mujoco.MjsBody, config: RobotConfig) -> None:
    """SHER's stages and four-bar, the tool's shaft, then the snake (``_add_snake``)."""
    lim = config.limits
    tool = config.tool

    def joint(body: mujoco.MjsBody, name: str, kind, axis, armature: float) -> None:
        body.add_joint(
            name=name, type=kind, axis=axis, range=(lim[name].lower, lim[name].upper),
            armature=armature,
        )  # fmt: skip

    def box(body: mujoco.MjsBody, pos, size, mass: float, rgba) -> None:
        body.add_geom(type=_BOX, pos=pos, size=size, mass=mass, rgba=rgba)

    def capsule(body: mujoco.MjsBody, fromto, radius: float, mass: float, rgba) -> None:
        body.add_geom(type=_CAPSULE, fromto=fromto, size=(radius, 0.0, 0.0), mass=mass, rgba=rgba)

    base = _body(world, "base_plate", (0.0, 0.0, 0.0))
    box(base, (0, 0.06, 0.00635), (0.08, 0.1, 0.00635), 2.0, _DARK)
    linear_1 = _body(base, "linear_1", (0, 0, 0.0127))
    box(linear_1, (0, 0.06, 0.02), (0.05, 0.09, 0.02), 1.0, _LINK)
    spacer = _body(linear_1, "spacer", (0, 0, 0.04725))
    joint(spacer, "q1", _SLIDE, _Y, 2.0)
    box(spacer, (0, 0.06, 0.00635), (0.05, 0.07, 0.00635), 0.5, _DARK)
    linear_2 = _body(spacer, "linear_2", (0, 0, 0.0127))
    box(linear_2, (0, 0.06, 0.02), (0.09, 0.05, 0.02), 1.0, _LINK)
    z_stage = _body(linear_2, "z_stage", (0, 0.0075, 0.04725))
    joint(z_stage, "q2", _SLIDE, _X, 2.0)
    box(z_stage, (0, 0.03, 0.08), (0.03, 0.03, 0.08), 1.0, _LINK)
    linear_3 = _body(z_stage, "linear_3", (0, 0.058, 0.15858))
    box(linear_3, (0, 0.02, -0.05), (0.02, 0.02, 0.05), 0.5, _DARK)
    rotary = _body(linear_3, "rotary_stage", (0, 0.04725, 0))
    joint(rotary, "q3", _SLIDE, _Z, 2.0)
    disc = rotary.add_geom(
        type=_CYLINDER, pos=(0, 0.03, 0), size=(0.03, 0.03, 0.0), mass=0.5, rgba=_LINK
    )
    disc.alt.type = mujoco.mjtOrientation.mjORIENTATION_EULER
    disc.alt.euler[:] = (1.5708, 0.0, 0.0)
    sher = _body(rotary, "SHER_base", (0, 0.063, 0))
    joint(sher, "q4", _HINGE, _Y, 0.05)
    box(sher, (0, 0.15, 0.0075), (0.012, 0.15, 0.0075), 0.5, _LINK)
    horizontal = _body(sher, "SHER_horizontal1", (0, 0.304, 0.015))
    joint(horizontal, "q5", _HINGE, _X, 0.02)
    capsule(horizontal, (0, 0, 0, 0, -0.023, 0.048), 0.006, 0.1, _DARK)
    # The four-bar's mirrored joints (no range of their own: coupled to q5).
    vertical = _body(horizontal, "SHER_vertical1", (0, -0.023, 0.048))
    vertical.add_joint(name="q5b", type=_HINGE, axis=_X, armature=0.02)
    capsule(vertical, (0, 0, 0, 0, 0.12, -0.015), 0.006, 0.1, _LINK)
    iris = _body(vertical, "IRIS", (0, 0.120, -0.015))
    iris.add_joint(name="q5c", type=_HINGE, axis=_X, armature=0.02)
    box(iris, (0, 0.011, -0.02), (0.008, 0.012, 0.02), 0.1, _DARK)
    snake_1 = _body(iris, "Snake_1", (0, 0.02177, -0.07628))
    capsule(snake_1, (0, -0.02177, 0.07628, 0, 0, 0), 0.003, 0.05, _LINK)
    shaft = _body(snake_1, "1_2", (0, 0.02177, -0.07628))
    length = tool.shaft_length_m
    capsule(shaft, (0, -0.02177, 0.07628, 0, 0, length), 0.002, 0.02, _DARK)
    shaft.add_geom(
        name="shaft",
        type=_CYLINDER,
        size=(tool.shaft_radius_m, length / 2, 0.0),
        pos=(0, 0, length / 2),
        mass=0.002,
        rgba=_TOOL,
    )
    _site(shaft, "snake_base")
    _site(shaft, "shaft_top", (0, 0, length))
    _site(shaft, "fbg_I", (0, 0, tool.fbg_I_m))
    _site(shaft, "fbg_II", (0, 0, tool.fbg_II_m))
    _site(shaft, "fbg_III", (0, 0, tool.fbg_III_m))
    _add_snake(shaft, config)


def _add_eye(world: mujoco.MjsBody, eye: EyeGeometry) -> None:
    """The globe: a body turning about its centre on the orbit's spring-damper.

    Three hinges about the world axes (at the registered pose) make a gimbal: nq = nv, so
    the robot's coupling ``qpos = C q`` keeps its shape; for the few degrees the globe turns
    the gimbal is a rotation vector to second order. MuJoCo's Euler integrator takes joint
    damping implicitly, so the orbit's fast time constant (J/B, 0.1 ms) is stable at 1 ms.
    """
    orbit = eye.config.orbit
    port_local = eye.R_world_anat.T @ (eye.port_world - eye.center_world)
    body = world.add_body(
        name="eye",
        pos=eye.center_world.tolist(),
        quat=_quat_from_matrix(eye.R_world_anat).tolist(),
    )
    body.explicitinertial = True
    body.ipos = np.zeros(3)  # The centre of mass is the centre of rotation.
    body.mass = orbit.mass_kg
    body.inertia = np.full(3, orbit.inertia_kgm2)
    for name, axis in zip(EYE_JOINTS, np.eye(3), strict=True):
        body.add_joint(
            name=name,
            type=_HINGE,
            axis=(eye.R_world_anat.T @ axis).tolist(),
            stiffness=(orbit.stiffness_Nm_rad, 0.0, 0.0),
            damping=(orbit.damping_Nms_rad, 0.0, 0.0),
        )
    for mesh, rgba in zip(
        EYE_MESHES,
        (
            (0.95, 0.92, 0.88, 0.25),
            (0.7, 0.85, 1.0, 0.2),
            (0.85, 0.35, 0.3, 0.55),
            (0.6, 0.8, 1.0, 0.35),
            (0.1, 0.8, 0.3, 1.0),
        ),
        strict=True,
    ):
        body.add_geom(name=mesh, type=_MESH, meshname=mesh, rgba=rgba)
    _site(body, "eye_center", size=0.0003)
    _site(body, "sclerotomy", port_local, size=0.0003)


def _add_couplings(spec: mujoco.MjSpec) -> None:
    """Joint equalities: the four-bar (q5b = -q5, q5c = q5) and every snake hinge equal to
    its axis's first hinge."""
    pairs = [("q5b", "q5", -1.0), ("q5c", "q5", 1.0)]
    for joint in SNAKE_JOINTS:
        master = SNAKE_MASTER[_snake_axis(joint)]
        if joint != master:
            pairs.append((joint, master, 1.0))
    for joint1, joint2, ratio in pairs:
        eq = spec.add_equality(
            type=mujoco.mjtEq.mjEQ_JOINT, name1=joint1, name2=joint2, solref=(0.002, 1.0)
        )
        eq.data[:5] = (0.0, ratio, 0.0, 0.0, 0.0)  # polycoef: joint1 = ratio * joint2.


def build_spec(config: RobotConfig | None = None, meshdir: str | None = None) -> mujoco.MjSpec:
    """The full model for ``config`` (defaults serve a new user) as a ``mujoco.MjSpec``.

    ``meshdir`` defaults to the absolute mesh folder; ``write_mjcf`` uses a relative one.
    """
    config = config or RobotConfig()
    spec = mujoco.MjSpec()
    spec.modelname = "sher_iris_eye"
    spec.compiler.degree = False
    spec.compiler.autolimits = True
    spec.meshdir = meshdir or str(MESH_DIR)
    spec.modelfiledir = str(ASSETS)  # A relative meshdir is relative to the committed file.
    spec.option.timestep = 0.001
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_EULER
    spec.option.gravity[:] = (0.0, 0.0, -9.81)
    spec.option.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONTACT
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    spec.default.geom.contype = 0
    spec.default.geom.conaffinity = 0
    spec.default.geom.density = 0.0
    for mesh in EYE_MESHES:
        spec.add_mesh(name=mesh, file=f"{mesh}.stl")
    world = spec.worldbody
    world.add_light(pos=(0.3, 0.3, 1.0), dir=(-0.3, -0.3, -1.0))
    _add_robot(world, config)
    _add_eye(world, register_eye(config))
    _add_couplings(spec)
    _add_servos(spec)
    return spec


def build_mjcf(config: RobotConfig | None = None, meshdir: str | None = None) -> str:
    """MJCF text of the full model for ``config`` (``build_spec`` written out)."""
    return build_spec(config, meshdir).to_xml()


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


def _add_servos(spec: mujoco.MjSpec) -> None:
    joints = ("q1", "q2", "q3", "q4", "q5", SNAKE_MASTER["y"], SNAKE_MASTER["x"])
    for name, joint, (kp, kv) in zip(JOINT_NAMES, joints, SERVO_GAINS.values(), strict=True):
        servo = spec.add_actuator(
            name=f"servo_{name}", target=joint, trntype=mujoco.mjtTrn.mjTRN_JOINT
        )
        servo.set_to_position(kp=kp, kv=kv)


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
    return build_spec(config).compile()


__all__ = [
    "EYE_JOINTS",
    "JOINT_NAMES",
    "MJCF_PATH",
    "SITES",
    "SNAKE_BODIES",
    "SNAKE_JOINTS",
    "JointMap",
    "build_mjcf",
    "build_spec",
    "joint_map",
    "load_model",
    "write_mjcf",
]
