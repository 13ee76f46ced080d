"""semmap core library: object-oriented semantic mapping of dynamic scenes from RGB-D.

No UI imports here (no rerun, viser or typer): the app in ``semmap_app`` consumes
``FrameResult``s from ``semmap_core.pipeline.Pipeline``.
"""
from .config import PipelineConfig
from .frame import NO_TRACK, Detection, Frame, Intrinsics, Segment, SkipRecord

__version__ = "0.1.0"
__all__ = ["PipelineConfig", "Frame", "Intrinsics", "Detection", "Segment", "SkipRecord", "NO_TRACK"]
