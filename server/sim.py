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
from server.model import EYE_JOINTS, SERVO_GAINS, SNAKE_BODIES, joint_map, load_model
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
        self.eye_body = self.model.body("eye").id
        self.port_site = self.model.site("sclerotomy").id
        eye_adr = [int(self.model.jnt_qposadr[self.model.joint(j).id]) for j in EYE_JOINTS]
        self._eye_adr = slice(eye_adr[0], eye_adr[0] + 3)
        assert eye_adr == list(range(eye_adr[0], eye_adr[0] + 3)), "eye hinges in a row"
        self._jac_port = np.zeros((3, self.model.nv))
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

    def eye_angles(self) -> np.ndarray:
        """The globe's hinge angles (about world x, y, z; ``eye_motion.rotation_from_gimbal``)."""
        return self.data.qpos[self._eye_adr].copy()

    def eye_rotation(self) -> np.ndarray:
        """The globe's rotation away from its registered pose (world, about its centre)."""
        return self.data.xmat[self.eye_body].reshape(3, 3) @ self.eye.R_world_anat.T

    def port_world(self) -> np.ndarray:
        """Where the sclerotomy is now (it moves with the globe)."""
        return self.data.site_xpos[self.port_site].copy()

    def set_orbit_rest(self, angles: npt.ArrayLike) -> None:
        """The orbit's rest pose (the patient's motion): the springs' reference angles."""
        self.model.qpos_spring[self._eye_adr] = angles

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

    def _point_velocity(self, p: np.ndarray, body: int) -> np.ndarray:
        mujoco.mj_jac(self.model, self.data, self._jac, None, p, body)
        return self._jac @ self.data.qvel

    def _apply_tissue(self) -> ContactTruth:
        tissue = self.sim_config.tissue
        data = self.data
        eye = self.eye
        data.xfrc_applied[self.tip_body] = 0.0
        data.xfrc_applied[self.shaft_body] = 0.0
        data.xfrc_applied[self.eye_body] = 0.0
        # Retina under the tip: force along the inward normal, growing with indentation.
        p_tip = data.site_xpos[self.tip_site].copy()
        rel = p_tip - eye.center_world
        r = math.sqrt(float(rel @ rel))
        indentation = r - eye.retina_radius
        f_tip = np.zeros(3)
        n_contact = None
        if indentation > 0.0 and r > 1e-9:
            n_out = rel / r
            rate = float(self._point_velocity(p_tip, self.tip_body) @ n_out)
            magnitude = (
                tissue.retina_stiffness_N_m * indentation + tissue.retina_damping_Ns_m * rate
            )
            if magnitude > 0.0:
                f_tip = -magnitude * n_out
                n_contact = -n_out
                self._apply(self.tip_body, f_tip, p_tip)
                self._apply(self.eye_body, -f_tip, p_tip)  # Radial: it cannot turn the globe.
        # Sclera: the shaft's lateral offset from the port (where the globe has it now) loads
        # the eye wall; the wall's reaction turns the globe.
        R = data.xmat[self.shaft_body].reshape(3, 3)
        p0 = data.xpos[self.shaft_body]
        z = R[:, 2]
        port = data.site_xpos[self.port_site]
        s = float((port - p0) @ z)
        f_sclera = np.zeros(3)
        p_sclera = None
        offset_norm = 0.0
        if s > 0.0:
            p_sclera = p0 + s * z
            offset = p_sclera - port
            offset -= (offset @ z) * z
            offset_norm = math.sqrt(float(offset @ offset))
            v = self._point_velocity(p_sclera, self.shaft_body)
            mujoco.mj_jac(self.model, data, self._jac_port, None, port, self.eye_body)
            v -= self._jac_port @ data.qvel  # Relative to the wall, which moves with the globe.
            v -= (v @ z) * z
            f_sclera = -tissue.sclera_stiffness_N_m * offset - tissue.sclera_damping_Ns_m * v
            self._apply(self.shaft_body, f_sclera, p_sclera)
            self._apply(self.eye_body, -f_sclera, p_sclera)
        return ContactTruth(
            f_tip, f_sclera, p_sclera, max(indentation, 0.0), offset_norm, n_contact
        )

    def _apply(self, body: int, force: np.ndarray, point: np.ndarray) -> None:
        rx, ry, rz = (point - self.data.xipos[body]).tolist()
        fx, fy, fz = force.tolist()
        frc = self.data.xfrc_applied[body]
        frc[:3] += force
        frc[3:] += (ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx)


__all__ = ["JOINT_NAMES", "ContactTruth", "SimConfig", "Simulation", "TissueConfig"]
