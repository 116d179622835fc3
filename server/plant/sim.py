"""MuJoCo simulation of SHER + I²RIS in the eye, with position servos and tissue contact.

The servos follow the IK's commanded q the way the seed's Gazebo position controllers
did; the coupled four-bar and snake joints follow their masters through the model's
equality constraints. Tissue forces (``tissue.py``) are computed from the state before
every physics step and applied to the tool bodies (``xfrc_applied``), so they act inside
the step.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np
import numpy.typing as npt

from server.model.eye import EyeGeometry
from server.model.kinematics import check_vector, site_pose, tip_site_pose
from server.model.mjcf import EYE_JOINTS, SERVO_GAINS, SNAKE_BODIES, joint_map, load_model
from server.model.ranges import check_ranges
from server.model.robot_config import JOINT_NAMES, RobotConfig
from server.plant.tissue import ContactTruth, TissueConfig, TissueContact, zero_truth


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
        self._qdd = np.zeros(self.model.nv)
        self.tissue = TissueContact(self.model, eye, sim.tissue)
        self._site_ids: dict[str, int] = {}
        self.truth = zero_truth()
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
        self.truth = zero_truth()

    def q(self) -> np.ndarray:
        """Measured commanded-joint positions (q6, q7 as total bends)."""
        return self.jm.from_qpos(self.data.qpos)

    def eye_angles(self) -> np.ndarray:
        """The globe's hinge angles (about world x, y, z;
        ``server.model.eye.rotation_from_gimbal``)."""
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
        return site_pose(self.model, self.data, self._site_ids, name)

    def tip(self) -> tuple[np.ndarray, np.ndarray]:
        """Simulated tip position and pointing direction (world)."""
        return tip_site_pose(self.data, self.tip_site)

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
            self.truth = self.tissue.apply(data)
            mujoco.mj_step(model, data)
        self._q_ref = q_cmd.copy()
        self._qd_ref = qd_cmd.copy()
        mujoco.mj_kinematics(model, data)
        return self.truth


__all__ = ["JOINT_NAMES", "ContactTruth", "SimConfig", "Simulation", "TissueConfig"]
