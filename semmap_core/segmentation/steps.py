"""The segmentation's steps beyond the paper that survived the step audit, one small function
each, thresholds from ``SegmentationConfig`` (what each measured: docs/decisions.md).

- ``context_box``: the context ring, the box grown so that a cluster carrying on past it (a table
  top under a cup, a wall behind a chair) is seen to, and costs ``continuation_penalty`` in eq. 1.
- ``cloud_range``: the range margin, points taken a little past ``max_range``.
- ``box_stride``: large boxes and large images sampled on a pixel grid.
- ``size_prior``: clusters longer than the class can be passed over (off by default).
- ``split_touching``: two touching objects' shared cluster parted where their boxes overlap.
- ``box_fit`` and ``exclusive``: one cluster, one object.
- ``trim_above_top``: what stands on a table removed from the table's segment.
"""
from __future__ import annotations

import numpy as np

from ..frame import Detection, Frame, Segment
from ..geometry import iou_pair, iou_xyxy
from ..kernels import common as kc
from ..kernels import segmentation as ks
from ..kernels import touching as kt
from .core import cluster_points, oriented_extent, pinhole
from ..kernels.segmentation import ScoredClusters


def context_box(box: np.ndarray, cfg) -> np.ndarray:
    """The box grown by ``context_margin`` of its size on every side (at least ``context_min_px``;
    the box itself when the margin is 0, the paper). A detector's box is tight around its object,
    so the object's cluster ends at the box edge while a support or a wall carries on into the ring."""
    m = cfg.context_margin
    gx = max(cfg.context_min_px, m * (box[2] - box[0])) if m > 0 else 0.0
    gy = max(cfg.context_min_px, m * (box[3] - box[1])) if m > 0 else 0.0
    return np.array([box[0] - gx, box[1] - gy, box[2] + gx, box[3] + gy])


def cloud_range(cfg) -> float:
    """How far a kept detection's points are taken: ``max_range`` + ``range_margin``, so that a couch
    whose centre is in range is not cut at the range sphere."""
    return float(cfg.max_range + cfg.range_margin)


def box_stride(outer: np.ndarray, image_width: int, cfg) -> int:
    """The pixel step of a box's sampling grid: about ``max_box_pixels`` points a box (eq. 1's terms
    are ratios of pixel counts and centres, which the grid keeps), and at least the image's width
    over ``working_width``, so that an HD frame costs what a 640 px one does."""
    area = max(1.0, (outer[2] - outer[0]) * (outer[3] - outer[1]))
    stride = 1 if cfg.max_box_pixels <= 0 else max(1, int(np.ceil(np.sqrt(area / cfg.max_box_pixels))))
    if cfg.working_width > 0:
        stride = max(stride, int(round(image_width / cfg.working_width)))
    return stride


def size_prior(scored: ScoredClusters, limit: float | None, cfg) -> np.ndarray:
    """Eq. 1's scores with the clusters longer than ``size_prior_scale`` x the class's ``limit``
    (``classes.MAX_EXTENT``) put below every plausible one, when some are plausible and some not
    (if none is, eq. 1 decides alone: better a poor segment than none)."""
    scores = scored.scores
    k = len(scores)
    if limit is None or k < 2:
        return scores
    fits = np.array([oriented_extent(cluster_points(scored, c)) <= cfg.size_prior_scale * limit for c in range(k)])
    if fits.any() and not fits.all():
        return np.where(fits, scores, scores - 2.0)
    return scores


def box_fit(frame: Frame, seg: Segment) -> float:
    """IoU of the detection's box with the image bounds of the segment's points."""
    uv, n = ks.projected_bounds(np.asarray(seg.points), *pinhole(frame.intrinsics))
    return iou_pair(uv, np.asarray(seg.detection.box, dtype=float)) if n else 0.0


def split_touching(frame: Frame, segs: list[Segment], cfg) -> None:
    """Two objects side by side that the cluster tolerance links into one cluster (chairs pushed
    together, a plant beside a couch) get the same cluster in both boxes; ``exclusive`` would then
    keep it for one detection and drop the other. For two detections whose boxes overlap (IoU up to
    ``same_box_iou``), a segment's points projecting into the other box are contested and the rest
    is its own core; each contested point goes to the segment whose core reaches it first along the
    two segments' points (``kernels.touching``) and is removed from the other. A segment lying wholly
    in the other's box (a cup on a table) has no core and is left to ``exclusive``. In place."""
    boxes = np.array([np.asarray(s.detection.box, dtype=float) for s in segs])
    if not np.isfinite(boxes).all():
        return
    iou = iou_xyxy(boxes, boxes)
    pairs = np.ascontiguousarray(np.argwhere(np.triu((iou > 0.0) & (iou <= cfg.same_box_iou), 1)), dtype=np.int64)
    if not len(pairs):
        return
    pts = [np.asarray(s.points, dtype=np.float64).reshape(-1, 3) for s in segs]
    offsets = np.cumsum([0] + [len(p) for p in pts]).astype(np.int64)
    keep_all = kt.split_touching(np.concatenate(pts), offsets, boxes, *pinhole(frame.intrinsics), pairs,
                                 float(cfg.cluster_tolerance))
    for k, s in enumerate(segs):
        keep = keep_all[offsets[k]:offsets[k + 1]]
        if not keep.all() and keep.sum() >= max(3, int(cfg.min_cluster_size)):
            keep_points(s, keep, cfg.voxel_size)


def exclusive(segs: list[Segment], cfg) -> tuple[list[Segment], list[tuple[Detection, str]]]:
    """One cluster, one object: a table's box holds the chair in front of it, and the object in
    front often wins eq. 1 in both boxes. The detection whose box fits its cluster best
    (``Segment.box_fit``) keeps it; one whose cluster shares most of its voxels with a kept one, and
    whose box overlaps that one's, is dropped. Boxes overlapping by more than ``same_box_iou`` are
    one object under two classes and left alone. Returns (kept segments, (detection, why) dropped)."""
    leaf = float(cfg.voxel_size)
    same = cfg.same_box_iou

    def voxels(seg: Segment) -> np.ndarray:  # sorted unique voxel keys of the segment's points
        return kc.unique_voxel_keys(np.ascontiguousarray(seg.points), leaf)

    boxes = np.array([np.asarray(s.detection.box, dtype=float) for s in segs])
    iou = iou_xyxy(boxes, boxes)
    contested = np.flatnonzero(((iou > 0.0) & (iou <= same)).any(axis=1))  # only these can have rivals
    kept: list[tuple[int, np.ndarray]] = []
    keep = np.ones(len(segs), dtype=bool)
    dropped = []
    for i in sorted(contested, key=lambda i: -segs[i].box_fit):
        rivals = [kv for j, kv in kept if 0.0 < iou[i, j] <= same]  # kept clusters whose boxes overlap
        vox = voxels(segs[i]) if rivals else None
        if rivals and any(ks.common_count(vox, kv) > 0.5 * min(len(vox), len(kv)) for kv in rivals):
            dropped.append((segs[i].detection, "its cluster belongs to a better-fitting detection"))
            keep[i] = False
        else:
            kept.append((i, vox if vox is not None else voxels(segs[i])))
    return [s for s, k in zip(segs, keep) if k], dropped


def _mode(bins: np.ndarray) -> int:
    """The most common value of non-empty int ``bins`` (the lowest on a tie)."""
    b0 = int(bins.min())
    return b0 + int(np.argmax(np.bincount(bins - b0)))


def trim_above_top(seg: Segment, ground: tuple[np.ndarray, float], cfg) -> Segment:
    """A table's cluster holds what stands on it (linked to the top at the cluster tolerance), which
    lifts its box above the top. A table's top is its highest surface (``classes.TOP_CLASSES``), so
    the points more than ``ground_distance`` above the top are removed; the top is the most
    populated ``top_band`` height band higher than ``top_min_height`` above the floor ``ground``."""
    n, off = ground
    pts = np.asarray(seg.points, dtype=np.float64)
    hgt = off - pts @ n  # height above the floor
    high = hgt > cfg.top_min_height
    if high.sum() < 3:
        return seg
    band = cfg.top_band
    top = (_mode(np.floor(hgt[high] / band).astype(np.int64)) + 1) * band  # upper edge of the top's band
    keep = hgt <= top + cfg.ground_distance
    if keep.all() or keep.sum() < 3:
        return seg
    return keep_points(seg, keep, cfg.voxel_size)


def keep_points(seg: Segment, keep: np.ndarray, voxel_size: float) -> Segment:
    """``seg`` with only its points where ``keep``: the centre is their mean, the box shrinks to
    their voxels (the points are voxel centroids)."""
    kept = np.asarray(seg.points, dtype=np.float64)[keep]
    half = voxel_size / 2.0
    seg.points = np.asarray(seg.points)[keep]
    seg.center = kept.mean(axis=0)
    lo, hi = kc.aabb(kept)
    seg.box_min = np.maximum(seg.box_min, lo - half)
    seg.box_max = np.minimum(seg.box_max, hi + half)
    return seg
