"""Detection segmentation (main paper, section 3.4): box -> depth points -> voxel grid -> euclidean
clusters -> the cluster with the best score of eq. 1 -> centre + axis-aligned box, camera frame.

``voxel_downsample`` has PCL ``VoxelGrid`` semantics: voxel (i, j, k) = floor(p * (1 / leaf)) computed
in float32 as PCL does (voxels anchored at the origin, unlike Open3D which anchors them at
min - leaf/2), one centroid per occupied voxel, in PCL's output order (linear voxel index, x fastest).
``euclidean_clusters`` has PCL ``EuclideanClusterExtraction`` semantics: single linkage with a
strict ``distance < tolerance``, clusters outside [min_size, max_size] dropped whole, largest first.
``Segmenter`` (the stage) adds to the paper, each measured on the simulator (see ``segment_one``):
the floor plane (``fit_ground_plane``, RANSAC once per frame, tracked in the map frame) removed
from every box, and so are walls (``walls.py``: vertical planes with nothing seen behind them,
kept in the map frame); boxes whose depth lies mostly beyond the range dropped; a context ring
around the box that marks clusters carrying on past it (a support, a wall); the support split (a
cup from the table top under it); touching objects parted where their boxes overlap
(``_split_touching``); floor-standing furniture extended to the floor and, seen from one side
only, to its class's least depth. Optional, off by default: a class size prior (``MAX_EXTENT``).

Speed: the per-point and per-voxel loops (a box's cloud, its voxel grid, the clusters, the ring's
nearest voxels, the box's 3D centre) are compiled (``kernels``); at ~10^4 points a box, numpy's
call overhead had been most of the stage's time. A box's points come in image scan order, so runs
of neighbouring pixels fall in the same voxel and only the runs are sorted. Clustering runs on the
voxel centroids, with neighbours searched on a grid of edge = the tolerance.
"""
from __future__ import annotations

import zlib

import numpy as np

from . import kernels
from .kernels import common as kc
from .kernels import segmentation as ks
from .classes import SUPPORT_CLASSES
from .frame import Detection, Frame, Segment
from .geometry import finite_pose, iou_pair, iou_xyxy
from .walls import WallTracker, fit_walls


# ---- voxel grid ---------------------------------------------------------------------------------
def _voxelize(points: np.ndarray, leaf: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``_voxelize_cols`` of finite (N, 3) points."""
    return _voxelize_cols(np.ascontiguousarray(np.asarray(points, dtype=np.float32).T), leaf)


def _voxelize_cols(cols: np.ndarray, leaf: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Voxel grid of finite points given as C-contiguous float32 columns (3, N).

    Returns ``(centroids (M, 3) float32 in PCL order, counts (M,), point_voxel (N,))``: each
    point's voxel (an index into the centroids)."""
    keys = kc.pcl_voxel_keys(cols, leaf)
    if len(keys) < cols.shape[1]:  # absurd extents for the leaf: rank the (k, j, i) rows instead
        floors = np.floor(cols * (np.float32(1.0) / np.float32(leaf))).astype(np.float64)
        keys = np.unique(floors[::-1].T, axis=0, return_inverse=True)[1].ravel().astype(np.int64)
    return kc.voxels_of_keys(keys, cols)


def voxel_downsample(points: np.ndarray, leaf: float) -> np.ndarray:
    """PCL VoxelGrid: the centroid (float32) of the points in each occupied voxel of size ``leaf``,
    voxels anchored at the origin, in PCL's order. Non-finite points are ignored (as PCL does)."""
    if not leaf > 0:
        raise ValueError(f"voxel leaf size must be > 0, got {leaf}")
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    finite = np.isfinite(pts)
    if not finite.all():
        pts = pts[finite.all(axis=1)]
    if len(pts) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    return _voxelize(pts, leaf)[0]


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


# ---- supporting plane ---------------------------------------------------------------------------
def _axis_vector(name: str) -> np.ndarray:
    v = np.zeros(3)
    v["xyz".index(name[1])] = 1.0 if name[0] == "+" else -1.0
    return v


def _content_seed(points: np.ndarray) -> int:
    """A RANSAC seed from the sampled points themselves: the same images give the same planes
    whatever their frame numbers (a log renumbered from 0 maps as the original folder)."""
    return zlib.crc32(np.ascontiguousarray(points).tobytes()) & 0xFFFF


def fit_ground_plane(points: np.ndarray, down: np.ndarray, max_tilt_deg: float, distance: float,
                     min_fraction: float, iterations: int = 256, seed: int = 0) -> tuple[np.ndarray, float] | None:
    """The supporting (ground) plane among ``points`` (N, 3), camera frame: ``(n, c)`` with unit
    normal ``n`` pointing *down* (n . down > 0) and offset c, so that n . p - c is a point's height
    *below* the plane (points above it have n . p < c), or None when no such plane has the support.

    RANSAC over plane hypotheses whose normal is within ``max_tilt_deg`` of ``down``; a hypothesis'
    support is its inliers within ``distance``. The floor is not always the best-supported
    horizontal plane (a table top seen from close by can hold more pixels), but it is the one with
    nothing under it: among the hypotheses with at least a quarter of the best support (and
    ``min_fraction`` of the points) the one with the fewest points more than ``distance`` below it
    gives the level, the best-supported hypothesis at that level the plane, which is then refitted
    to its inliers by least squares. 256 draws: a floor holding 15 % of the samples is drawn clean
    (all three points on it) with a probability of 0.58 (96 draws: 0.28), and a wrong first floor
    stays tracked for a while (docs/decisions.md)."""
    n_pts = len(points)
    if n_pts < 20:
        return None
    rng = np.random.default_rng(seed)
    P = np.ascontiguousarray(points, dtype=np.float64)
    cos_tilt = float(np.cos(np.radians(max_tilt_deg)))
    found, n, off = ks.ground_hypothesis(P, rng.integers(0, n_pts, size=(iterations, 3)),
                                              np.asarray(down, dtype=np.float64), cos_tilt, float(distance),
                                              float(min_fraction))
    if not found:
        return None
    for _ in range(2):  # least-squares refit to the inliers (normal = least-variance direction)
        inl = P[np.abs(P @ n - off) < distance]
        if len(inl) < 3:
            return None
        mu = inl.mean(axis=0)
        _, sv, vt = np.linalg.svd(inl - mu, full_matrices=False)
        if sv[1] < 0.1 * np.sqrt(len(inl)):
            return None  # inliers spread < 0.1 m (std) across: a crease of two planes, not a floor
        n2 = vt[2]
        n2 = n2 * np.sign(n2 @ down)
        if n2 @ down < cos_tilt:
            return None  # the points of a steeper plane (a band across it), not a floor
        n, off = n2, float(n2 @ mu)
    return n, float(off)


# ---- class size prior ---------------------------------------------------------------------------
# Largest plausible extent (longest edge of the object's oriented box, metres) of common indoor
# COCO classes, generous (an armchair, a large fridge, a long sofa). A cluster longer than this is
# not the detected object but something it stands against or behind (a table top in a chair's
# box, a wall, the floor), so ``Segmenter`` passes it over when another cluster fits. Classes
# not listed are not limited.
MAX_EXTENT: dict[str, float] = {
    "person": 2.2, "bench": 2.5, "chair": 1.1, "couch": 3.0, "potted plant": 2.0, "bed": 2.5,
    "dining table": 3.5, "toilet": 1.0, "tv": 2.0, "laptop": 0.6, "mouse": 0.2, "remote": 0.3,
    "keyboard": 0.7, "cell phone": 0.25, "microwave": 0.8, "oven": 1.2, "toaster": 0.5, "sink": 1.2,
    "refrigerator": 2.3, "book": 0.5, "clock": 0.7, "vase": 0.8, "bottle": 0.5, "wine glass": 0.35,
    "cup": 0.3, "bowl": 0.5, "teddy bear": 1.2, "backpack": 0.8, "handbag": 0.7, "suitcase": 1.0,
}


# With a pose, the walls are fitted on every WALL_FIT_EVERY-th frame with detections.
WALL_FIT_EVERY = 3


_BAND = 0.02  # m: height bands in which the support split and the table trim look for a horizontal surface


def _mode(bins: np.ndarray) -> int:
    """The most common value of non-empty int ``bins`` (the lowest on a tie)."""
    b0 = int(bins.min())
    return b0 + int(np.argmax(np.bincount(bins - b0)))


# Two detections' boxes overlapping by more than this IoU are one object under two classes: they
# never rival each other (``_exclusive``) nor explain each other's clusters (``_smaller_boxes``).
_SAME_BOX_IOU = 0.7

# A box whose points are more than this fraction wall points keeps them (an object on the wall).
_ON_WALL = 0.9

# Largest angle between a frame's floor fit and the floor known so far (map frame) for the fit to be used.
_FLOOR_TURN_DEG = 3.0  # 6 gave office seeds 1-5 a mean position error of 0.144 m, 3 gives 0.126 m
_FLOOR_RESET = 5  # consistent fits refused for their tilt that replace the known floor

# Classes whose top is their highest surface: what stands on it is removed (``_trim_above_top``).
TOP_CLASSES = ("dining table",)
_MIN_TOP = 0.3  # m above the floor: a table's top is higher; its legs' feet and the floor are not a top
# Furniture that stands on the floor: its segment reaches down to the floor plane (``floor_standing``).
FLOOR_CLASSES = ("dining table", "bed", "bench", "couch", "chair", "refrigerator", "toilet")


# Smallest plausible horizontal extent (metres) of floor-standing furniture, real-world sizes: a
# segment seen from one side only is at least this deep behind its visible face (``min_depth``).
MIN_DEPTH: dict[str, float] = {
    "refrigerator": 0.6, "couch": 0.7, "bed": 0.9, "dining table": 0.6, "chair": 0.4, "toilet": 0.35,
    "bench": 0.3,
}


def max_extent_by_id() -> dict[int, float]:
    """``MAX_EXTENT`` keyed by class id."""
    from .classes import class_id
    return {class_id(name): v for name, v in MAX_EXTENT.items()}


def oriented_extent(points: np.ndarray) -> float:
    """Longest edge of the points' principal-axes box (rotation invariant, unlike the AABB)."""
    if len(points) < 2:
        return 0.0
    p = np.asarray(points, dtype=np.float64)
    q = p - p.mean(axis=0)
    axes = np.linalg.eigh(q.T @ q)[1]
    proj = q @ axes
    return float((proj.max(axis=0) - proj.min(axis=0)).max())


# Which of a box's 8 corners take the high bound on each axis (x slowest, z fastest).
_CORNER_HIGH = np.array([[x, y, z] for x in (False, True) for y in (False, True) for z in (False, True)])


# ---- the stage ----------------------------------------------------------------------------------
class Segmenter:
    """Turns 2D detections into camera-frame 3D segments (``cfg`` is a ``SegmentationConfig``).

    How eq. 1 is read: v = w * q_L / q_P + (1 - w) * (1 - h_L / h_max).
    - The paper writes the second term as h_L / h_max with h_L the distance of the cluster's centre
      to the box's 3D centre, but says the object "should most probably be present in the center";
      as printed, the term would reward clusters *far* from the centre. We use 1 - h_L / h_max, the
      closeness in [0, 1] (h_L <= h_max always: both centres lie inside the cloud's bounding box,
      whose diagonal is h_max), so a cluster nearer the centre scores higher, as the paper intends.
    - q_L and q_P count depth pixels (raw points), not voxels: the paper's first characteristic is
      that most *pixels* of a tight box belong to the object; voxel counts would instead weigh each
      cluster by its 3D surface area. Clusters themselves are found on the voxel centroids.
    - The box's 3D centre: mean of the points whose pixels overlap a window of ``center_window`` x
      the box size around the 2D centre (at least 1 px each side, clipped to the box); when that
      window has no valid depth it is doubled until it has (up to the whole box).
    - The cluster's centre is the mean of its voxel centroids (as PCL's compute3DCentroid on the
      clustered cloud); its box encloses the cluster's raw points (the voxel centroids would
      shrink the box by up to a voxel on every side); ``points`` are its voxel centroids.
    - "Beyond max_range": the paper uses only segmented detections within a 5 m *radius* of the
      camera (the sensor is noisy farther away). A detection is dropped when the object at its
      box centre is beyond that radius (``kernels.segmentation.box_center``), and its points are taken up to the radius
      plus ``range_margin`` (0.5 m), before the voxel grid. Taking every point of the box would
      let a far background win eq. 1 over a near object, and cluster thousands of far voxels for
      nothing. The cut at the radius itself shortens a couch or a bench whose near end is within
      5 m (office couches were mapped 0.6-1.5 m long for 1.9 m, 0.3 m off on average over seeds
      1-16); the margin keeps them whole (office seeds 1-16 mean position error 0.083 -> 0.071 m,
      no seed over 0.10 m). At 1 m chairs 4.5 m away took slivers of the noisy far floor for
      segments (issue-8 seed 1 precision 0.895).
    """

    def __init__(self, cfg) -> None:
        kernels.warm_up()
        self.cfg = cfg
        self.dropped: list[tuple[Detection, str]] = []  # the last call's dropped detections, with why
        self.ground: tuple[np.ndarray, float] | None = None  # the last call's supporting plane
        self.walls = np.zeros((0, 4))  # the last call's walls (rows n, c; camera frame)
        self._wall_tracker = WallTracker(confirm=2)
        self._floor_world: tuple[np.ndarray, float] | None = None  # the floor so far, map frame
        self._refused: tuple[np.ndarray, int] | None = None  # last fit refused for its tilt, how many in a row
        self._calls = 0  # segment() calls with detections (walls are fitted on every WALL_FIT_EVERY-th)
        self._sample_grid: tuple | None = None  # (image shape, _samples' pixel grid for it)
        self._max_extent = max_extent_by_id()
        from .classes import class_id
        self._supports = {class_id(name) for name in SUPPORT_CLASSES}
        self._on_floor = {class_id(name) for name in FLOOR_CLASSES}
        self._tops = {class_id(name) for name in TOP_CLASSES}
        self._min_depth = {class_id(name): v for name, v in MIN_DEPTH.items()}

    def segment(self, frame: Frame, dets: list[Detection]) -> list[Segment]:
        self.dropped = []
        out = []
        self.ground, self.walls = None, np.zeros((0, 4))
        if dets:
            pts = self._samples(frame)  # one sparse grid for the floor and the walls
            self.ground = self.ground_plane(frame, pts)
            # With a pose the walls are kept in the map frame, so a fit on every WALL_FIT_EVERY-th
            # call is enough (~2 ms a fit). Counted in calls, not frame indices: a player that
            # drops frames could otherwise hit only indices that are never fitted. (Fitting the
            # floor that seldom too cost office seeds 1-10 precision 0.983 -> 0.975 and recall
            # 0.973 -> 0.963.)
            self.walls = self.wall_planes(frame, pts, self._calls % WALL_FIT_EVERY == 0)
            self._calls += 1
        smaller = self._smaller_boxes(dets)
        for det, others in zip(dets, smaller):
            seg = self.segment_one(frame, det, self.ground, to_floor=False, walls=self.walls, others=others)
            if isinstance(seg, str):
                self.dropped.append((det, seg))
            else:
                out.append(seg)
        for s in out:
            s.box_fit = self._fit(frame, s)
        if self.cfg.exclusive and len(out) > 1:
            out = self._exclusive(frame, out)
        if self.cfg.split_touching and len(out) > 1:
            self._split_touching(frame, out)
        return [self._finish(s, self.ground) for s in out]

    def _split_touching(self, frame: Frame, segs: list[Segment]) -> None:
        """Not in the paper: two objects side by side that the cluster tolerance links into one
        cluster (a potted plant 2.5 cm from a couch's end) each take part of the other where
        their boxes overlap, which pulls both boxes towards the other object (office plants
        beside a couch were mapped 0.2-0.3 m off). For two detections whose boxes overlap
        (IoU <= 0.7: two objects), a segment's points that project into the other box are
        contested, the rest is its own core; each contested point goes to the segment whose
        core reaches it first along the two segments' points (``kernels.segmentation.geodesic_owner``, links
        under the cluster tolerance) and is removed from the other. Skipped when a segment lies
        wholly in the other's box (a cup on a table: no core to grow from; ``explained`` and
        ``_exclusive`` handle those). Centres and boxes follow the points that are left."""
        boxes = np.array([np.asarray(s.detection.box, dtype=float) for s in segs])
        if not np.isfinite(boxes).all():
            return
        iou = iou_xyxy(boxes, boxes)
        pairs = np.ascontiguousarray(np.argwhere(np.triu((iou > 0.0) & (iou <= _SAME_BOX_IOU), 1)), dtype=np.int64)
        if not len(pairs):
            return
        pts = [np.asarray(s.points, dtype=np.float64).reshape(-1, 3) for s in segs]
        offsets = np.cumsum([0] + [len(p) for p in pts])
        intr = frame.intrinsics
        keep_all = ks.split_touching(np.concatenate(pts), offsets, boxes, float(intr.fx), float(intr.fy),
                                          float(intr.cx), float(intr.cy), pairs, float(self.cfg.cluster_tolerance))
        for k, s in enumerate(segs):
            keep = keep_all[offsets[k]:offsets[k + 1]]
            if not keep.all() and keep.sum() >= max(3, int(self.cfg.min_cluster_size)):
                self._keep_points(s, keep)

    def _smaller_boxes(self, dets: list[Detection]) -> list[np.ndarray | None]:
        """For each detection of support furniture (``SUPPORT_CLASSES``), the boxes (M, 4) of the
        frame's other detections that overlap it and are smaller (area), leaving out near-equal
        boxes (IoU > 0.7: one object under two classes); None for other classes, when there are
        none or with ``explained`` off. See ``_pick``. Only support furniture: a table's or a
        couch's box holds the chairs in front and what stands on it, and its own top and legs are
        still there to choose; a chair's box whose winning cluster is a bottle on the table behind
        it has only fragments left (office seed 6: chair position errors 0.02-0.09 -> 0.21-0.23 m
        when every class passed explained clusters over)."""
        out: list[np.ndarray | None] = [None] * len(dets)
        if self.cfg.explained <= 0 or len(dets) < 2:
            return out
        boxes = np.array([np.asarray(d.box, dtype=float) for d in dets])
        if not np.isfinite(boxes).all():
            return out
        area = np.maximum(boxes[:, 2] - boxes[:, 0], 0.0) * np.maximum(boxes[:, 3] - boxes[:, 1], 0.0)
        iou = iou_xyxy(boxes, boxes)
        for i in range(len(dets)):
            if int(dets[i].class_id) not in self._supports:
                continue
            j = np.flatnonzero((iou[i] > 0.0) & (iou[i] <= _SAME_BOX_IOU) & (area < area[i]))
            if len(j):
                out[i] = boxes[j]
        return out

    def _exclusive(self, frame: Frame, segs: list[Segment]) -> list[Segment]:
        """Not in the paper: one cluster, one object. A table's box holds the chair in front of it,
        a chair's box the bottle on the table behind it, and the object in front often wins eq. 1
        in both boxes: the map then gets a second, wrong-class object on it. The detection whose
        box fits a cluster best (IoU of the box with the cluster's projected 2D box) keeps it; a
        detection whose chosen cluster shares most of its voxels with a kept one is dropped (the
        object map does not count that as a miss of what lies in its box). Taking the detection's
        next-best cluster instead was measured worse: those are mostly fragments (on sim://office
        seed 3 precision 0.69 against 0.86 when dropping). Detections whose boxes nearly coincide
        (IoU > 0.7: one object under two classes) are left alone."""
        leaf = self.cfg.voxel_size

        def voxels(seg: Segment) -> np.ndarray:  # sorted unique voxel keys of the segment's points
            return kc.unique_voxel_keys(np.ascontiguousarray(seg.points), float(leaf))

        boxes = np.array([np.asarray(s.detection.box, dtype=float) for s in segs])
        iou = iou_xyxy(boxes, boxes)
        contested = np.flatnonzero(((iou > 0.0) & (iou <= _SAME_BOX_IOU)).any(axis=1))  # only these can have rivals
        kept: list[tuple[int, np.ndarray]] = []
        keep = np.ones(len(segs), dtype=bool)
        for i in sorted(contested, key=lambda i: -segs[i].box_fit):
            # other objects' boxes that overlap
            rivals = [(j, kv) for j, kv in kept if 0.0 < iou[i, j] <= _SAME_BOX_IOU]
            vox = voxels(segs[i]) if rivals else None
            if rivals and any(ks.common_count(vox, kv) > 0.5 * min(len(vox), len(kv))
                              for _, kv in rivals):
                self.dropped.append((segs[i].detection, "its cluster belongs to a better-fitting detection"))
                keep[i] = False
            else:
                kept.append((i, vox if vox is not None else voxels(segs[i])))
        return [s for s, k in zip(segs, keep) if k]

    @staticmethod
    def _fit(frame: Frame, seg: Segment) -> float:
        """IoU of the detection's box with the image bounds of the segment's points."""
        intr = frame.intrinsics
        uv, n = ks.projected_bounds(np.asarray(seg.points), float(intr.fx), float(intr.fy), float(intr.cx),
                                         float(intr.cy))
        return iou_pair(uv, np.asarray(seg.detection.box, dtype=float)) if n else 0.0

    def _samples(self, frame: Frame) -> np.ndarray | None:
        """Camera-frame points of a sparse grid (~2,500) of the depth image within max_range, for the
        floor and wall fits (None when fewer than 20)."""
        depth = frame.depth
        h, w = depth.shape[:2]
        if self._sample_grid is None or self._sample_grid[0] != (h, w):
            step = max(1, int(np.sqrt(h * w / 2500.0)))
            self._sample_grid = ((h, w), np.mgrid[step // 2:h:step, step // 2:w:step])
        vv, uu = self._sample_grid[1]
        z = depth[vv, uu].astype(np.float64)
        ok = np.isfinite(z) & (z > 0) & (z <= self.cfg.max_range)
        if ok.sum() < 20:
            return None
        intr = frame.intrinsics
        z, uu, vv = z[ok], uu[ok], vv[ok]
        return np.stack([(uu - intr.cx) / intr.fx * z, (vv - intr.cy) / intr.fy * z, z], axis=1)

    def wall_planes(self, frame: Frame, samples: np.ndarray | None = None, fit: bool = True) -> np.ndarray:
        """The walls (``walls.fit_walls`` on this frame's samples, kept by a ``WallTracker`` in the
        map frame) as (K, 4) rows (n, c), camera frame (``samples``: this frame's ``_samples``,
        computed here when not given); none with ``wall_removal`` off. New walls
        need this frame's floor (it gives the vertical; ``ground_removal``); known walls are
        returned without one, and without a fit when ``fit`` is false and there is a pose."""
        cfg = self.cfg
        if not cfg.wall_removal:
            return np.zeros((0, 4))
        if self.ground is None:  # no vertical to fit new walls by; the known ones still stand
            return self._wall_tracker.update([], frame.world_from_camera)
        pts = None
        if fit or not finite_pose(frame.world_from_camera):
            pts = samples if samples is not None else self._samples(frame)
        fits = []
        if pts is not None:
            n, off = self.ground
            hgt = off - pts @ n
            up = hgt > cfg.ground_distance
            fits = fit_walls(pts[up], n, hgt[up], cfg.wall_distance, cfg.wall_min_fraction, cfg.wall_min_width,
                             cfg.wall_min_height, seed=_content_seed(pts))
        return self._wall_tracker.update(fits, frame.world_from_camera, pts)

    def ground_plane(self, frame: Frame, samples: np.ndarray | None = None) -> tuple[np.ndarray, float] | None:
        """The frame's supporting plane (camera frame, see ``fit_ground_plane``) or None
        (``samples``: this frame's ``_samples``, computed here when not given).

        Why (not in the paper): a box around a table, chair or plant holds floor pixels, and at the
        paper's 0.1 m tolerance the floor links to the legs into one large cluster that wins eq. 1
        on size (in the simulator single segments sat 0.31 m, median, from the true box centre;
        many map objects were 2-4 m chunks of floor). The floor is one plane across the whole
        image, so it is found once per frame on a sparse grid of the depth image and its points
        are removed from every box before clustering.
        Which way is down: a recording's world frame is arbitrary (z-up, y-up, or the first camera
        pose), so by default (``ground_axis`` "camera") down is the camera's image-down axis (+y of
        the optical frame) and the plane's normal may tilt ``ground_max_tilt`` from it (a hand-held
        or robot camera is roughly upright, pitched down to look at the floor); when the world
        frame's up axis is known (the simulator: "+z") down comes from the pose instead, which
        also holds for a camera rolled or pitched steeply."""
        cfg = self.cfg
        if not cfg.ground_removal:
            return None
        if cfg.ground_axis == "camera" or frame.world_from_camera is None:
            down = np.array([0.0, 1.0, 0.0])
        else:
            R = np.asarray(frame.world_from_camera, dtype=float)[:3, :3]
            down = -(R.T @ _axis_vector(cfg.ground_axis))
            if not np.all(np.isfinite(down)) or np.linalg.norm(down) < 0.5:
                down = np.array([0.0, 1.0, 0.0])
            down /= np.linalg.norm(down)
        pts = samples if samples is not None else self._samples(frame)
        if pts is None:
            return None
        plane = fit_ground_plane(pts, down, cfg.ground_max_tilt, cfg.ground_distance, cfg.ground_min_fraction,
                                 seed=_content_seed(pts))
        return self._track_floor(plane, frame.world_from_camera)

    def _track_floor(self, plane: tuple[np.ndarray, float] | None,
                     pose: np.ndarray | None) -> tuple[np.ndarray, float] | None:
        """Keep the floor across frames in the map frame. A frame that shows no floor (the camera
        close to a desk) gets its lowest well-supported plane from a table top or a counter, and
        removing everything below that plane removes the chairs under it (in the simulator 15 % of
        office frames did). So a frame's plane that lies more than ``floor_jump`` above the floor
        seen so far, or tilted more than ``_FLOOR_TURN_DEG`` from it, is replaced by that floor; a
        plane at about its height (or lower) updates it (normal: running mean; offset: the newest
        fit), which lets it follow pose drift. Needs the pose; without one each frame stands alone."""
        if not finite_pose(pose):
            return plane
        R, t = np.asarray(pose[:3, :3], dtype=float), np.asarray(pose[:3, 3], dtype=float)
        known = self._floor_world
        if plane is not None:
            n_w = R @ plane[0]
            c_w = plane[1] + float(n_w @ t)  # n_w . p_world = c_w on the plane, n_w pointing down
            # compared by the camera's height above each plane (n . p < c above it), which also
            # ranks two planes of slightly different tilt sensibly; the floor does not turn in the
            # map frame, so a plane tilted away from it (a band across a seat and a wall) is not it
            higher = known is not None and c_w - n_w @ t <= known[1] - known[0] @ t - self.cfg.floor_jump
            tilted = known is not None and n_w @ known[0] <= np.cos(np.radians(_FLOOR_TURN_DEG))
            if tilted and not higher:
                # The known floor may itself be a tilted fit (the first frames gave one 10 degrees
                # off, and every true fit after it was then refused): fits that agree with each
                # other but not with it, _FLOOR_RESET times in a row, replace it.
                same = self._refused is not None and n_w @ self._refused[0] > np.cos(np.radians(3.0))
                self._refused = (n_w, (self._refused[1] + 1) if same else 1)
                if self._refused[1] >= _FLOOR_RESET:
                    known, tilted, self._refused = None, False, None
            if not higher and not tilted:
                self._refused = None
                if known is not None:
                    # the normal is a running mean (one tilted fit cannot turn the floor); the
                    # offset follows the newest fit, through the same point of it
                    m = 0.9 * known[0] + 0.1 * n_w
                    m /= np.linalg.norm(m)
                    on = R @ (plane[0] * plane[1]) + t  # the fit's point nearest the camera
                    n_w, c_w = m, float(m @ on)
                self._floor_world = (n_w, c_w)
                return R.T @ n_w, float(c_w - n_w @ t)
        if known is None:
            return None
        n_c = R.T @ known[0]
        return n_c, float(known[1] - known[0] @ t)

    def segment_one(self, frame: Frame, det: Detection, ground: tuple[np.ndarray, float] | None = None,
                    to_floor: bool = True, walls: np.ndarray | None = None,
                    others: np.ndarray | None = None) -> Segment | str:
        """The segment of one detection, or a string saying why there is none (``to_floor`` false:
        the chosen cluster as it is, without ``_finish``'s steps). ``ground`` (from
        ``ground_plane``): points within ``ground_distance`` of that plane, or below it, are
        removed before clustering; so are those within ``wall_distance`` of a wall of ``walls``
        (from ``wall_planes``). ``others``: boxes (M, 4) of smaller detections whose objects' clusters
        eq. 1 passes over (see ``_pick``).

        Not in the paper, the context ring: the box is grown by ``context_margin`` on every side and
        the ring's points are backprojected too (see ``_pick`` for how they count). A detector's box
        is tight around its object, so the object's cluster ends at the box edge while a table top
        under a cup, a table behind a chair or a wall carries on into the ring. ``continuation`` in [0, 1] measures
        that (a cluster's share of points in the ring, relative to the ring's share of all points)
        and costs ``continuation_penalty`` of eq. 1's score. Eq. 1's counts, the centre, the
        box and the points use the points inside the box only, as the paper does.

        The cloud, the drop tests, the 3D centre and the first clustering are one compiled call
        (``kernels.segmentation.segment_box``); a box that is nearly all wall keeps the wall's points (a clock or
        a picture hangs on it and has no points without them)."""
        cfg = self.cfg
        box = np.asarray(det.box, dtype=float)
        if not np.isfinite(box).all() or box[2] <= box[0] or box[3] <= box[1]:
            return "empty or invalid box"
        intr = frame.intrinsics
        gx = max(cfg.context_min_px, cfg.context_margin * (box[2] - box[0])) if cfg.context_margin > 0 else 0.0
        gy = max(cfg.context_min_px, cfg.context_margin * (box[3] - box[1])) if cfg.context_margin > 0 else 0.0
        outer = np.array([box[0] - gx, box[1] - gy, box[2] + gx, box[3] + gy])
        # Speed (not in the paper): a large box is sampled on a pixel grid of ``stride`` so that it
        # gives about ``max_box_pixels`` points. Eq. 1's terms are ratios of pixel counts and
        # centres, which the grid keeps; at 0.05 m voxels every voxel a box sees still gets points.
        area = max(1.0, (outer[2] - outer[0]) * (outer[3] - outer[1]))
        stride = 1 if cfg.max_box_pixels <= 0 else max(1, int(np.ceil(np.sqrt(area / cfg.max_box_pixels))))
        walls = np.zeros((0, 4)) if walls is None else np.ascontiguousarray(walls, dtype=np.float64).reshape(-1, 4)
        r, margin = cfg.max_range, cfg.range_margin
        status, cols, inside, center3d, scored = ks.segment_box(
            frame.depth, float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy), box, outer, stride,
            float(r + margin), np.zeros(3) if ground is None else np.asarray(ground[0], dtype=float),
            0.0 if ground is None else float(ground[1]) - cfg.ground_distance, walls, float(cfg.wall_distance),
            _ON_WALL, float(cfg.far_fraction), float(cfg.center_window), float(r), float(cfg.voxel_size),
            float(cfg.cluster_tolerance), int(cfg.min_cluster_size), int(cfg.max_cluster_size),
            float(cfg.score_weight), float(cfg.continuation_penalty))
        if status == 1:
            # A detected object fills most of its box: when most of the box's depth is beyond
            # the range, so is the object, and the nearer points are something in front of it
            # or the floor (a bench 6 m away otherwise became a patch of floor 4 m away).
            return f"the object is beyond max_range ({r} m): most of the box's depth is beyond {r + margin} m"
        if status == 2:
            return (f"no valid depth within {r + margin} m in the box" if ground is None
                    else f"only floor or wall points (or none within {r + margin} m) in the box")
        if status == 3:
            return f"the object at the box centre is beyond max_range ({r} m)"
        explain = None if others is None else (others, (float(intr.fx), float(intr.fy), float(intr.cx),
                                                        float(intr.cy)))
        seg = self._split_support(det, cols, inside, center3d, ground, explain, scored)
        if isinstance(seg, str) or not to_floor:
            return seg
        return self._finish(seg, ground)

    def _finish(self, seg: Segment, ground: tuple[np.ndarray, float] | None) -> Segment:
        """The steps after the cluster is chosen (and after ``_exclusive``, which compares the
        clusters as chosen: trimming a table first let a chair's box keep the table's cluster
        with what stands on it, office seed 5): the table trim, then floor-standing furniture."""
        return self._floor_standing(self._trim_above_top(seg, ground), ground)

    def _trim_above_top(self, seg: Segment, ground: tuple[np.ndarray, float] | None) -> Segment:
        """Not in the paper: a table's cluster holds what stands on it (a laptop, cups, a bottle:
        linked to the top at the cluster tolerance), which lifts its box 0.2-0.3 m above the top
        (office tables' map boxes were 1.0 m tall for 0.75 m tables, their centres 0.1 m high).
        A table's top is its highest surface, so for ``TOP_CLASSES`` the points more than
        ``ground_distance`` above the top (the most populated 2 cm height band above ``_MIN_TOP``)
        are removed."""
        cfg = self.cfg
        if ground is None or not cfg.trim_above_top or int(seg.detection.class_id) not in self._tops:
            return seg
        n, off = ground
        pts = np.asarray(seg.points, dtype=np.float64)
        hgt = off - pts @ n  # height above the floor
        high = hgt > _MIN_TOP
        if high.sum() < 3:
            return seg
        top = (_mode(np.floor(hgt[high] / _BAND).astype(np.int64)) + 1) * _BAND  # upper edge of the top's band
        keep = hgt <= top + cfg.ground_distance
        if keep.all() or keep.sum() < 3:
            return seg
        return self._keep_points(seg, keep)

    def _keep_points(self, seg: Segment, keep: np.ndarray) -> Segment:
        """``seg`` with only its points where ``keep``: the centre is their mean, the box shrinks
        to their voxels (the points are voxel centroids)."""
        kept = np.asarray(seg.points, dtype=np.float64)[keep]
        half = self.cfg.voxel_size / 2.0
        seg.points = np.asarray(seg.points)[keep]
        seg.center = kept.mean(axis=0)
        lo, hi = kc.aabb(kept)
        seg.box_min = np.maximum(seg.box_min, lo - half)
        seg.box_max = np.minimum(seg.box_max, hi + half)
        return seg

    def _floor_standing(self, seg: Segment, ground: tuple[np.ndarray, float] | None) -> Segment:
        if ground is None or not self.cfg.floor_standing or int(seg.detection.class_id) not in self._on_floor:
            return seg
        return self._to_floor(seg, ground)

    def _to_floor(self, seg: Segment, ground: tuple[np.ndarray, float]) -> Segment:
        """Not in the paper: a table is seen from above as its top, a chair behind a table as its
        back, so their segments' centres sit well above the objects' (0.2-0.35 m for tables in the
        simulator). Furniture of ``FLOOR_CLASSES`` stands on the floor, so its box is extended
        down to the floor plane, its centre put half-way between the floor and the segment's top
        along the floor's normal (the across-floor position is kept), and its points get their
        footprint (each voxel centroid dropped onto the floor), which the object map's evidence
        box then spans. With ``min_depth``, a segment shallower (along the horizontal view
        direction) than its class's ``MIN_DEPTH`` is the object's near face: its footprint is
        also copied that much further away, and box and centre follow (on office seeds 1-10
        precision 0.914 -> 0.962, recall 0.967 -> 0.958, position error 0.118 -> 0.116 m)."""
        n, off = ground
        lo, hi = seg.box_min, seg.box_max
        corners = np.where(_CORNER_HIGH, hi, lo)  # (8, 3), x slowest
        pts = np.asarray(seg.points, dtype=np.float64)
        hgt = off - pts @ n  # height above the floor
        top = float(hgt.max())
        if top <= 0:
            return seg
        feet = corners + (off - corners @ n)[:, None] * n[None, :]  # the box's corners dropped to the floor
        seg.box_min = np.minimum(lo, feet.min(axis=0))
        seg.box_max = np.maximum(hi, feet.max(axis=0))
        seg.center = seg.center + (off - seg.center @ n - top / 2.0) * n
        up = hgt > self.cfg.ground_distance
        if up.any():
            foot = pts[up] + hgt[up, None] * n[None, :]
            extra = [foot]
            depth = self._min_depth.get(int(seg.detection.class_id)) if self.cfg.min_depth else None
            if depth is not None:
                # Seen from one side, the segment is the object's near face: its footprint is
                # extended away from the camera (the camera frame's origin) to the class's least depth.
                away = seg.center - (seg.center @ n) * n  # horizontal direction camera -> object
                norm = float(np.linalg.norm(away))
                if norm > 1e-6:
                    away /= norm
                    along = pts @ away
                    short = depth - float(along.max() - along.min())
                    if short > 0:
                        extra.append(foot + short * away)
                        far = corners + short * away
                        seg.box_min = np.minimum(seg.box_min, far.min(axis=0))
                        seg.box_max = np.maximum(seg.box_max, far.max(axis=0))
                        seg.center = seg.center + 0.5 * short * away
            seg.points = np.concatenate([np.asarray(seg.points),
                                         voxel_downsample(np.concatenate(extra), self.cfg.voxel_size)])
        return seg

    def _split_support(self, det: Detection, cols: np.ndarray, inside: np.ndarray, center3d: np.ndarray,
                       ground: tuple[np.ndarray, float] | None, explain: tuple | None, scored: tuple) -> Segment | str:
        """``scored``: ``kernels.segmentation.score_clusters`` of ``cols`` (the first clustering, done with the cloud)."""
        cfg = self.cfg
        chosen = self._choose(det, scored, explain)
        if isinstance(chosen, str):
            return chosen
        best, scores = chosen
        cls = int(det.class_id)
        # Furniture on the floor has no support but the floor (removed with the ground), so a
        # horizontal plane that carries on past its box is something else: the top of a table in
        # front of it or over it. Such a top crosses a chair's box, which is narrow, so it carries
        # on less than the table under a cup does (0.35-0.46 on office?parts=1, where eq. 1 chose
        # the top for 17 of 491 chair boxes on seed 3; 3 at 0.2).
        limit = cfg.support_continuation_floor if cls in self._on_floor else cfg.support_continuation
        cent, members, offsets, continuation = scored[1], scored[4], scored[5], scored[8]
        if not cfg.support_split or continuation[best] < limit or cls in self._supports:
            return self._segment_of(det, scored, best, scores)
        # Support split (not in the paper): the winner still carries on past the box, so it is the
        # object's support (a laptop, cup or book on a table links to the top at 0.1 m tolerance)
        # or background. The points of its dominant horizontal plane (normal = the floor's, else
        # the camera's down) are removed and the box is clustered again, so what stands on the
        # plane and what is under it (a chair pushed under a table) come apart (kept as is when that
        # leaves nothing or the surface is not mostly horizontal: a wall, a cupboard front).
        n = ground[0] if ground is not None else np.array([0.0, 1.0, 0.0])
        hgt = cent[members[offsets[best]:offsets[best + 1]]].astype(np.float64) @ n  # the winner's heights
        # the dominant 2 cm height band (+-1 band) must hold support_min_fraction of the cluster;
        # with a ring, the plane itself must carry on past the box (a table's own top ends at its
        # box even when the chairs pushed under it, linked to it, stick out); and some box point
        # must lie off the plane: above it (a cup) or below it (a chair)
        split, off_cols, off_inside, n_box = ks.support_plane(
            hgt, _BAND, float(cfg.support_min_fraction), cols, inside, np.asarray(n, dtype=np.float64),
            float(cfg.ground_distance), float(limit))
        if not split:
            return self._segment_of(det, scored, best, scores)
        again = self._pick(det, self._score(off_cols, off_inside, center3d, n_box), explain=explain)
        return self._segment_of(det, scored, best, scores) if isinstance(again, str) else again

    def _score(self, cols: np.ndarray, inside: np.ndarray, center3d: np.ndarray, n_box: int) -> tuple:
        """``kernels.segmentation.score_clusters`` of the box's points (``cols`` (3, N) where ``inside``; the
        rest is the context ring) with q_P = ``n_box``."""
        cfg = self.cfg
        return ks.score_clusters(cols, inside, float(cfg.voxel_size), float(cfg.cluster_tolerance),
                                      int(cfg.min_cluster_size), int(cfg.max_cluster_size),
                                      np.asarray(center3d, dtype=np.float64), float(cfg.score_weight),
                                      float(cfg.continuation_penalty), float(n_box))

    def _pick(self, det: Detection, scored: tuple, explain: tuple | None = None) -> Segment | str:
        """The segment of the best-scoring cluster of the box's points (``scored``: their
        ``kernels.segmentation.score_clusters``). q_P is the box's point count. Clusters are found on the box's
        points alone (the paper's clusters: ring points would bridge a cup to the table top beside
        it); a ring point counts for the cluster of the nearest box voxel within the tolerance of
        its voxel.

        Not in the paper, ``explain`` = (boxes (M, 4), (fx, fy, cx, cy)): the boxes of smaller
        detections overlapping this one. A cluster with an ``explained`` share of its voxels
        projecting inside one of them is that detection's object (a chair in front of a table fills
        the lower part of the table's box and wins eq. 1 there on size), so it is passed over when a
        cluster is left that is not (a cup's cluster in a table's box is explained by the cup's box
        too). ``_exclusive`` only catches the same cluster chosen twice: a chair made of a seat and
        a back gave its seat to the table's box and its back to its own."""
        chosen = self._choose(det, scored, explain)
        return chosen if isinstance(chosen, str) else self._segment_of(det, scored, *chosen)

    def _choose(self, det: Detection, scored: tuple, explain: tuple | None) -> tuple[int, np.ndarray] | str:
        """``_pick``'s choice: the best cluster's index and every cluster's score (after the
        size prior and ``explained``), or why there is none."""
        cfg = self.cfg
        cent, members, offsets, scores = scored[1], scored[4], scored[5], scored[7]
        k = len(scores)
        if k == 0:
            return "no cluster within the size limits"
        limit = self._max_extent.get(int(det.class_id)) if cfg.size_prior else None
        if limit is not None and k > 1:
            # Not in the paper: a cluster far longer than the class can be (a table top in the box
            # of a chair behind it) is passed over when another cluster is plausible; if none is,
            # eq. 1 decides alone (better a poor segment than none).
            fits = np.array([oriented_extent(cent[members[offsets[c]:offsets[c + 1]]]) <= cfg.size_prior_scale * limit
                             for c in range(k)])
            if fits.any() and not fits.all():
                scores = np.where(fits, scores, scores - 2.0)  # below every plausible cluster
        if explain is not None and k > 1:
            boxes, (fx, fy, cx, cy) = explain
            mine = ~ks.explained_clusters(cent, members, offsets, k,
                                               np.ascontiguousarray(boxes, dtype=np.float64), fx, fy, cx, cy,
                                               float(cfg.explained))
            if mine.any() and not mine.all():
                scores = np.where(mine, scores, scores - 2.0)
        return int(np.argmax(scores)), scores

    @staticmethod
    def _segment_of(det: Detection, scored: tuple, best: int, scores: np.ndarray) -> Segment:
        """The Segment of cluster ``best`` of ``scored`` (``scores``: every cluster's, as chosen)."""
        box_cols, cent, point_voxel, cluster_of, members, offsets, centres, _, continuation = scored
        grouped = cent[members]  # cluster c's voxel centroids are grouped[offsets[c]:offsets[c + 1]]
        clusters = [grouped[offsets[c]:offsets[c + 1]] for c in range(len(scores))]
        lo, hi = ks.cluster_bounds(box_cols, point_voxel, cluster_of, best)
        return Segment(detection=det, center=centres[best], box_min=lo, box_max=hi, points=clusters[best].copy(),
                       clusters=clusters, scores=scores.tolist(), chosen=best, continuation=float(continuation[best]))


def segment(frame: Frame, dets: list[Detection], cfg) -> list[Segment]:
    """One-shot form of ``Segmenter(cfg).segment(frame, dets)``."""
    return Segmenter(cfg).segment(frame, dets)


__all__ = ["voxel_downsample", "euclidean_clusters", "fit_ground_plane", "Segmenter", "segment"]
