"""Remote centre of motion: the shaft line passes through the sclerotomy."""

from __future__ import annotations

import math

import mink
import mujoco
import numpy as np
import numpy.typing as npt

from server.kernels import qp as kernel_qp
from server.model.kinematics import check_vector

_S = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def skew(v: np.ndarray) -> np.ndarray:
    """[v]×, the matrix of v × (·)."""
    x, y, z = v.tolist()
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


class RcmTask(mink.Task):
    r"""Keep the port on the shaft axis (the z axis of the shaft frame B).

    With :math:`R, p` the pose of B and :math:`r = R^T (p_{port} - p)` the port in B,
    the error is the port's lateral offset from the axis, :math:`e = S r` with
    :math:`S` selecting x and y. Writing the world Jacobians of B as :math:`J_v, J_\omega`
    and using :math:`\dot R = R [\omega_B]_\times`,

    .. math::

        \dot r = [r]_\times R^T J_\omega \dot q - R^T J_v \dot q,
        \qquad J = S ([r]_\times R^T J_\omega - R^T J_v).

    The third row of the same expression is the insertion depth's rate (used by the
    insertion-depth limit); ``dist = r_z``.
    """

    k: int = 2

    def __init__(
        self, site_name: str, p_world_port: npt.ArrayLike, gain: float = 1.0, cost: float = 0.0
    ):
        """``cost`` matters only when the task is used as a soft task (not a constraint)."""
        super().__init__(cost=np.full(2, cost), gain=gain)
        self.site_name = site_name
        self._cache_q: np.ndarray | None = None
        self._cache: tuple[np.ndarray, np.ndarray] | None = None
        self._site_model: mujoco.MjModel | None = None
        self._site_id = -1
        self._jac = np.zeros((6, 0))
        self._eye_nv = np.zeros((0, 0))
        self._scratch = np.zeros((3, 0))
        self._port = check_vector("p_world_port", p_world_port, 3).copy()

    @property
    def p_world_port(self) -> np.ndarray:
        return self._port

    @p_world_port.setter
    def p_world_port(self, value: npt.ArrayLike) -> None:
        self._port = check_vector("p_world_port", value, 3).copy()
        self._cache = None

    def offset_and_jacobian(
        self, configuration: mink.Configuration
    ) -> tuple[np.ndarray, np.ndarray]:
        """Port position in the shaft frame (3,) and its full Jacobian (3, nv).

        Cached per configuration: the error, the Jacobian and the insertion-depth limit
        all read it in one tick.
        """
        qpos = configuration.data.qpos
        if (
            self._cache is not None
            and self._cache_q is not None
            and np.array_equal(self._cache_q, qpos)
        ):
            return self._cache
        self._cache = self.compute(configuration.model, configuration.data)
        self._cache_q = qpos.copy()
        return self._cache

    def compute(self, model: mujoco.MjModel, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """``offset_and_jacobian`` without the cache (kinematics must be up to date)."""
        self._size(model.nv)
        J = np.zeros((3, model.nv))
        r = self.rows(model, data, self._eye_nv, J)
        return np.array(r), J

    def _size(self, nv: int) -> None:
        """The buffers for a model of ``nv`` dofs."""
        if self._jac.shape[1] != nv:
            self._jac, self._eye_nv = np.zeros((6, nv)), np.eye(nv)
            self._scratch = np.zeros((3, nv))

    def rows(
        self, model: mujoco.MjModel, data: mujoco.MjData, C: np.ndarray, out: np.ndarray
    ) -> tuple[float, float, float]:
        """r, and its Jacobian in the coordinates of C (``qpos = C q``) into ``out`` (3 × n):
        the factor ``[[r]ₓRᵀ, -Rᵀ]`` times the site's ``[J_ω; J_v]`` (``kernels.qp``)."""
        site_id = self._site(model)
        self._size(model.nv)
        jac = self._jac
        # Rows of jac: angular first (the factor's left half), then linear.
        mujoco.mj_jacSite(model, data, jac[3:], jac[:3], site_id)
        return kernel_qp.rcm_rows(
            data.site_xmat[site_id], data.site_xpos[site_id], self._port, jac, C,
            self._scratch, out,
        )  # fmt: skip

    def _site(self, model: mujoco.MjModel) -> int:
        """The site's id in ``model`` (looked up once per model)."""
        if self._site_model is not model:
            self._site_model, self._site_id = model, model.site(self.site_name).id
        return self._site_id

    def lateral_error(self, configuration: mink.Configuration) -> float:
        """|e|, the port's distance from the shaft axis, without the Jacobian."""
        site_id = self._site(configuration.model)
        data = configuration.data
        x, y, _ = kernel_qp.port_in_frame(
            data.site_xmat[site_id], data.site_xpos[site_id], self._port
        )
        return math.hypot(x, y)

    def compute_error(self, configuration: mink.Configuration) -> np.ndarray:
        return self.offset_and_jacobian(configuration)[0][:2]

    def compute_jacobian(self, configuration: mink.Configuration) -> np.ndarray:
        return _S @ self.offset_and_jacobian(configuration)[1]
