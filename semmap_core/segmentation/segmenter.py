"""``Segmenter``: the segmentation stage, 2D detections -> camera-frame 3D segments, as its steps."""
from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import kernels
from ..classes import TOP_CLASSES, ids_of, max_extent_by_id
from ..frame import Detection, Frame, Segment
from ..kernels.segmentation import OK
from . import core, planes, steps


class Dropped(NamedTuple):
    """A detection that gave no segment, and why (the object map does not count it as a miss)."""

    detection: Detection
    reason: str


class Segmenter:
    """Turns 2D detections into camera-frame 3D segments (``cfg`` is a ``SegmentationConfig``, read
    live at every call). Stateful: the floor tracked in the map frame (part of ``Pipeline.snapshot``).

    ``ground`` is the last call's floor plane (camera frame) and ``dropped`` its ``Dropped``
    detections, both handed to the object map."""

    def __init__(self, cfg) -> None:
        kernels.warm_up()
        self.cfg = cfg
        self.dropped: list[Dropped] = []
        self.ground: tuple[np.ndarray, float] | None = None
        self.floor = planes.FloorTracker()
        self._grid = planes.SampleGrid()
        self._max_extent = max_extent_by_id()
        self._tops = ids_of(TOP_CLASSES)

    def segment(self, frame: Frame, dets: list[Detection]) -> list[Segment]:
        """The paper's segmentation of each detection (``segment_one``), then the steps that weigh
        the frame's segments against each other (``split_touching``, then ``exclusive``) and the table
        trim, in that order (``exclusive`` compares the clusters as chosen)."""
        cfg = self.cfg
        self.dropped = []
        self.ground = self.ground_plane(frame) if dets else None
        segs = []
        for det in dets:
            seg = self.segment_one(frame, det, self.ground)
            if isinstance(seg, Dropped):
                self.dropped.append(seg)
            else:
                seg.box_fit = steps.box_fit(frame, seg)
                segs.append(seg)
        if cfg.split_touching and len(segs) > 1:
            steps.split_touching(frame, segs, cfg)  # before exclusive: a shared cluster is parted, not given away
        if cfg.exclusive and len(segs) > 1:
            segs, lost = steps.exclusive(segs, cfg)
            self.dropped += [Dropped(d, why) for d, why in lost]
        if self.ground is not None and cfg.trim_above_top:
            segs = [steps.trim_above_top(s, self.ground, cfg) if int(s.detection.class_id) in self._tops else s
                    for s in segs]
        return segs

    def segment_one(self, frame: Frame, det: Detection,
                    ground: tuple[np.ndarray, float] | None = None) -> Segment | Dropped:
        """One detection's segment (the chosen cluster; camera frame) or why there is none.
        ``ground`` (from ``ground_plane``): points within ``ground_distance`` of that plane, or below
        it, are left out before clustering. Eq. 1's counts, the centre, the box and the points use the
        points inside the box only, as the paper does; the context ring's only mark continuation."""
        cfg = self.cfg
        box = np.asarray(det.box, dtype=float)
        if not np.isfinite(box).all() or box[2] <= box[0] or box[3] <= box[1]:
            return Dropped(det, "empty or invalid box")
        outer = steps.context_box(box, cfg)
        stride = steps.box_stride(outer, frame.depth.shape[1], cfg)
        reach = steps.cloud_range(cfg)
        res = core.score_box(frame, box, outer, stride, ground, float(cfg.ground_distance),
                             core.box_params(cfg, reach))
        if res.status != OK:
            return Dropped(det, core.drop_reason(res.status, cfg, reach, ground))
        scores = res.scored.scores
        if len(scores) == 0:
            return Dropped(det, "no cluster within the size limits")
        if cfg.size_prior:
            scores = steps.size_prior(res.scored, self._max_extent.get(int(det.class_id)), cfg)
        return core.segment_of(det, res.scored, int(np.argmax(scores)), scores)

    def ground_plane(self, frame: Frame) -> tuple[np.ndarray, float] | None:
        """The frame's floor plane (camera frame, see ``planes.fit_ground_plane``), kept in the map
        frame across frames (``planes.FloorTracker``), or None (``ground_removal`` off, too few
        depth samples, no floor yet)."""
        cfg = self.cfg
        if not cfg.ground_removal:
            return None
        down = planes.down_direction(frame, cfg.ground_axis)
        pts = self._grid.samples(frame, cfg.max_range)
        if pts is None:
            return None
        plane = planes.fit_ground_plane(pts, down, cfg.ground_max_tilt, cfg.ground_distance, cfg.ground_min_fraction,
                                        seed=planes.content_seed(pts))
        return self.floor.update(plane, frame.world_from_camera, cfg)


def segment(frame: Frame, dets: list[Detection], cfg) -> list[Segment]:
    """One-shot form of ``Segmenter(cfg).segment(frame, dets)``."""
    return Segmenter(cfg).segment(frame, dets)
