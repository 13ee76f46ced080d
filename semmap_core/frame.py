"""The data that flows between stages: camera intrinsics, frames and 2D detections.

Conventions (see ARCHITECTURE.md): camera frame is OpenCV optical (x right, y down, z forward);
poses are 4x4 ``world_from_camera`` in metres; time is float seconds of the recording; depth is
float32 metres registered to colour with **0.0 meaning invalid** (readers turn NaN and sensor
zeros into 0, so "valid" is always ``depth > 0``); colour is RGB uint8; 2D boxes are xyxy float
pixels with no +1 in widths.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .classes import class_name

NO_TRACK = -1  # track id of a detection the tracker did not (yet) confirm


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics of an image of ``width`` x ``height`` pixels."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def horizontal_fov(self) -> float:
        """Horizontal field of view in radians."""
        return 2.0 * float(np.arctan2(self.width / 2.0, self.fx))

    def as_dict(self) -> dict[str, float]:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy}


@dataclass
class Frame:
    """One RGB-D frame.

    ``depth`` is float32 metres registered to ``rgb`` (same size), 0 = invalid.
    ``world_from_camera`` is None when the recording has no pose for this frame.
    ``truth`` carries simulator ground truth (``semmap_core.sim.FrameTruth``) and is None for
    real recordings; nothing but the simulated detectors and the evaluation may read it.
    ``rgb_jpeg`` / ``depth_png`` are the recording's own files when they hold exactly what
    ``rgb`` / ``depth`` hold (a JPEG that decodes to ``rgb``; a 16-bit PNG whose values are
    ``depth`` x ``depth_png_units``), set by the file readers so that a logger can pass them on
    instead of encoding the arrays again; None otherwise. Whoever changes ``rgb`` or ``depth``
    must drop them.
    """

    index: int
    timestamp: float
    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: Intrinsics
    world_from_camera: np.ndarray | None = None
    truth: Any = None
    rgb_jpeg: bytes | None = None
    depth_png: bytes | None = None
    depth_png_units: float = 1000.0

    def __post_init__(self) -> None:
        if self.rgb.ndim != 3 or self.rgb.shape[2] != 3 or self.rgb.dtype != np.uint8:
            raise ValueError(f"frame {self.index}: rgb must be HxWx3 uint8, got {self.rgb.shape} {self.rgb.dtype}")
        if self.depth.shape != self.rgb.shape[:2]:
            raise ValueError(
                f"frame {self.index}: colour {self.rgb.shape[1]}x{self.rgb.shape[0]} and depth "
                f"{self.depth.shape[1] if self.depth.ndim == 2 else '?'}x{self.depth.shape[0]} differ in size")
        if self.depth.dtype != np.float32:
            raise ValueError(f"frame {self.index}: depth must be float32 metres, got {self.depth.dtype}")


@dataclass
class Detection:
    """A 2D detection in one image, as it moves through fusion and tracking.

    ``class_scores`` is the detector's full distribution over the class registry when it has one
    (YOLOX does), else None. ``track_id`` is set by the tracker (``NO_TRACK`` before or without).
    """

    box: np.ndarray  # xyxy float pixels, shape (4,)
    score: float
    class_id: int
    source: str  # "yolox", "motion", "sim", "warehouse", "fused", ...
    dynamic: bool = False
    class_scores: np.ndarray | None = None
    track_id: int = NO_TRACK

    @property
    def class_name(self) -> str:
        return class_name(self.class_id)

    @property
    def area(self) -> float:
        return float(max(0.0, self.box[2] - self.box[0]) * max(0.0, self.box[3] - self.box[1]))


@dataclass
class SkipRecord:
    """A frame a reader or stage skipped, with where and why."""

    frame: int
    path: str
    reason: str


@dataclass
class Segment:
    """The 3D segmentation of one detection, in the camera frame.

    ``clusters`` holds every cluster's points (for debugging segmentation in the viewer);
    ``chosen`` indexes the winning cluster, whose centre, box and points are the result.
    """

    detection: Detection
    center: np.ndarray  # (3,) cluster centre
    box_min: np.ndarray  # (3,) axis-aligned box enclosing the chosen cluster
    box_max: np.ndarray
    points: np.ndarray  # (N, 3) chosen cluster points
    clusters: list[np.ndarray] = field(default_factory=list)
    scores: list[float] = field(default_factory=list)
    chosen: int = 0
    continuation: float = 0.0  # 0..1, how far the chosen cluster carries on past the box (segmentation)
    box_fit: float = 1.0  # IoU of the detection's box with the chosen cluster's projection (segmentation)
