"""Box detectors behind one interface, and a factory that builds them by name.

Each detector module defines ``create(config: PipelineConfig) -> Detector``. Names:
``yolox`` (ONNX CNN), ``motion`` (moving-object detector, Yi et al. 2013), ``sim`` and
``sim-motion`` (simulated from ``sim://`` ground truth), ``warehouse`` (geometric contour detector).
"""
from __future__ import annotations

import importlib

from ..config import PipelineConfig
from ..errors import SemmapError
from .base import Detector, DetectorSet

__all__ = ["Detector", "DetectorSet", "DETECTOR_MODULES", "build_detector", "build_detectors"]

DETECTOR_MODULES = {
    "yolox": "yolox",
    "motion": "motion",
    "sim": "simulated",
    "sim-motion": "simulated_motion",
    "warehouse": "warehouse",
}


def build_detector(name: str, config: PipelineConfig) -> Detector:
    if name not in DETECTOR_MODULES:
        raise SemmapError(f"unknown detector {name!r}; choose from {', '.join(DETECTOR_MODULES)}")
    mod = importlib.import_module(f"{__name__}.{DETECTOR_MODULES[name]}")
    return mod.create(config)


def build_detectors(names: list[str] | str, config: PipelineConfig) -> list[Detector]:
    """Detectors from a list or a comma-separated string (``"yolox,motion"``)."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    return [build_detector(n, config) for n in names]
