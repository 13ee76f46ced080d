"""One typed, nested config for the whole pipeline.

Defaults are the main paper's values ("Efficient Semantic Mapping in Dynamic Environments",
section 5) where it gives one. Every numeric field has bounds, a unit and a step in its
``json_schema_extra``; the viser tuning panel is generated from these, so a new field appears in
the panel without panel code. Fields a stage reads only when it is (re)built are marked
``rebuild=True``; the runner rebuilds that stage when one of them changes.
"""
from __future__ import annotations

from ._fields import Section, param
from .detectors import (DetectorsConfig, FusionConfig, MotionConfig, SimDetectorConfig, SimMotionConfig,
                        WarehouseConfig, YoloxConfig)
from .layers import GridConfig, LayersConfig, ObstaclesConfig, OdometryConfig
from .mapping import AssociationConfig, PersistenceConfig, SegmentationConfig, SemanticsConfig, TrackingConfig
from .pipeline import RETIRED_KEYS, PipelineConfig, drop_retired, rebuild_paths

__all__ = [
    "AssociationConfig", "DetectorsConfig", "FusionConfig", "GridConfig", "LayersConfig", "MotionConfig",
    "ObstaclesConfig", "OdometryConfig", "PersistenceConfig", "PipelineConfig", "RETIRED_KEYS", "SegmentationConfig",
    "SemanticsConfig", "Section", "SimDetectorConfig", "SimMotionConfig", "TrackingConfig", "WarehouseConfig",
    "YoloxConfig", "drop_retired", "param", "rebuild_paths",
]
