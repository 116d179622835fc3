"""FBG force sensing: the simulated tool, its calibration and the force estimator."""

from __future__ import annotations

from .calibration import CalibrationError, FbgCalibration, SetFit, calibrate, fit_set
from .estimator import (
    EstimatorConfig,
    ForceEstimate,
    ForceEstimator,
    SensorFault,
    TareError,
)
from .fbg import (
    SET_NAMES,
    FbgConfig,
    FbgReading,
    FbgSimulator,
    GratingFault,
    InvalidToolGeometry,
    InvalidToolLoads,
    SetName,
    ToolGeometry,
    ToolLoads,
    sensed_loads,
)

__all__ = [
    "SET_NAMES",
    "CalibrationError",
    "EstimatorConfig",
    "FbgCalibration",
    "FbgConfig",
    "FbgReading",
    "FbgSimulator",
    "ForceEstimate",
    "ForceEstimator",
    "GratingFault",
    "InvalidToolGeometry",
    "InvalidToolLoads",
    "SensorFault",
    "SetFit",
    "SetName",
    "TareError",
    "ToolGeometry",
    "ToolLoads",
    "calibrate",
    "fit_set",
    "sensed_loads",
]
