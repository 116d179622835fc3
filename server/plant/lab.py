"""Lab calibration of the simulated FBG tool: known loads in a jig, then a least-squares fit."""

from __future__ import annotations

import numpy as np

from server.plant.fbg import FbgSimulator, ToolLoads, sensed_loads
from server.sensing.calibration import FbgCalibration, calibrate
from server.sensing.tool import ToolGeometry


def lab_calibration(
    sim: FbgSimulator, jig: ToolGeometry, *, n: int = 300, seed: int = 100, t0: float = 0.0
) -> FbgCalibration:
    """Apply ``n`` known tip loads (±20 mN per axis) to the tool held straight in ``jig``.

    Set I sees the load itself, II and III its moment about them (from the jig geometry),
    as a lab calibration with weights on a straight tool would.
    """
    rng = np.random.default_rng(seed)
    pairs: list[list[tuple[np.ndarray, np.ndarray]]] = [[], [], []]
    dt = 1.0 / sim.config.rate_hz
    for k in range(n):
        loads = ToolLoads(f_world_tip=rng.uniform(-0.02, 0.02, 3))
        reading = sim.read(t0 + k * dt, jig, loads)
        transverse, _ = sensed_loads(jig, loads)
        for j in range(3):
            pairs[j].append((transverse[j], reading.strain[j]))
    return calibrate(*pairs)
