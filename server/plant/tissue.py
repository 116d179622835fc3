"""Tissue and port forces on the tool: the retina under the tip and the sclera at the port.

Computed from the simulation's state before every physics step and applied to the tool's
and the globe's bodies (``xfrc_applied``), so they act inside the step; what they were is
the step's ground truth (``ContactTruth``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import msgspec
import mujoco
import numpy as np

from server.model.eye import EyeGeometry
from server.model.mjcf import SNAKE_BODIES
from server.model.ranges import check_ranges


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


def zero_truth() -> ContactTruth:
    return ContactTruth(np.zeros(3), np.zeros(3), None, 0.0, 0.0, None)


def _wrench(force: Sequence[float], point: Sequence[float], com: Sequence[float]) -> list[float]:
    """[f, (point - com) × f]: the force at ``point`` as xfrc_applied's force and torque."""
    fx, fy, fz = force
    rx, ry, rz = point[0] - com[0], point[1] - com[1], point[2] - com[2]
    return [fx, fy, fz, ry * fz - rz * fy, rz * fx - rx * fz, rx * fy - ry * fx]


class TissueContact:
    """The retina's and the sclera's spring-dampers on one model's tool and globe."""

    def __init__(self, model: mujoco.MjModel, eye: EyeGeometry, config: TissueConfig):
        self.model = model
        self.config = config
        self.retina_radius = eye.retina_radius
        self.tip_site = model.site("tip").id
        self.tip_body = model.body(SNAKE_BODIES[-1]).id
        self.shaft_body = model.body("1_2").id
        self.eye_body = model.body("eye").id
        self.port_site = model.site("sclerotomy").id
        self._jac_tip = np.zeros((3, model.nv))
        self._jac_sclera = np.zeros((2, 3, model.nv))
        """Point Jacobians of the shaft at the port and of the port on the globe."""
        self._center = tuple(eye.center_world.tolist())

    def apply(self, data: mujoco.MjData) -> ContactTruth:
        """Retina and sclera spring-dampers from the current state, into ``xfrc_applied``.

        Retina: ``f = -(k_r δ + c_r δ̇) n_out`` while ``δ = |p_tip - c| - r_retina > 0`` and
        the magnitude is positive. Sclera: with the shaft point nearest the port
        ``p_s = p_0 + ((p_port - p_0)·z) z`` (when that is up the shaft from its body origin),
        ``f = -k_s e - c_s v``, ``e`` and ``v`` the lateral offset and velocity of ``p_s``
        relative to the port. The globe gets each reaction at the same point. 3-vectors are
        plain floats: numpy's per-call overhead dwarfs their arithmetic.
        """
        tissue = self.config
        qvel = data.qvel
        zero = [0.0] * 6
        w_tip, w_shaft, w_eye = zero, zero, zero
        # Retina under the tip: force along the inward normal, growing with indentation.
        p_tip = data.site_xpos[self.tip_site]
        px, py, pz = p_tip.tolist()
        cx, cy, cz = self._center
        rx, ry, rz = px - cx, py - cy, pz - cz
        r = math.sqrt(rx * rx + ry * ry + rz * rz)
        indentation = r - self.retina_radius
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


__all__ = ["ContactTruth", "TissueConfig", "TissueContact", "zero_truth"]
