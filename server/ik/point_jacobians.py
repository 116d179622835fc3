"""Positions and world Jacobians of body-fixed points (bodies' origins, the tip site)."""

from __future__ import annotations

import mujoco
import numpy as np

from server.kernels import geometry


class PointSet:
    """Points fixed to bodies: body origins, plus the tip site as the last point.

    A point's Jacobian is ``mj_jac`` at it (about 0.6 µs in C), faster than any numpy
    vectorisation at this size (``EyeBoundaryLimit.write_rows``).
    """

    def __init__(self, model: mujoco.MjModel, bodies: list[str], tip_site: str | None = None):
        self.model = model
        self.body_ids = np.array([model.body(b).id for b in bodies], dtype=np.int64)
        self.site_id = model.site(tip_site).id if tip_site is not None else None
        self.site_index = -1 if self.site_id is None else self.site_id
        """The site's id, or -1 without one (as ``kernels.geometry.gather_points`` takes it)."""
        self.point_body = self.body_ids.tolist()
        if self.site_id is not None:
            self.point_body.append(int(model.site_bodyid[self.site_id]))

    def __len__(self) -> int:
        return len(self.point_body)

    def positions(self, data: mujoco.MjData) -> np.ndarray:
        out = np.zeros((len(self), 3))
        geometry.gather_points(data.xpos, data.site_xpos, self.body_ids, self.site_index, out)
        return out
