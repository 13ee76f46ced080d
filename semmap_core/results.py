"""What the pipeline hands downstream: one ``FrameResult`` per frame.

This is the contract with everything after the core (Rerun logger, evaluation, benchmark, map
export, tuning panel). Those read a FrameResult and never reach back into the stages. All
arrays are numpy; positions of map objects are in the map (world) frame, segments in the
camera frame of the frame they came from.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .classes import class_name
from .frame import Detection, Frame, Segment, SkipRecord


@dataclass
class ObjectView:
    """A read-only snapshot of one map object at the end of a frame."""

    id: int
    class_id: int
    dynamic: bool
    track_id: int
    position: np.ndarray  # (3,) map frame, metres
    size: np.ndarray  # (3,) axis-aligned box extent, metres
    updates: int
    persistence: float  # probability that the object still exists
    first_seen: float  # recording time, s
    last_seen: float
    trajectory: np.ndarray  # (K, 4) rows t, x, y, z (dynamic objects; static: may be empty)
    class_probs: np.ndarray | None = None  # distribution over the class registry, if kept
    expected: bool = False  # expected to be seen in this frame
    associated: bool = False  # associated with a detection in this frame
    n_points: int = 0  # points the map keeps for it (map frame)

    @property
    def class_name(self) -> str:
        return class_name(self.class_id)


@dataclass
class DeletedObject:
    """An object the map deleted, with when; kept so the paths of people who left are not lost."""

    object: ObjectView
    frame: int
    time: float


@dataclass
class FrameResult:
    frame: Frame
    detections: dict[str, list[Detection]]  # raw output per detector name
    fused: list[Detection]  # after fusion
    tracked: list[Detection]  # after SORT (track_id set, NO_TRACK for unconfirmed)
    segments: list[Segment]  # one per tracked detection that had valid points in range
    objects: list[ObjectView]  # the map after this frame
    deleted: list[DeletedObject]  # objects deleted in this frame
    timings_ms: dict[str, float]  # per stage: "detect.<name>", "fusion", "tracking", "segmentation", "map", ...
    skipped: list[SkipRecord] = field(default_factory=list)  # frames skipped since the previous result
    layers: dict[str, Any] = field(default_factory=dict)  # optional map layers (obstacles, semantic grid)
    # The segmenter's floor plane this frame (``Segmenter.ground``): camera frame (n, c), unit n
    # pointing down, n . p = c on the floor; None when it fitted none (no detections, no floor seen).
    floor: tuple[np.ndarray, float] | None = None
