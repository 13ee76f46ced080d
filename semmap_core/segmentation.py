"""Detection segmentation (main paper, section 3.4): box -> depth points -> voxel grid -> euclidean
clusters -> the cluster with the best score of eq. 1 -> centre + axis-aligned box, camera frame.

``voxel_downsample`` has PCL ``VoxelGrid`` semantics: voxel (i, j, k) = floor(p * (1 / leaf)) computed
in float32 as PCL does (voxels anchored at the origin, unlike Open3D which anchors them at
min - leaf/2), one centroid per occupied voxel, in PCL's output order (linear voxel index, x fastest).
``euclidean_clusters`` has PCL ``EuclideanClusterExtraction`` semantics: single linkage with a
strict ``distance < tolerance``, clusters outside [min_size, max_size] dropped whole, largest first.
``Segmenter`` (the stage) removes the frame's floor plane (``fit_ground_plane``, RANSAC once per
frame) from every box before clustering; optional, off by default: a class size prior
(``MAX_EXTENT``) and a support-surface split (see ``Segmenter.segment_one``).

Speed (the reason for the shapes below): a box's points come in image scan order, so runs of
neighbouring pixels fall in the same voxel; each point's voxel becomes one linear index (exact in
float32 / float64), runs of equal index are collapsed first, and only the runs are sorted: a few
hundred to a few thousand keys instead of ~10^4 points.
Clustering runs on the voxel centroids only: a KD-tree gives the pairs within the tolerance and a
vectorised union-find (hook larger root to smaller, then pointer-jump) labels the components,
which is several times cheaper than building a sparse graph for scipy's connected_components.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .frame import Detection, Frame, Segment
from .geometry import backproject

# Pairs are searched with radius tol * (1 - 4e-16): the KD-tree's test is "<=", PCL's is "<"; the
# shrink excludes exact ties (d == tol) and is below the rounding error of the distance itself.
_STRICT = 1.0 - 4e-16


# ---- voxel grid ---------------------------------------------------------------------------------
def _voxelize(points: np.ndarray, leaf: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``_voxelize_cols`` of finite (N, 3) points."""
    return _voxelize_cols(np.ascontiguousarray(np.asarray(points, dtype=np.float32).T), leaf)


def _voxelize_cols(cols: np.ndarray, leaf: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Voxel grid of finite points given as C-contiguous float32 columns (3, N).

    Returns ``(centroids (M, 3) float32 in PCL order, counts (M,), run_voxel (R,), run_length (R,))``
    where the points, in their given order, form R runs of equal voxel: run r has ``run_length[r]``
    consecutive points, all in voxel ``run_voxel[r]`` (so ``np.repeat(run_voxel, run_length)`` is
    each point's voxel).

    Written for speed: per-point work is done on contiguous 1-D float32 columns (numpy's reductions
    and ufuncs over the (N, 3) layout's strided columns, and (N, 3) float64 temporaries, were
    measured several times slower here), and the sort runs on the runs, not the points.
    """
    inv = np.float32(1.0) / np.float32(leaf)  # PCL multiplies by the float inverse leaf size
    f = np.multiply(cols, inv)
    np.floor(f, out=f)
    lo = f.min(axis=1).astype(np.float64)
    hi = f.max(axis=1).astype(np.float64)
    n = hi - lo + 1.0
    cells = float(n[0] * n[1] * n[2])
    if cells < 2.0 ** 24 and max(-lo.min(), hi.max()) < 2.0 ** 24:
        # voxel indices, their offsets and the linear index (x fastest) are all exact in float32
        f -= lo.astype(np.float32)[:, None]
        key = np.array([1.0, n[0], n[0] * n[1]], dtype=np.float32) @ f
    else:
        f64 = f.astype(np.float64) - lo[:, None]
        if cells < 2.0 ** 53:  # exact in float64
            key = np.array([1.0, n[0], n[0] * n[1]]) @ f64
        else:  # absurd extents for the leaf: rank the (k, j, i) rows instead
            key = np.unique(f64[::-1].T, axis=0, return_inverse=True)[1].ravel().astype(np.float64)
    change = np.empty(len(key), dtype=bool)
    change[0] = True
    np.not_equal(key[1:], key[:-1], out=change[1:])
    starts = np.flatnonzero(change)
    run_len = np.diff(np.append(starts, len(key)))
    # np.unique(..., return_inverse=True) by hand (it is 2-3x slower at these sizes)
    run_key = key[starts]
    order = np.argsort(run_key)
    sorted_key = run_key[order]
    new_voxel = np.empty(len(order), dtype=np.int64)
    new_voxel[0] = 0
    np.not_equal(sorted_key[1:], sorted_key[:-1], out=new_voxel[1:])
    np.cumsum(new_voxel, out=new_voxel)
    run_voxel = np.empty_like(new_voxel)
    run_voxel[order] = new_voxel  # voxel ids ascending in key = PCL order (x fastest)
    m = int(new_voxel[-1]) + 1
    counts = np.bincount(run_voxel, weights=run_len, minlength=m)
    cent = np.empty((m, 3))
    if 4 * len(starts) > cols.shape[1]:
        # short runs (noisy or unordered points): summing per point is faster than per run
        point_voxel = np.repeat(run_voxel, run_len)
        for a in range(3):
            cent[:, a] = np.bincount(point_voxel, weights=cols[a], minlength=m)
    else:
        for a in range(3):
            # runs are short (one image row inside one voxel): float32 run sums lose nothing that
            # PCL's float32 accumulation keeps; the per-voxel totals are accumulated in float64
            run_sum = np.add.reduceat(cols[a], starts)
            cent[:, a] = np.bincount(run_voxel, weights=run_sum, minlength=m)
    cent /= counts[:, None]
    return cent.astype(np.float32), counts.astype(np.int64), run_voxel, run_len


def voxel_downsample(points: np.ndarray, leaf: float) -> np.ndarray:
    """PCL VoxelGrid: the centroid (float32) of the points in each occupied voxel of size ``leaf``,
    voxels anchored at the origin, in PCL's order. Non-finite points are ignored (as PCL does)."""
    if not leaf > 0:
        raise ValueError(f"voxel leaf size must be > 0, got {leaf}")
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    if len(pts) == 0:
        return np.zeros((0, 3), dtype=np.float32)
    return _voxelize(pts, leaf)[0]


# ---- euclidean clusters -------------------------------------------------------------------------
def _components(pairs: np.ndarray, n: int) -> np.ndarray:
    """Connected-component label (the smallest member index) of each of n nodes, edges (E, 2)."""
    lab = np.arange(n)
    i, j = pairs[:, 0], pairs[:, 1]
    while len(i):
        li, lj = lab[i], lab[j]  # roots: lab is fully compressed at this point
        differ = li != lj
        if not differ.any():
            break
        i, j, li, lj = i[differ], j[differ], li[differ], lj[differ]
        np.minimum.at(lab, np.maximum(li, lj), np.minimum(li, lj))  # hook larger root to smaller
        while True:  # pointer jumping until every node points at its root
            nxt = lab[lab]
            if np.array_equal(nxt, lab):
                break
            lab = nxt
    return lab


def _cluster_labels(points: np.ndarray, tolerance: float) -> np.ndarray:
    n = len(points)
    if n < 2:
        return np.zeros(n, dtype=np.int64)
    # an unbalanced, non-compacted tree builds ~2x faster here and answers the query as fast
    tree = cKDTree(points, balanced_tree=False, compact_nodes=False)
    pairs = tree.query_pairs(tolerance * _STRICT, output_type="ndarray")
    return _components(pairs, n)


def _order_clusters(labels: np.ndarray, min_size: int, max_size: int) -> list[np.ndarray]:
    """Index arrays (ascending) of the clusters within [min_size, max_size], largest first, ties by
    their smallest index (PCL leaves tie order unspecified)."""
    # labels are root indices (each cluster's smallest member), so a bincount finds the clusters
    all_sizes = np.bincount(labels, minlength=len(labels))
    roots = np.flatnonzero(all_sizes)
    sizes = all_sizes[roots]
    keep = np.flatnonzero((sizes >= min_size) & (sizes <= max_size))
    if len(keep) == 0:
        return []
    keep = keep[np.lexsort((roots[keep], -sizes[keep]))]
    order = np.argsort(labels, kind="stable")  # grouped by root (ascending), ascending inside
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    return [order[bounds[c]:bounds[c + 1]] for c in keep]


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
    return _order_clusters(_cluster_labels(pts, tolerance), min_size, max_size)


# ---- supporting plane ---------------------------------------------------------------------------
def _axis_vector(name: str) -> np.ndarray:
    v = np.zeros(3)
    v["xyz".index(name[1])] = 1.0 if name[0] == "+" else -1.0
    return v


def fit_ground_plane(points: np.ndarray, down: np.ndarray, max_tilt_deg: float, distance: float,
                     min_fraction: float, iterations: int = 96, seed: int = 0) -> tuple[np.ndarray, float] | None:
    """The supporting (ground) plane among ``points`` (N, 3), camera frame: ``(n, c)`` with unit
    normal ``n`` pointing *down* (n . down > 0) and offset c, so that n . p - c is a point's height
    *below* the plane (points above it have n . p < c), or None when no such plane has the support.

    RANSAC over plane hypotheses whose normal is within ``max_tilt_deg`` of ``down``; a hypothesis'
    support is its inliers within ``distance``. The floor is not always the best-supported
    horizontal plane (a table top seen from close by can hold more pixels), but it is the *lowest*
    one: among the hypotheses with at least a quarter of the best support (and ``min_fraction`` of
    the points) the lowest gives the level, the best-supported hypothesis at that level the plane,
    which is then refitted to its inliers by least squares."""
    n_pts = len(points)
    if n_pts < 20:
        return None
    rng = np.random.default_rng(seed)
    P = np.asarray(points, dtype=np.float64)
    tri = P[rng.integers(0, n_pts, size=(iterations, 3))]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 1e-9
    nrm, tri = nrm[ok] / ln[ok, None], tri[ok]
    nrm *= np.sign(nrm @ down)[:, None]
    ok = nrm @ down >= np.cos(np.radians(max_tilt_deg))
    if not ok.any():
        return None
    nrm, tri = nrm[ok], tri[ok]
    c = (nrm * tri[:, 0]).sum(axis=1)
    support = (np.abs(P @ nrm.T - c) < distance).sum(axis=0)
    good = (support >= 0.25 * support.max()) & (support >= min_fraction * n_pts)
    if not good.any():
        return None
    k = np.flatnonzero(good)[np.argmax(c[good])]  # the lowest well-supported plane
    # That hypothesis may be tilted a little (lowest by its far end); the best-supported one of
    # nearly the same plane is the floor itself.
    same = good & (np.abs(c - c[k]) < 3 * distance) & (nrm @ nrm[k] > np.cos(np.radians(10.0)))
    k = np.flatnonzero(same)[np.argmax(support[same])]
    n, off = nrm[k], c[k]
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
        if n2 @ down < np.cos(np.radians(max_tilt_deg)):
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


def _max_extent_by_id() -> dict[int, float]:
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
      camera (the sensor is noisy farther away). We apply the radius to the points, before the
      voxel grid: a detection with no valid point within it is dropped, and every segment is then
      within range (its centre is a mean of points in the ball). Testing only the chosen cluster
      afterwards would let a far background win eq. 1 over a near object and then drop the
      detection; it would also cluster thousands of far voxels for nothing.
    """

    def __init__(self, cfg) -> None:
        self.cfg = cfg
        self.dropped: list[tuple[Detection, str]] = []  # the last call's dropped detections, with why
        self.ground: tuple[np.ndarray, float] | None = None  # the last call's supporting plane
        self._max_extent = _max_extent_by_id()

    def segment(self, frame: Frame, dets: list[Detection]) -> list[Segment]:
        self.dropped = []
        out = []
        self.ground = self.ground_plane(frame) if dets else None
        for det in dets:
            seg = self.segment_one(frame, det, self.ground)
            if isinstance(seg, str):
                self.dropped.append((det, seg))
            else:
                out.append(seg)
        return out

    def ground_plane(self, frame: Frame) -> tuple[np.ndarray, float] | None:
        """The frame's supporting plane (camera frame, see ``fit_ground_plane``) or None.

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
        depth = frame.depth
        h, w = depth.shape[:2]
        step = max(1, int(np.sqrt(h * w / 2500.0)))  # ~2,500 samples whatever the resolution
        vv, uu = np.mgrid[step // 2:h:step, step // 2:w:step]
        z = depth[vv, uu].astype(np.float64)
        ok = np.isfinite(z) & (z > 0) & (z <= cfg.max_range)
        if ok.sum() < 20:
            return None
        intr = frame.intrinsics
        z, uu, vv = z[ok], uu[ok], vv[ok]
        pts = np.stack([(uu - intr.cx) / intr.fx * z, (vv - intr.cy) / intr.fy * z, z], axis=1)
        return fit_ground_plane(pts, down, cfg.ground_max_tilt, cfg.ground_distance, cfg.ground_min_fraction,
                                seed=int(frame.index) & 0xFFFF)

    def segment_one(self, frame: Frame, det: Detection,
                    ground: tuple[np.ndarray, float] | None = None) -> Segment | str:
        """The segment of one detection, or a string saying why there is none. ``ground`` (from
        ``ground_plane``): points within ``ground_distance`` of that plane, or below it, are
        removed before clustering."""
        cfg = self.cfg
        box = np.asarray(det.box, dtype=float)
        if not np.isfinite(box).all() or box[2] <= box[0] or box[3] <= box[1]:
            return "empty or invalid box"
        r = cfg.max_range
        with np.errstate(invalid="ignore"):  # an inf depth gives nan, filtered below
            pts, _ = backproject(frame.depth, frame.intrinsics, box, max_range=r)  # z <= r first
        if len(pts) == 0:
            return f"no valid depth within max_range ({r} m) in the box"
        # (3, N) copy: numpy's reductions over (N, 3) columns are several times slower than this
        cols = np.ascontiguousarray(pts.T)
        with np.errstate(invalid="ignore"):
            keep = (cols * cols).sum(axis=0) <= r * r  # the radius; False for nan (bad depth values)
        if not keep.all():
            cols = np.compress(keep, cols, axis=1)
            if cols.shape[1] == 0:
                return f"no valid depth within max_range ({r} m) in the box"
            pts = cols.T
        if ground is not None:
            n, off = ground
            above = n @ cols < off - self.cfg.ground_distance
            if not above.all():
                if not above.any():
                    return "only supporting-plane points in the box"
                cols = np.compress(above, cols, axis=1)
                pts = cols.T
        center3d = self._box_center(frame, box)
        seg = self._pick(det, cols, center3d)
        if isinstance(seg, str) or not cfg.support_split:
            return seg
        # Not in the paper: a laptop, cup or book on a table, or a chair behind one, links to the
        # table top at 0.1 m tolerance, and that surface then wins eq. 1 in the object's box. A
        # detector's box is tight around its object, so a chosen surface that carries on past the
        # box on (nearly) every side is the object's support or background, not the object: its
        # dominant horizontal plane (normal = the floor's, else the camera's down) and what lies
        # below it are removed and the box is clustered again (kept as is when nothing is left).
        if self._continues_outside(frame, box, seg.points) < 3:
            return seg
        n = ground[0] if ground is not None else np.array([0.0, 1.0, 0.0])
        h = np.asarray(seg.points, dtype=np.float64) @ n
        bins = np.floor(h / 0.02).astype(np.int64)
        vals, cnt = np.unique(bins, return_counts=True)
        top = int(np.argmax(cnt))
        near = np.abs(bins - vals[top]) <= 1
        if near.sum() < cfg.support_min_fraction * len(h):
            return seg  # not a mostly horizontal surface (a wall, a cupboard front): keep it
        level = float(np.median(h[near]))
        above = n @ cols < level - cfg.ground_distance
        if not above.any():
            return seg
        again = self._pick(det, np.compress(above, cols, axis=1), center3d, n_box=cols.shape[1])
        return seg if isinstance(again, str) else again

    def _continues_outside(self, frame: Frame, box: np.ndarray, cluster: np.ndarray) -> int:
        """Sides of the box (0-4) past which the cluster's surface continues: in a 4 px strip just
        outside the side, at least 30 % of the valid pixels lie within two voxels of the cluster.
        A side at the image border counts as continuing (nothing says it ends there)."""
        h, w = frame.depth.shape[:2]
        x0, y0, x1, y1 = box
        m = 4.0
        strips = [(x0 - m, y0, x0, y1), (x1, y0, x1 + m, y1), (x0, y0 - m, x1, y0), (x0, y1, x1, y1 + m)]
        tree = None
        sides = 0
        for sx0, sy0, sx1, sy1 in strips:
            sx0, sy0, sx1, sy1 = max(sx0, 0.0), max(sy0, 0.0), min(sx1, float(w)), min(sy1, float(h))
            if sx1 - sx0 < 1.0 or sy1 - sy0 < 1.0:
                sides += 1  # at the image border
                continue
            with np.errstate(invalid="ignore"):
                pts, _ = backproject(frame.depth, frame.intrinsics, np.array([sx0, sy0, sx1, sy1]),
                                     max_range=self.cfg.max_range)
            pts = pts[np.isfinite(pts).all(axis=1)]
            if len(pts) == 0:
                continue
            if tree is None:
                tree = cKDTree(np.asarray(cluster, dtype=np.float64))
            d, _ = tree.query(pts[:: max(1, len(pts) // 200)], k=1, distance_upper_bound=2 * self.cfg.voxel_size)
            if np.isfinite(d).mean() >= 0.3:
                sides += 1
        return sides

    def _pick(self, det: Detection, cols: np.ndarray, center3d: np.ndarray,
              n_box: int | None = None) -> Segment | str:
        """Cluster the box's points ``cols`` (3, N) and return the segment of the eq. 1 winner.
        ``n_box`` is q_P, the box's point count (default N)."""
        cfg = self.cfg
        pts = cols.T
        cent, counts, run_voxel, run_len = _voxelize_cols(cols, cfg.voxel_size)
        clusters = _order_clusters(_cluster_labels(cent, cfg.cluster_tolerance),
                                   cfg.min_cluster_size, cfg.max_cluster_size)
        if not clusters:
            return "no cluster within the size limits"
        h_max = float(np.linalg.norm(cols.max(axis=1) - cols.min(axis=1)))
        k = len(clusters)
        cluster_of = np.full(len(cent), k, dtype=np.int64)  # k = in no kept cluster
        for i, c in enumerate(clusters):
            cluster_of[c] = i
        sizes = np.bincount(cluster_of, minlength=k + 1)[:k].astype(np.float64)
        centres = np.stack([np.bincount(cluster_of, weights=cent[:, a], minlength=k + 1)[:k] / sizes
                            for a in range(3)], axis=1)
        q_l = np.bincount(cluster_of, weights=counts, minlength=k + 1)[:k]
        if h_max > 0:
            closeness = 1.0 - np.minimum(1.0, np.linalg.norm(centres - center3d, axis=1) / h_max)
        else:
            closeness = np.ones(k)
        w = cfg.score_weight
        scores = w * q_l / float(n_box or len(pts)) + (1.0 - w) * closeness
        limit = self._max_extent.get(int(det.class_id)) if cfg.size_prior else None
        if limit is not None and k > 1:
            # Not in the paper: a cluster far longer than the class can be (a table top in the box
            # of a chair behind it) is passed over when another cluster is plausible; if none is,
            # eq. 1 decides alone (better a poor segment than none).
            fits = np.array([oriented_extent(cent[c]) <= cfg.size_prior_scale * limit for c in clusters])
            if fits.any() and not fits.all():
                scores = np.where(fits, scores, scores - 2.0)  # below every plausible cluster
        best = int(np.argmax(scores))
        centre = centres[best]
        in_best = np.repeat(cluster_of[run_voxel] == best, run_len)
        raw = np.compress(in_best, cols, axis=1)  # C-contiguous, unlike cols[:, in_best]
        return Segment(detection=det, center=centre, box_min=raw.min(axis=1).astype(np.float64),
                       box_max=raw.max(axis=1).astype(np.float64), points=cent[clusters[best]],
                       clusters=[cent[c] for c in clusters], scores=[float(x) for x in scores], chosen=best)

    def _box_center(self, frame: Frame, box: np.ndarray) -> np.ndarray:
        """Mean of the box cloud's points (valid, within max_range) in the window of
        ``center_window`` x the box size (at least 2 x 2 px) around the 2D box centre; the window
        doubles until it holds some (the box does, so this ends at the box at the latest)."""
        cu, cv = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0
        hu = max(1.0, self.cfg.center_window * (box[2] - box[0]) / 2.0)
        hv = max(1.0, self.cfg.center_window * (box[3] - box[1]) / 2.0)
        r = self.cfg.max_range
        while True:
            window = np.array([max(box[0], cu - hu), max(box[1], cv - hv), min(box[2], cu + hu),
                               min(box[3], cv + hv)])
            with np.errstate(invalid="ignore"):
                pts, _ = backproject(frame.depth, frame.intrinsics, window, max_range=r)
                pts = pts[(pts * pts).sum(axis=1) <= r * r]  # the same points as the box's cloud
            if len(pts):
                return pts.astype(np.float64).sum(axis=0) / len(pts)
            if hu >= box[2] - box[0] and hv >= box[3] - box[1]:
                raise AssertionError("unreachable: the box has finite valid depth")
            hu, hv = hu * 2.0, hv * 2.0


def segment(frame: Frame, dets: list[Detection], cfg) -> list[Segment]:
    """One-shot form of ``Segmenter(cfg).segment(frame, dets)``."""
    return Segmenter(cfg).segment(frame, dets)


__all__ = ["voxel_downsample", "euclidean_clusters", "fit_ground_plane", "Segmenter", "segment"]
