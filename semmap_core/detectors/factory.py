"""Detectors built by name: each detector module defines ``create(config: PipelineConfig) -> Detector``."""
from __future__ import annotations

import importlib

from ..config import PipelineConfig
from ..errors import SemmapError
from .base import Detector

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
    mod = importlib.import_module(f"{__package__}.{DETECTOR_MODULES[name]}")
    return mod.create(config)


def build_detectors(names: list[str] | str, config: PipelineConfig) -> list[Detector]:
    """Detectors from a list or a comma-separated string (``"yolox,motion"``)."""
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    return [build_detector(n, config) for n in names]
