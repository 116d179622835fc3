"""One arm's estimation stage: the tip's eye margin, the FBG force estimate, the RCM
deviation and the joint-limit margin, from the measured joints only.

Every input is the controller's own: the forward kinematics of the measured joints
(``ArmKinematics``), the interrogator's sample in the measurements, and the eye and port
the IK holds (the RCM policy's estimate). The plant's ground truth never enters.
"""

from __future__ import annotations

import math

import numpy as np

from server.config import ServerConfig
from server.control.arm_kinematics import ArmKinematics
from server.control.force_filter import ForceFilter
from server.model.eye import EyeFrame
from server.model.robot_config import JOINT_LABELS
from server.sensing import FbgCalibration, ForceEstimate, ForceEstimator, ToolGeometry
from server.sensing.tool import FbgReading


class ArmSensing:
    """The force estimate (every ``loop.sense_every`` ticks) and the per-tick margins."""

    def __init__(self, config: ServerConfig, kin: ArmKinematics, dt: float):
        self.config = config
        self.kin = kin
        self._fbg_sites = np.array([kin.model.site(s).id for s in ("fbg_I", "fbg_II", "fbg_III")])
        self.every = config.loop.sense_every  # >= 1 (LoopConfig checks it)
        self.force_filter = ForceFilter(config.loop.force_filter_tau_s, dt * self.every)
        self.estimator: ForceEstimator | None = None
        self.estimate: ForceEstimate | None = None
        """The newest (filtered) estimate, held between the sensing ticks."""
        self.tip_depth = math.inf
        """The tip's depth below the retina's sphere, m (inf while in the port's wall)."""
        self._lo5, self._hi5 = config.robot.lower()[:5], config.robot.upper()[:5]
        self._inv_range5 = [1.0 / (h - lo) for lo, h in zip(self._lo5, self._hi5, strict=True)]

    def calibrate(self, calibration: FbgCalibration, rest: list[FbgReading]) -> None:
        """Take the tool's lab calibration and tare it on ``rest`` (samples at rest)."""
        self.estimator = ForceEstimator(calibration, self.config.estimator)
        self.estimator.tare(rest)

    def reset(self) -> None:
        self.estimate = None
        self.tip_depth = math.inf

    def tool_geometry(self, n_contact: np.ndarray | None, p_world_port: np.ndarray) -> ToolGeometry:
        """The sensor sets' poses now, from the FBG sites' MuJoCo frames (unchecked: the
        set-up checks the jig, and the rigid shaft keeps its layout), and the port the IK
        holds the shaft through."""
        data, sites = self.kin.data, self._fbg_sites
        return ToolGeometry(
            R_world_sets=data.site_xmat[sites].reshape(3, 3, 3),
            p_world_sets=data.site_xpos[sites],
            p_world_tip=data.site_xpos[self.kin.tip_site].copy(),
            n_world_contact=n_contact,
            p_world_port=p_world_port,
        )

    def sense(self, eye_frame: EyeFrame, p_world_port: np.ndarray) -> None:
        """The tip's eye margin every tick; FBG reading and force estimate every
        ``loop.sense_every`` ticks (the first tick included), held in between."""
        kin = self.kin
        eye = eye_frame.geometry()
        p_tip = kin.data.site_xpos[kin.tip_site]
        rel = p_tip - eye.center_world
        r = math.sqrt(rel.dot(rel))  # np.linalg.norm(rel), bit for bit
        depth = eye.retina_radius - r
        # A tip no further past the port along the shaft than ``ik.port_exempt_m`` is in the
        # sclerotomy's wall, where the retina's sphere means nothing and the RCM governs (as
        # in the IK's eye boundary): no eye margin to alarm on. Without this a retraction in
        # HALT, which may withdraw the tool to the port, raised an alarm that kept the HALT.
        z = kin.data.xmat[kin.shaft_body, 2::3]  # The shaft points along -z.
        past_port = float((eye.port_world - p_tip).dot(z))
        self.tip_depth = depth if past_port > self.config.ik.port_exempt_m else math.inf
        reading = kin.measured.fbg
        if reading is None:  # The interrogator's sample comes every loop.sense_every ticks.
            return
        # The registered retina normal (force direction on the tool) near the surface in
        # front of the tool; near the port the nearest wall is the one it came through.
        in_front = float(rel.dot(p_tip - eye.port_world)) > 0.0  # rel @ (...), bit for bit
        near = in_front and depth < self.config.loop.contact_normal_within_m
        n_contact = eye.inward_normal(p_tip) if near else None
        geometry = self.tool_geometry(n_contact, p_world_port)
        assert self.estimator is not None, "calibrate() before sensing"
        self.estimate = self.force_filter(self.estimator.estimate(reading, geometry))

    def rcm_deviation_mm(self, p_world_port: np.ndarray) -> float:
        """The measured shaft's lateral offset from the RCM target the IK holds, mm; 0
        while the shaft is not through it (the snake in the port), as for the sclera."""
        kin = self.kin
        z = kin.data.xmat[kin.shaft_body, 2::3]
        d = p_world_port - kin.data.xpos[kin.shaft_body]
        s = float(d @ z)
        if s <= 0.0:
            return 0.0
        d = d - s * z
        return math.sqrt(float(d @ d)) * 1e3

    def joint_limit(self, warn_within: float) -> tuple[float, str]:
        """Smallest distance to a range end over q1..q5, as a fraction of the range (the
        snake at its ±45° is normal use, not a limit alarm), and, once it is within
        ``warn_within`` of a range end, which joint and where in its range."""
        q = self.kin.measured.q[:5].tolist()
        nearest, at, joint = math.inf, 0.0, 0
        for i, (x, lo, hi, k) in enumerate(
            zip(q, self._lo5, self._hi5, self._inv_range5, strict=True)
        ):
            f = min(x - lo, hi - x) * k
            if f < nearest:
                nearest, at, joint = f, (x - lo) * k, i
        if nearest > warn_within:
            return nearest, ""
        return nearest, f"{JOINT_LABELS[joint]} at {100.0 * at:.1f} % of its range"

    def shaft_axis(self) -> np.ndarray:
        """Up the shaft (world): the z axis of "1_2"."""
        return self.kin.data.xmat[self.kin.shaft_body, 2::3].copy()


__all__ = ["ArmSensing"]
