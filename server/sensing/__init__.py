"""FBG force sensing as the controller does it: the tool's geometry and readings, its
calibration and the force estimator. The simulated tool is the plant's (``server/plant/fbg.py``)."""

from __future__ import annotations

from .calibration import CalibrationError, FbgCalibration, SetFit, calibrate, fit_set
from .estimator import (
    EstimatorConfig,
    ForceEstimate,
    ForceEstimator,
    SensorFault,
    TareError,
)
from .tool import SET_NAMES, FbgReading, InvalidToolGeometry, SetName, ToolGeometry

__all__ = [
    "SET_NAMES",
    "CalibrationError",
    "EstimatorConfig",
    "FbgCalibration",
    "FbgReading",
    "ForceEstimate",
    "ForceEstimator",
    "InvalidToolGeometry",
    "SensorFault",
    "SetFit",
    "SetName",
    "TareError",
    "ToolGeometry",
    "calibrate",
    "fit_set",
]
