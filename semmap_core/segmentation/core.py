"""The paper's box segmentation (main paper, section 3.4): box -> depth points -> voxel grid ->
euclidean clusters -> eq. 1 scores -> the chosen cluster's centre, box and points (camera frame).

``voxel_downsample`` has PCL ``VoxelGrid`` semantics: voxel (i, j, k) = floor(p * (1 / leaf)) computed
in float32 as PCL does (voxels anchored at the origin, unlike Open3D which anchors them at
min - leaf/2), one centroid per occupied voxel, in PCL's output order (linear voxel index, x fastest).
``euclidean_clusters`` has PCL ``EuclideanClusterExtraction`` semantics: single linkage with a
strict ``distance < tolerance``, clusters outside [min_size, max_size] dropped whole, largest first.

How eq. 1 is read: v = w * q_L / q_P + (1 - w) * (1 - h_L / h_max).

- The paper writes the second term as h_L / h_max with h_L the distance of the cluster's centre to
  the box's 3D centre, but says the object "should most probably be present in the center"; as
  printed, the term would reward clusters *far* from the centre. We use 1 - h_L / h_max, the
  closeness in [0, 1] (h_L <= h_max always: both centres lie inside the cloud's bounding box, whose
  diagonal is h_max), so a cluster nearer the centre scores higher, as the paper intends.
- q_L and q_P count depth pixels (raw points), not voxels: the paper's first characteristic is that
  most *pixels* of a tight box belong to the object; voxel counts would instead weigh each cluster
  by its 3D surface area. Clusters themselves are found on the voxel centroids.
- The box's 3D centre: mean of the points whose pixels overlap a window of ``center_window`` x the
  box size around the 2D centre (at least 1 px each side, clipped to the box); when that window has
  no valid depth it is doubled until it has (up to the whole box).
- The cluster's centre is the mean of its voxel centroids (as PCL's compute3DCentroid on the
  clustered cloud); its box encloses the cluster's raw points (the voxel centroids would shrink the
  box by up to a voxel on every side); ``points`` are its voxel centroids.
- "Beyond max_range": the paper uses only segmented detections within a 5 m *radius* of the
  camera. A detection is dropped when the object at its box centre is beyond that radius
  (``kernels.segmentation.box_center``) or most of its box's depth is; its points are taken up to
  the radius plus ``range_margin`` (``steps.cloud_range``) before the voxel grid.

Speed: the per-point and per-voxel loops are compiled (``kernels.segmentation.segment_box``); a
box's points come in image scan order, so runs of neighbouring pixels fall in the same voxel and
only the runs are sorted; clustering runs on the voxel centroids, with neighbours searched on a grid
of edge = the tolerance.
"""
from __future__ import annotations

import numpy as np

from ..frame import Detection, Frame, Intrinsics, Segment
from ..geometry import voxel_centroids, voxel_grid
from ..kernels import common as kc
from ..kernels import segmentation as ks
from ..kernels.segmentation import BoxParams, BoxSegmentation, Pinhole, ScoredClusters


# ---- voxel grid ---------------------------------------------------------------------------------
def _voxelize(points: np.ndarray, leaf: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``geometry.voxel_grid`` of finite (N, 3) points."""
    return voxel_grid(np.ascontiguousarray(np.asarray(points, dtype=np.float32).T), leaf)


def voxel_downsample(points: np.ndarray, leaf: float) -> np.ndarray:
    """PCL VoxelGrid: the centroid (float32) of the points in each occupied voxel of size ``leaf``,
    voxels anchored at the origin, in PCL's order. Non-finite points are ignored (as PCL does)."""
    if not leaf > 0:
        raise ValueError(f"voxel leaf size must be > 0, got {leaf}")
    return voxel_centroids(points, leaf)


# ---- euclidean clusters -------------------------------------------------------------------------
def _cluster_labels(points: np.ndarray, tolerance: float) -> np.ndarray:
    """Component label (the smallest member index) of each point, single linkage at ``tolerance``."""
    return kc.components(np.ascontiguousarray(points, dtype=np.float64), float(tolerance))


def _order_clusters(labels: np.ndarray, min_size: int, max_size: int) -> list[np.ndarray]:
    """Index arrays (ascending) of the clusters within [min_size, max_size], largest first, ties by
    their smallest index (PCL leaves tie order unspecified)."""
    n = len(labels)
    _, members, offsets, *_ = ks.cluster_table(labels, np.zeros((n, 3)), np.zeros(n), min_size, max_size)
    return [members[offsets[c]:offsets[c + 1]] for c in range(len(offsets) - 1)]


def euclidean_clusters(points: np.ndarray, tolerance: float, min_size: int = 1,
                       max_size: int = 2**31 - 1) -> list[np.ndarray]:
    """PCL EuclideanClusterExtraction: points closer than ``tolerance`` (strictly) are linked,
    clusters are the connected components; those with fewer than ``min_size`` or more than
    ``max_size`` points are dropped. Returns index arrays, largest cluster first."""
    if not tolerance > 0:
        raise ValueError(f"cluster tolerance must be > 0, got {tolerance}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        return []
    if not np.isfinite(pts).all():
        raise ValueError("euclidean_clusters needs finite points (drop NaN / inf points first)")
    if np.abs(pts).max() > 1e150 or tolerance > 1e150:
        raise ValueError("euclidean_clusters: coordinates and tolerance must be below 1e150")  # squares overflow
    return _order_clusters(_cluster_labels(pts, tolerance), min_size, max_size)


# ---- one box ------------------------------------------------------------------------------------
def pinhole(intr: Intrinsics) -> Pinhole:
    return Pinhole(float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy))


def box_params(cfg, cloud_range: float) -> BoxParams:
    """The compiled box segmentation's settings from a ``SegmentationConfig`` (points taken up to
    ``cloud_range`` metres)."""
    return BoxParams(float(cloud_range), float(cfg.far_fraction), float(cfg.center_window), float(cfg.max_range),
                     float(cfg.voxel_size), float(cfg.cluster_tolerance), int(cfg.min_cluster_size),
                     int(cfg.max_cluster_size), float(cfg.score_weight), float(cfg.continuation_penalty))


def score_box(frame: Frame, box: np.ndarray, outer: np.ndarray, stride: int,
              ground: tuple[np.ndarray, float] | None, ground_distance: float, params: BoxParams) -> BoxSegmentation:
    """The box's cloud (``outer``: the box grown by the context ring; pixels every ``stride``), with
    the points within ``ground_distance`` of the floor plane ``ground`` or below it left out, its
    drop tests, 3D centre, clusters and eq. 1 scores: ``kernels.segmentation.segment_box``."""
    n = np.zeros(3) if ground is None else np.asarray(ground[0], dtype=float)
    off = 0.0 if ground is None else float(ground[1]) - ground_distance
    return ks.segment_box(frame.depth, pinhole(frame.intrinsics), box, outer, stride, n, off, params)


def drop_reason(status: int, cfg, cloud_range: float, ground) -> str:
    """Why a box with ``segment_box`` status ``status`` (not OK) gives no segment."""
    r = cfg.max_range
    if status == ks.BEYOND_RANGE:
        # a detected object fills most of its box: when most of the box's depth is beyond the
        # range, so is the object, and the nearer points are something in front of it or the floor
        return f"the object is beyond max_range ({r} m): most of the box's depth is beyond {cloud_range} m"
    if status == ks.NO_POINTS:
        return (f"no valid depth within {cloud_range} m in the box" if ground is None
                else f"only floor points (or none within {cloud_range} m) in the box")
    return f"the object at the box centre is beyond max_range ({r} m)"


def segment_of(det: Detection, scored: ScoredClusters, best: int, scores: np.ndarray) -> Segment:
    """The Segment of cluster ``best`` of ``scored`` (``scores``: every cluster's, as chosen)."""
    grouped = scored.cent[scored.members]  # cluster c's voxel centroids are grouped[offsets[c]:offsets[c + 1]]
    off = scored.offsets
    clusters = [grouped[off[c]:off[c + 1]] for c in range(len(scores))]
    lo, hi = ks.cluster_bounds(scored.box_cols, scored.point_voxel, scored.cluster_of, best)
    return Segment(detection=det, center=scored.centres[best], box_min=lo, box_max=hi,
                   points=clusters[best].copy(), clusters=clusters, scores=scores.tolist(), chosen=best,
                   continuation=float(scored.continuation[best]))


def cluster_points(scored: ScoredClusters, c: int) -> np.ndarray:
    """Cluster ``c``'s voxel centroids."""
    return scored.cent[scored.members[scored.offsets[c]:scored.offsets[c + 1]]]


def oriented_extent(points: np.ndarray) -> float:
    """Longest edge of the points' principal-axes box (rotation invariant, unlike the AABB)."""
    if len(points) < 2:
        return 0.0
    p = np.asarray(points, dtype=np.float64)
    q = p - p.mean(axis=0)
    axes = np.linalg.eigh(q.T @ q)[1]
    proj = q @ axes
    return float((proj.max(axis=0) - proj.min(axis=0)).max())
