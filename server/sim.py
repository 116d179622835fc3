"""MuJoCo simulation of SHER + I²RIS in the eye, with position servos and tissue contact.

The servos follow the IK's commanded q the way the seed's Gazebo position controllers
did; the coupled four-bar and snake joints follow their masters through the model's
equality constraints. Tissue forces are computed from the state before every physics
step and applied to the tool bodies (``xfrc_applied``), so they act inside the step.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np
import numpy.typing as npt

from server.eye import EyeGeometry
from server.kinematics import TOOL_AXIS, check_vector
from server.model import SERVO_GAINS, SNAKE_BODIES, joint_map, load_model
from server.robot_config import JOINT_NAMES, RobotConfig


@dataclass(frozen=True)
class TissueConfig:
    """Linear spring-dampers for the retina under the tip and the sclera at the port.

    Retina: 7.5 mN (the damage threshold, Gupta et al. 1999) at 0.25 mm of indentation,
    i.e. 30 N/m, the order of ex-vivo retina/choroid indentation data for sub-millimetre
    probes; damping 0.05 N·s/m. Sclera: 120 mN (the default alarm) at 0.4 mm of lateral
    shaft offset in the port, 300 N/m. These are modelling choices, documented in
    docs/force_model.md, not measurements.
    """

    retina_stiffness_N_m: float = 30.0
    retina_damping_Ns_m: float = 0.05
    sclera_stiffness_N_m: float = 300.0
    sclera_damping_Ns_m: float = 0.2


@dataclass(frozen=True)
class SimConfig:
    timestep_s: float = 0.001
    """Physics step (≤ 1 ms)."""
    substeps: int = 1
    """Physics steps per control tick."""
    tissue: TissueConfig = field(default_factory=TissueConfig)


@dataclass(frozen=True)
class ContactTruth:
    """Ground-truth tissue loads on the tool (world frame, N), for validation."""

    f_world_tip: np.ndarray
    f_world_sclera: np.ndarray
    p_world_sclera: np.ndarray | None
    """Shaft point at the port (None while the shaft is not through it)."""
    retina_indentation_m: float
    port_offset_m: float
    n_world_contact: np.ndarray | None
    """Direction of the retina's force on the tool while in contact."""


def _zero_truth() -> ContactTruth:
    return ContactTruth(np.zeros(3), np.zeros(3), None, 0.0, 0.0, None)


class Simulation:
    """One MuJoCo model and data; only the control loop calls ``step``."""

    def __init__(self, config: RobotConfig, sim: SimConfig, eye: EyeGeometry):
        self.config = config
        self.sim_config = sim
        self.eye = eye
        self.model = load_model(config)
        self.model.opt.timestep = sim.timestep_s
        self.data = mujoco.MjData(self.model)
        self.jm = joint_map(self.model)
        self._lead = np.array([kv / kp for kp, kv in SERVO_GAINS.values()])
        self._ctrl_scale = 1.0 / self.jm.scale
        self.tip_site = self.model.site("tip").id
        self.tip_body = self.model.body(SNAKE_BODIES[-1]).id
        self.shaft_body = self.model.body("1_2").id
        self._jac = np.zeros((3, self.model.nv))
        self._site_ids: dict[str, int] = {}
        self.truth = _zero_truth()
        self.reset(np.zeros(7))

    @property
    def time(self) -> float:
        return float(self.data.time)

    def reset(self, q: npt.ArrayLike) -> None:
        q = check_vector("q", q, 7)
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = self.jm.to_qpos(q)
        self.data.ctrl[:] = self._ctrl_scale * q
        self._q_ref = q.copy()
        self._qd_ref = np.zeros(7)
        mujoco.mj_forward(self.model, self.data)
        self.truth = _zero_truth()

    def q(self) -> np.ndarray:
        """Measured commanded-joint positions (q6, q7 as total bends)."""
        return self.jm.from_qpos(self.data.qpos)

    def site_pose(self, name: str) -> tuple[np.ndarray, np.ndarray]:
        site = self._site_ids.get(name)
        if site is None:  # A named lookup costs several µs: once per name.
            site = self._site_ids[name] = self.model.site(name).id
        data = self.data
        return data.site_xpos[site].copy(), data.site_xmat[site].reshape(3, 3).copy()

    def tip(self) -> tuple[np.ndarray, np.ndarray]:
        """Simulated tip position and pointing direction (world)."""
        data = self.data
        return data.site_xpos[self.tip_site].copy(), data.site_xmat[self.tip_site].reshape(
            3, 3
        ) @ TOOL_AXIS

    def step(self, q_cmd: np.ndarray, qd_cmd: np.ndarray) -> ContactTruth:
        """Advance one control tick to ``q_cmd`` (reached at the tick's end).

        Computed-torque feed-forward: ``M·C·q̈_cmd`` on every joint supplies the inertial
        force of the commanded motion; the servos' PD acts on the error against the
        reference at the start of the step (``ctrl = q_ref + (kv/kp)·q̇_ref`` turns their
        ``-kv·q̇`` into ``kv·(q̇_ref - q̇)``). With explicit Euler the tracking is exact
        in the absence of disturbances; tissue loads and constraint softness remain.
        """
        h = self.sim_config.timestep_s
        q_ref, qd_ref = self._q_ref, self._qd_ref
        for _ in range(self.sim_config.substeps):
            # The velocity changes to qd_cmd during the first substep, then holds.
            qdd = (qd_cmd - qd_ref) / h
            mujoco.mj_mulM(self.model, self.data, self.data.qfrc_applied, self.jm.C @ qdd)
            self.data.ctrl[:] = self._ctrl_scale * (q_ref + self._lead * qd_ref)
            self.truth = self._apply_tissue()
            mujoco.mj_step(self.model, self.data)
            q_ref, qd_ref = q_ref + qd_cmd * h, qd_cmd
        self._q_ref = q_cmd.copy()
        self._qd_ref = qd_cmd.copy()
        mujoco.mj_kinematics(self.model, self.data)
        return self.truth

    def _point_velocity(self, p: np.ndarray, body: int) -> tuple[float, float, float]:
        mujoco.mj_jac(self.model, self.data, self._jac, None, p, body)
        v0, v1, v2 = (self._jac @ self.data.qvel).tolist()
        return v0, v1, v2

    def _apply_tissue(self) -> ContactTruth:
        """Tissue forces from the state now, applied to the tool bodies for the next step.

        3-vectors on plain floats (numpy's per-call cost is most of the time at this size).
        """
        tissue = self.sim_config.tissue
        data = self.data
        eye = self.eye
        frc = data.xfrc_applied
        frc[self.tip_body] = 0.0
        frc[self.shaft_body] = 0.0
        # Retina under the tip: force along the inward normal, growing with indentation.
        p_tip = data.site_xpos[self.tip_site].copy()
        t0, t1, t2 = p_tip.tolist()
        c0, c1, c2 = eye.center_world.tolist()
        e0, e1, e2 = t0 - c0, t1 - c1, t2 - c2
        r = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        indentation = r - eye.retina_radius
        f_tip = (0.0, 0.0, 0.0)
        n_contact = None
        if indentation > 0.0 and r > 1e-9:
            n0, n1, n2 = e0 / r, e1 / r, e2 / r
            w0, w1, w2 = self._point_velocity(p_tip, self.tip_body)
            rate = w0 * n0 + w1 * n1 + w2 * n2
            magnitude = (
                tissue.retina_stiffness_N_m * indentation + tissue.retina_damping_Ns_m * rate
            )
            if magnitude > 0.0:
                f_tip = (-magnitude * n0, -magnitude * n1, -magnitude * n2)
                n_contact = np.array((-n0, -n1, -n2))
                self._apply(self.tip_body, f_tip, (t0, t1, t2))
        # Sclera: the shaft's lateral offset from the port loads the eye wall.
        z0, z1, z2 = data.xmat[self.shaft_body, 2::3].tolist()
        b0, b1, b2 = data.xpos[self.shaft_body].tolist()
        o0, o1, o2 = eye.port_world.tolist()
        s = (o0 - b0) * z0 + (o1 - b1) * z1 + (o2 - b2) * z2
        f_sclera = (0.0, 0.0, 0.0)
        p_sclera = None
        offset_norm = 0.0
        if s > 0.0:
            q0, q1, q2 = b0 + s * z0, b1 + s * z1, b2 + s * z2
            p_sclera = np.array((q0, q1, q2))
            d0, d1, d2 = q0 - o0, q1 - o1, q2 - o2
            a = d0 * z0 + d1 * z1 + d2 * z2
            d0, d1, d2 = d0 - a * z0, d1 - a * z1, d2 - a * z2
            offset_norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            v0, v1, v2 = self._point_velocity(p_sclera, self.shaft_body)
            a = v0 * z0 + v1 * z1 + v2 * z2
            v0, v1, v2 = v0 - a * z0, v1 - a * z1, v2 - a * z2
            k, c = tissue.sclera_stiffness_N_m, tissue.sclera_damping_Ns_m
            f_sclera = (-k * d0 - c * v0, -k * d1 - c * v1, -k * d2 - c * v2)
            self._apply(self.shaft_body, f_sclera, (q0, q1, q2))
        return ContactTruth(
            np.array(f_tip),
            np.array(f_sclera),
            p_sclera,
            max(indentation, 0.0),
            offset_norm,
            n_contact,
        )

    def _apply(
        self, body: int, force: tuple[float, float, float], point: tuple[float, float, float]
    ) -> None:
        """Add a force at a point to the body's applied wrench (force, torque about its COM)."""
        c0, c1, c2 = self.data.xipos[body].tolist()
        rx, ry, rz = point[0] - c0, point[1] - c1, point[2] - c2
        fx, fy, fz = force
        frc = self.data.xfrc_applied[body]
        frc += (fx, fy, fz, ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx)


__all__ = ["JOINT_NAMES", "ContactTruth", "SimConfig", "Simulation", "TissueConfig"]
