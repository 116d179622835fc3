"""MuJoCo simulation of SHER + I²RIS in the eye, with position servos and tissue contact.

The servos follow the IK's commanded q the way the seed's Gazebo position controllers
did; the coupled four-bar and snake joints follow their masters through the model's
equality constraints. Tissue forces are computed from the state before every physics
step and applied to the tool bodies (``xfrc_applied``), so they act inside the step.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import msgspec
import mujoco
import numpy as np
import numpy.typing as npt

from server.eye import EyeGeometry
from server.kinematics import TOOL_AXIS, check_vector
from server.model import EYE_JOINTS, SERVO_GAINS, SNAKE_BODIES, joint_map, load_model
from server.ranges import check_ranges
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

    def __post_init__(self) -> None:
        check_ranges(
            self,
            non_negative=(
                "retina_stiffness_N_m",
                "retina_damping_Ns_m",
                "sclera_stiffness_N_m",
                "sclera_damping_Ns_m",
            ),
        )


@dataclass(frozen=True)
class SimConfig:
    timestep_s: float = 0.001
    """Physics step (≤ 1 ms)."""
    substeps: int = 0
    """Physics steps per control tick; 0: as many as the control period holds (1 at 1 kHz,
    4 at 250 Hz), so simulated time always advances by the tick. A number given must fit:
    ``timestep_s × substeps`` is the control period (``ServerConfig`` checks it)."""
    tissue: TissueConfig = field(default_factory=TissueConfig)

    def __post_init__(self) -> None:
        check_ranges(self, positive=("timestep_s",), non_negative=("substeps",))

    def steps_per_tick(self, period_s: float) -> int:
        """Physics steps in one control period of ``period_s``.

        Raises:
            ValueError: If ``timestep_s × substeps`` is not the period (to 1 ppm).
        """
        n = self.substeps or max(1, round(period_s / self.timestep_s))
        if abs(n * self.timestep_s - period_s) > 1e-6 * period_s:
            raise ValueError(
                f"sim.timestep_s × sim.substeps ({self.timestep_s:g} s × {n}) must be the "
                f"control period 1/loop.rate_hz ({period_s:g} s): the simulation would run "
                f"at {n * self.timestep_s / period_s:.3g}× the loop's time"
            )
        return n


class ContactTruth(msgspec.Struct, frozen=True):
    """Ground-truth tissue loads on the tool (world frame, N), for validation; a frozen msgspec
    Struct, built every step at a fraction of a frozen dataclass's cost."""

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


def _wrench(force: Sequence[float], point: Sequence[float], com: Sequence[float]) -> list[float]:
    """[f, (point - com) × f]: the force at ``point`` as xfrc_applied's force and torque."""
    fx, fy, fz = force
    rx, ry, rz = point[0] - com[0], point[1] - com[1], point[2] - com[2]
    return [fx, fy, fz, ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx]


class Simulation:
    """One MuJoCo model and data; only the control loop calls ``step``."""

    def __init__(
        self, config: RobotConfig, sim: SimConfig, eye: EyeGeometry, period_s: float = 0.001
    ):
        """``period_s``: the control period; each :meth:`step` advances the physics by it."""
        self.config = config
        self.sim_config = sim
        self.substeps = sim.steps_per_tick(period_s)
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
        self._jac_tip = np.zeros((3, self.model.nv))
        self._jac_sclera = np.zeros((2, 3, self.model.nv))
        """Point Jacobians of the shaft at the port and of the port on the globe."""
        self._qdd = np.zeros(self.model.nv)
        self._center = tuple(eye.center_world.tolist())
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

        ``mj_step`` leaves the poses (``xpos``, ``site_xpos``, ...) at the state before its
        integration; the closing ``mj_kinematics`` brings them to the new ``qpos`` that the
        loop reads. The Jacobians of the next step's tissue forces keep the previous step's
        ``cdof`` (``mj_kinematics`` does not update it), as they always have.
        """
        model, data = self.model, self.data
        h = self.sim_config.timestep_s
        q_ref, qd_ref = self._q_ref, self._qd_ref
        for k in range(self.substeps):
            if k:  # The velocity changes to qd_cmd during the first substep, then holds.
                q_ref, qd_ref = q_ref + qd_cmd * h, qd_cmd
            np.matmul(self.jm.C, (qd_cmd - qd_ref) / h, out=self._qdd)
            mujoco.mj_mulM(model, data, data.qfrc_applied, self._qdd)
            np.multiply(self._ctrl_scale, q_ref + self._lead * qd_ref, out=data.ctrl)
            self.truth = self._apply_tissue()
            mujoco.mj_step(model, data)
        self._q_ref = q_cmd.copy()
        self._qd_ref = qd_cmd.copy()
        mujoco.mj_kinematics(model, data)
        return self.truth

    def _apply_tissue(self) -> ContactTruth:
        """Retina and sclera spring-dampers from the current state, into ``xfrc_applied``.

        Retina: ``f = -(k_r δ + c_r δ̇) n_out`` while ``δ = |p_tip - c| - r_retina > 0`` and
        the magnitude is positive. Sclera: with the shaft point nearest the port
        ``p_s = p_0 + ((p_port - p_0)·z) z`` (when that is up the shaft from its body origin),
        ``f = -k_s e - c_s v``, ``e`` and ``v`` the lateral offset and velocity of ``p_s``
        relative to the port. The globe gets each reaction at the same point. 3-vectors are
        plain floats: numpy's per-call overhead dwarfs their arithmetic.
        """
        tissue = self.sim_config.tissue
        data = self.data
        qvel = data.qvel
        zero = [0.0] * 6
        w_tip, w_shaft, w_eye = zero, zero, zero
        # Retina under the tip: force along the inward normal, growing with indentation.
        p_tip = data.site_xpos[self.tip_site]
        px, py, pz = p_tip.tolist()
        cx, cy, cz = self._center
        rx, ry, rz = px - cx, py - cy, pz - cz
        r = math.sqrt(rx * rx + ry * ry + rz * rz)
        indentation = r - self.eye.retina_radius
        f_tip = zero[:3]
        n_contact = None
        if indentation > 0.0 and r > 1e-9:
            nx, ny, nz = rx / r, ry / r, rz / r  # n_out
            mujoco.mj_jac(self.model, data, self._jac_tip, None, p_tip, self.tip_body)
            vx, vy, vz = (self._jac_tip @ qvel).tolist()
            magnitude = tissue.retina_stiffness_N_m * indentation + tissue.retina_damping_Ns_m * (
                vx * nx + vy * ny + vz * nz
            )
            if magnitude > 0.0:
                f_tip = [-magnitude * nx, -magnitude * ny, -magnitude * nz]
                n_contact = np.array([-nx, -ny, -nz])
                w_tip = _wrench(f_tip, (px, py, pz), data.xipos[self.tip_body].tolist())
                # Radial: it cannot turn the globe.
                w_eye = _wrench(
                    [-f for f in f_tip], (px, py, pz), data.xipos[self.eye_body].tolist()
                )
        # Sclera: the shaft's lateral offset from the port (where the globe has it now) loads
        # the eye wall; the wall's reaction turns the globe.
        xmat = data.xmat[self.shaft_body].tolist()
        z0, z1, z2 = xmat[2], xmat[5], xmat[8]
        o0, o1, o2 = data.xpos[self.shaft_body].tolist()
        port = data.site_xpos[self.port_site]
        q0, q1, q2 = port.tolist()
        s = (q0 - o0) * z0 + (q1 - o1) * z1 + (q2 - o2) * z2
        f_sclera = zero[:3]
        p_sclera = None
        offset_norm = 0.0
        if s > 0.0:
            p_s = (o0 + s * z0, o1 + s * z1, o2 + s * z2)
            e0, e1, e2 = p_s[0] - q0, p_s[1] - q1, p_s[2] - q2
            a = e0 * z0 + e1 * z1 + e2 * z2
            e0, e1, e2 = e0 - a * z0, e1 - a * z1, e2 - a * z2
            offset_norm = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
            p_sclera = np.array(p_s)
            jac = self._jac_sclera
            mujoco.mj_jac(self.model, data, jac[0], None, p_sclera, self.shaft_body)
            mujoco.mj_jac(self.model, data, jac[1], None, port, self.eye_body)
            # Relative to the wall, which moves with the globe.
            (v0, v1, v2), (u0, u1, u2) = (jac @ qvel).tolist()
            v0, v1, v2 = v0 - u0, v1 - u1, v2 - u2
            a = v0 * z0 + v1 * z1 + v2 * z2
            v0, v1, v2 = v0 - a * z0, v1 - a * z1, v2 - a * z2
            k, c = tissue.sclera_stiffness_N_m, tissue.sclera_damping_Ns_m
            f_sclera = [-k * e0 - c * v0, -k * e1 - c * v1, -k * e2 - c * v2]
            w_shaft = _wrench(f_sclera, p_s, data.xipos[self.shaft_body].tolist())
            w_wall = _wrench([-f for f in f_sclera], p_s, data.xipos[self.eye_body].tolist())
            w_eye = [x + y for x, y in zip(w_eye, w_wall, strict=True)]
        xfrc = data.xfrc_applied
        xfrc[self.tip_body] = w_tip
        xfrc[self.shaft_body] = w_shaft
        xfrc[self.eye_body] = w_eye
        return ContactTruth(
            np.array(f_tip),
            np.array(f_sclera),
            p_sclera,
            max(indentation, 0.0),
            offset_norm,
            n_contact,
        )


__all__ = ["JOINT_NAMES", "ContactTruth", "SimConfig", "Simulation", "TissueConfig"]
