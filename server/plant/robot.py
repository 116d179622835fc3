"""The simulated robot: the MuJoCo plant behind the ``Robot`` protocol, and its truth.

One :meth:`SimRobot.command` is one control tick of the plant:

1. the patient's motion sets the orbit's rest pose at the plant's time ``t``;
2. the simulation steps to ``q_cmd`` (servos, tissue and port forces);
3. ``t ← t + Δt``; the interrogator is read every ``fbg_every``-th tick (and on the first
   after a reset) at ``t_fbg = t_0 + t``, from the sensor sets' true poses and the true
   tissue loads;
4. the measurements are taken: joints, their velocities, the FBG sample, the eye tracker.

:meth:`SimRobot.truth` is what only the simulation knows (tissue loads, the globe's and the
tip's true poses), for records, evaluations and display.
"""

from __future__ import annotations

from typing import Protocol

import msgspec
import numpy as np
import numpy.typing as npt

from server.config import ServerConfig
from server.control.arm_kinematics import arm_qpos_index
from server.control.robot_interface import Measurements, Robot
from server.model.eye import EyeGeometry
from server.model.robot_config import RobotConfig
from server.plant.fbg import FbgConfig, FbgSimulator, ToolLoads
from server.plant.patient import PatientMotion, PatientMotionConfig
from server.plant.sim import SimConfig, Simulation
from server.plant.tissue import ContactTruth
from server.sensing.tool import FbgReading, ToolGeometry


class PlantTruth(msgspec.Struct, frozen=True):
    """Ground truth of one tick (world frame): never an input of the controller.

    Attributes:
        contact: The tissue loads on the tool and the shaft's offset in the port.
        R_eye: The globe's true rotation away from its registered pose, shape (3, 3).
        p_world_tip: The tip's true position, m, shape (3,).
    """

    contact: ContactTruth
    R_eye: np.ndarray
    p_world_tip: np.ndarray


class Plant(Robot, Protocol):
    """A robot as the loop runs it: the ``Robot`` protocol and what a run needs around it."""

    @property
    def motion(self) -> str:
        """The patient's eye motion now (``MOTIONS``)."""
        ...

    def reset(self, q: npt.ArrayLike, *, t: float = 0.0, steps: int = 0) -> None:
        """At rest at ``q``, the clock at ``t`` after ``steps`` ticks."""
        ...

    def tare(self, n: int) -> list[FbgReading]:
        """``n`` FBG samples of the tool at rest and unloaded (the estimator's tare)."""
        ...

    def start_motion(self, motion: str) -> None:
        """The patient starts ``motion`` now."""
        ...

    def truth(self) -> PlantTruth:
        """Ground truth now: records, scores and display only."""
        ...


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


class SimRobot:
    """The simulated SHER + I²RIS, its FBG tool and the patient, as one ``Robot``."""

    def __init__(
        self,
        robot: RobotConfig,
        sim: SimConfig,
        eye: EyeGeometry,
        *,
        fbg: FbgConfig,
        patient: PatientMotionConfig,
        period_s: float = 0.001,
        fbg_every: int = 1,
    ):
        """``period_s``: the control period; ``fbg_every``: the interrogator's decimation (its
        sample reaches the controller every ``fbg_every``-th tick)."""
        self.sim = Simulation(robot, sim, eye, period_s)
        self.fbg = FbgSimulator(fbg)
        self.patient = PatientMotion(patient)
        self.period_s = period_s
        self.fbg_every = fbg_every
        self._arm = arm_qpos_index(self.sim.model)
        self._fbg_sites = np.array(
            [self.sim.model.site(s).id for s in ("fbg_I", "fbg_II", "fbg_III")]
        )
        self._fbg_t0 = 0.0
        """The interrogator's clock at the plant's t = 0: after the tare's samples."""
        self.reset(np.zeros(7))

    @classmethod
    def from_config(cls, config: ServerConfig, eye: EyeGeometry) -> SimRobot:
        """The plant of a server with ``config``: its period is the loop's, and the FBG
        reaches the loop every ``loop.sense_every``-th tick."""
        return cls(
            config.robot,
            config.sim,
            eye,
            fbg=config.fbg,
            patient=config.patient,
            period_s=1.0 / config.loop.rate_hz,
            fbg_every=config.loop.sense_every,
        )

    # --- the Robot protocol --------------------------------------------------------------
    def measure(self) -> Measurements:
        return self._measured

    def command(self, q_cmd: np.ndarray, qd_cmd: np.ndarray) -> None:
        sim, patient = self.sim, self.patient
        if patient.motion != "still":
            sim.set_orbit_rest(patient.rest_angles(self.t))
        truth = sim.step(q_cmd, qd_cmd)
        self.t += self.period_s
        reading = None
        if self._fresh or self.steps % self.fbg_every == 0:
            loads = ToolLoads(truth.f_world_tip, truth.f_world_sclera, truth.p_world_sclera)
            reading = self.fbg.read(self._fbg_t0 + self.t, self.tool_geometry(), loads)
        self._fresh = False
        self.steps += 1
        self._measured = self._measure(reading)

    # --- the plant's own -----------------------------------------------------------------
    def reset(self, q: npt.ArrayLike, *, t: float = 0.0, steps: int = 0) -> None:
        """Put the arm at rest at ``q``, the plant's clock at ``t`` after ``steps`` ticks,
        the patient's motion restarted at ``t = 0``; the next tick reads the FBG."""
        self.sim.reset(q)
        self.patient.start(self.patient.motion, 0.0)
        self.sim.set_orbit_rest(self.patient.rest_angles(0.0))
        self.t = t
        self.steps = steps
        self._fresh = True
        self._measured = self._measure(None)

    def tare(self, n: int) -> list[FbgReading]:
        """``n`` interrogator samples of the tool at rest and unloaded, the first at the
        interrogator's t = 0; the run's samples then follow them on its clock."""
        rate = self.fbg.config.rate_hz
        jig = self.tool_geometry().checked()
        self._fbg_t0 = n / rate
        return [self.fbg.read(k / rate, jig) for k in range(n)]

    @property
    def motion(self) -> str:
        return self.patient.motion

    def start_motion(self, motion: str) -> None:
        self.patient.start(motion, self.t)

    def truth(self) -> PlantTruth:
        sim = self.sim
        return PlantTruth(sim.truth, sim.eye_rotation(), sim.data.site_xpos[sim.tip_site].copy())

    def tool_geometry(self) -> ToolGeometry:
        """The sensor sets' true poses, from the FBG sites' MuJoCo frames."""
        data, sites = self.sim.data, self._fbg_sites
        return ToolGeometry(
            R_world_sets=data.site_xmat[sites].reshape(3, 3, 3),
            p_world_sets=data.site_xpos[sites],
            p_world_tip=data.site_xpos[self.sim.tip_site].copy(),
        )

    def _measure(self, reading: FbgReading | None) -> Measurements:
        sim = self.sim
        data = sim.data
        return Measurements(
            t=self.t,
            q=_read_only(sim.q()),
            qd=_read_only(sim.jm.from_qpos(data.qvel)),
            q_arm=_read_only(data.qpos[self._arm]),
            fbg=reading,
            R_eye_tracked=_read_only(sim.eye_rotation()),
        )


__all__ = ["Plant", "PlantTruth", "SimRobot"]
