"""Box detectors behind one interface, and a factory that builds them by name.

Each detector module defines ``create(config: PipelineConfig) -> Detector``. Names:
``yolox`` (ONNX CNN), ``motion`` (moving-object detector, Yi et al. 2013), ``sim`` and
``sim-motion`` (simulated from ``sim://`` ground truth), ``warehouse`` (geometric contour detector).
"""
from __future__ import annotations

from .base import Detector
from .detector_set import DetectorSet
from .factory import DETECTOR_MODULES, build_detector, build_detectors

__all__ = ["Detector", "DetectorSet", "DETECTOR_MODULES", "build_detector", "build_detectors"]
