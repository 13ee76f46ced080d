"""Box detectors behind one interface, and a factory that builds them by name.

Names: ``yolox`` (ONNX CNN), ``motion`` (moving-object detector, Yi et al. 2013), ``sim``
(simulated, needs a ``sim://`` recording), ``warehouse`` (geometric contour detector).
"""
from __future__ import annotations

from .base import Detector, DetectorSet

__all__ = ["Detector", "DetectorSet"]
