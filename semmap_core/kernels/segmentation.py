"""The segmentation's compiled loops: a box's cloud (``box_cloud``), the centre window's mean
(``window_mean``), the floor fit's RANSAC scoring (``plane_counts``, ``ground_hypothesis``), the cluster table
(``cluster_table``), one box's clusters and eq. 1 scores (``score_clusters``), a box's cloud, drop tests, 3D
centre and clustering in one call (``segment_box``, ``box_center``), a cluster's bounds (``cluster_bounds``),
shared voxels (``common_count``) and projected bounds for the one-cluster check (``projected_bounds``).
Records at the boundary: ``Pinhole`` and ``BoxParams`` in, ``BoxSegmentation`` / ``ScoredClusters`` out.
"""
from __future__ import annotations

from typing import NamedTuple

import numba as nb
import numpy as np

from .common import _JIT, components, nearest_within, pcl_voxel_keys, voxels_of_keys


class Pinhole(NamedTuple):
    """Camera intrinsics as the kernels take them (pixels)."""

    fx: float
    fy: float
    cx: float
    cy: float


class BoxParams(NamedTuple):
    """``segment_box``'s settings (``segmentation.core.box_params`` builds them from the config)."""

    cloud_range: float  # m: points are taken up to this range (max_range + range_margin)
    far_fraction: float  # the box is beyond the range when more than this share of its depth is
    center_window: float  # window around the 2D centre, share of the box, for the 3D centre
    max_range: float  # m
    leaf: float  # m, voxel size
    tolerance: float  # m, cluster tolerance
    min_size: int  # points
    max_size: int  # points
    weight: float  # w of eq. 1
    penalty: float  # continuation penalty


class ScoredClusters(NamedTuple):
    """One box's clusters and eq. 1 scores (``score_clusters``; ``cluster_table``'s layout)."""

    box_cols: np.ndarray  # (3, N) float32: the box's points
    cent: np.ndarray  # (M, 3) float32: their voxel centroids
    point_voxel: np.ndarray  # (N,) each point's voxel
    cluster_of: np.ndarray  # (M,) each voxel's cluster (k = in none kept)
    members: np.ndarray  # voxel indices, cluster c's are members[offsets[c]:offsets[c + 1]]
    offsets: np.ndarray  # (k + 1,)
    centres: np.ndarray  # (k, 3) float64: mean of each cluster's voxel centroids
    scores: np.ndarray  # (k,) eq. 1
    continuation: np.ndarray  # (k,) in [0, 1]: how far each cluster carries on past the box


class BoxSegmentation(NamedTuple):
    """``segment_box``'s result: ``status`` (OK, BEYOND_RANGE, NO_POINTS, CENTRE_BEYOND_RANGE), the
    cloud of the outer box (``cols`` (3, N), ``inside``: in the box itself), the box's 3D centre and
    its ``ScoredClusters`` (a placeholder unless OK)."""

    status: int
    cols: np.ndarray
    inside: np.ndarray
    center3d: np.ndarray
    scored: ScoredClusters


OK, BEYOND_RANGE, NO_POINTS, CENTRE_BEYOND_RANGE = 0, 1, 2, 3


@nb.njit(**_JIT)
def _camera_xy(u, v, z, fx, fy, cx, cy):
    # pixel (u, v) at float32 depth z: x, y in float64, stored as float32 (as the array code did)
    return np.float32((u - cx) / fx * np.float64(z)), np.float32((v - cy) / fy * np.float64(z))


@nb.njit(**_JIT)
def box_cloud(depth, fx, fy, cx, cy, outer, stride, max_range, box, ground, ground_off):
    """The points of one detection's outer box (its box plus the context ring).

    ``outer`` and ``box`` are whole-pixel bounds (x0, y0, x1, y1), clipped to the image; pixels
    are taken every ``stride`` from the outer box's corner. A pixel is kept when 0 < z <= max_range,
    its point lies within the ``max_range`` ball (float32 squared norm, as before) and, when
    ``ground`` is not all zero, above the plane: ground . p < ground_off.
    Returns ``(cols (3, N) float32, inside (N,) bool, n_far, n_valid)``: ``inside`` marks the
    points of the box itself; n_far / n_valid count the box's pixels (grid from the box's own
    corner) with z > max_range and z > 0, for the "object beyond the range" test.
    """
    x0, y0, x1, y1 = outer[0], outer[1], outer[2], outer[3]
    bx0, by0, bx1, by1 = box[0], box[1], box[2], box[3]
    nu = max(0, (x1 - x0 + stride - 1) // stride)
    nv = max(0, (y1 - y0 + stride - 1) // stride)
    cols = np.empty((3, nu * nv), dtype=np.float32)
    inside = np.empty(nu * nv, dtype=np.bool_)
    # float32 limits: the array code compared float32 values with Python floats, which NumPy 2
    # casts to float32
    r = np.float32(max_range)
    r2 = np.float32(max_range * max_range)
    use_ground = ground[0] != 0.0 or ground[1] != 0.0 or ground[2] != 0.0
    n = 0
    for v in range(y0, y1, stride):
        for u in range(x0, x1, stride):
            z = depth[v, u]
            if not (z > 0.0 and z <= r):
                continue
            x, y = _camera_xy(u, v, z, fx, fy, cx, cy)
            if not x * x + y * y + z * z <= r2:  # float32 sum; False for nan
                continue
            if use_ground and not (ground[0] * x + ground[1] * y + ground[2] * z < ground_off):
                continue
            cols[0, n] = x
            cols[1, n] = y
            cols[2, n] = z
            inside[n] = bx0 <= u < bx1 and by0 <= v < by1
            n += 1
    n_far = 0
    n_valid = 0
    for v in range(by0, by1, stride):
        for u in range(bx0, bx1, stride):
            z = depth[v, u]
            if z > 0.0:
                n_valid += 1
                if z > r:
                    n_far += 1
    return np.ascontiguousarray(cols[:, :n]), inside[:n].copy(), n_far, n_valid


@nb.njit(**_JIT)
def window_mean(depth, fx, fy, cx, cy, window, max_range):
    """Mean (float64) of the points of the valid pixels (z > 0, finite point) in the whole-pixel
    ``window`` (x0, y0, x1, y1) that lie within the ``max_range`` ball. Returns ``(status, mean)``:
    status 0 = ok, 1 = no valid pixel in the window, 2 = the median squared range of the valid
    pixels is beyond max_range (the object there is too far)."""
    x0, y0, x1, y1 = window[0], window[1], window[2], window[3]
    m = max(0, x1 - x0) * max(0, y1 - y0)
    d2 = np.empty(m, dtype=np.float32)
    pts = np.empty((m, 3), dtype=np.float32)
    n = 0
    for v in range(y0, y1):
        for u in range(x0, x1):
            z = depth[v, u]
            if not z > 0.0:
                continue
            x, y = _camera_xy(u, v, z, fx, fy, cx, cy)
            s = x * x + y * y + z * z
            if not np.isfinite(s):
                continue
            pts[n, 0] = x
            pts[n, 1] = y
            pts[n, 2] = z
            d2[n] = s
            n += 1
    mean = np.zeros(3)
    if n == 0:
        return 1, mean
    r2 = np.float32(max_range * max_range)  # float32, as the array code compared
    if np.median(d2[:n]) > r2:
        return 2, mean
    k = 0
    for i in range(n):
        if d2[i] <= r2:
            for a in range(3):
                mean[a] += pts[i, a]
            k += 1
    for a in range(3):
        mean[a] /= k
    return 0, mean


@nb.njit(**_JIT)
def plane_counts(points, normals, offsets, distance):
    """For each plane hypothesis (unit ``normals`` (H, 3), ``offsets`` (H,)) over float64 (N, 3)
    ``points``: how many lie more than ``distance`` on the normal's side (n . p - c > distance)
    and how many within it (|n . p - c| < distance). The RANSAC scoring of the floor fit
    without the (N, H) distance matrix."""
    h = normals.shape[0]
    below = np.zeros(h, dtype=np.int64)
    support = np.zeros(h, dtype=np.int64)
    for k in range(h):
        nx, ny, nz, c = normals[k, 0], normals[k, 1], normals[k, 2], offsets[k]
        b = 0
        s = 0
        for i in range(points.shape[0]):
            d = points[i, 0] * nx + points[i, 1] * ny + points[i, 2] * nz - c
            if d > distance:
                b += 1
            if abs(d) < distance:
                s += 1
        below[k] = b
        support[k] = s
    return below, support


@nb.njit(**_JIT)
def ground_hypothesis(points, idx, down, cos_tilt, distance, min_fraction):
    """``segmentation.fit_ground_plane``'s RANSAC before the refit: the planes through the point
    triples ``idx`` (H, 3) of float64 ``points`` (N, 3), normals turned to ``down`` and kept within
    the tilt (n . down >= ``cos_tilt``), scored by ``plane_counts``; among those with a quarter of the
    best support and ``min_fraction`` of the points, the one with the fewest points below (then the
    most support), then the best-supported one of nearly the same plane (offset within 3 x
    ``distance``, normal within 10 degrees). Returns ``(found, normal, offset)``."""
    h = idx.shape[0]
    nrm = np.empty((h, 3))
    off = np.empty(h)
    m = 0
    for k in range(h):
        p0, p1, p2 = points[idx[k, 0]], points[idx[k, 1]], points[idx[k, 2]]
        a0, a1, a2 = p1[0] - p0[0], p1[1] - p0[1], p1[2] - p0[2]
        b0, b1, b2 = p2[0] - p0[0], p2[1] - p0[1], p2[2] - p0[2]
        c0, c1, c2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
        ln = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
        if not ln > 1e-9:
            continue
        c0, c1, c2 = c0 / ln, c1 / ln, c2 / ln
        sg = np.sign(c0 * down[0] + c1 * down[1] + c2 * down[2])
        c0, c1, c2 = c0 * sg, c1 * sg, c2 * sg
        if not c0 * down[0] + c1 * down[1] + c2 * down[2] >= cos_tilt:
            continue
        nrm[m, 0], nrm[m, 1], nrm[m, 2] = c0, c1, c2
        off[m] = c0 * p0[0] + c1 * p0[1] + c2 * p0[2]
        m += 1
    if m == 0:
        return False, np.zeros(3), 0.0
    nrm, off = nrm[:m].copy(), off[:m].copy()
    below, support = plane_counts(points, nrm, off, distance)
    # The supporting plane has (next to) nothing under it: fewest points below, then best support
    # ("lowest at the camera" picked planes tilted down towards the camera through the far floor
    # and the foot of a wall, with the far floor under them).
    top = support.max()
    good = np.empty(m, dtype=np.bool_)
    k = -1
    for j in range(m):
        good[j] = support[j] >= 0.25 * top and support[j] >= min_fraction * points.shape[0]
        if good[j] and (k < 0 or below[j] < below[k] or (below[j] == below[k] and support[j] > support[k])):
            k = j
    if k < 0:
        return False, np.zeros(3), 0.0
    # That hypothesis may lie a little above the floor or be tilted (noisy floor points then fall
    # under it less often); the best-supported one of nearly the same plane is the floor itself.
    cos10 = np.cos(np.radians(10.0))
    best = -1
    for j in range(m):
        if (good[j] and abs(off[j] - off[k]) < 3 * distance
                and nrm[j, 0] * nrm[k, 0] + nrm[j, 1] * nrm[k, 1] + nrm[j, 2] * nrm[k, 2] > cos10
                and (best < 0 or support[j] > support[best])):
            best = j
    return True, nrm[best].copy(), off[best]


@nb.njit(**_JIT)
def cluster_table(labels, points, weights, min_size, max_size):
    """The clusters of component ``labels`` (each the smallest index of its component) with
    min_size <= size <= max_size, largest first, ties by smallest index (PCL leaves tie order
    unspecified). Returns ``(cluster_of (N,) (k = in no kept cluster), members, offsets (k + 1),
    sizes (k,), centres (k, 3) mean of the points, weight (k,) sum of the weights)``: cluster c's
    point indices, ascending, are members[offsets[c]:offsets[c + 1]]."""
    n = len(labels)
    size = np.zeros(n, dtype=np.int64)
    for i in range(n):
        size[labels[i]] += 1
    k = 0
    for r in range(n):
        if size[r] > 0 and min_size <= size[r] <= max_size:
            k += 1
    roots = np.empty(k, dtype=np.int64)
    rank_key = np.empty(k, dtype=np.int64)
    c = 0
    for r in range(n):
        if size[r] > 0 and min_size <= size[r] <= max_size:
            roots[c] = r
            rank_key[c] = (n - size[r]) * n + r  # larger first, then smaller root
            c += 1
    roots = roots[np.argsort(rank_key)]
    rank = np.full(n, k, dtype=np.int64)
    sizes = np.empty(k, dtype=np.int64)
    for c in range(k):
        rank[roots[c]] = c
        sizes[c] = size[roots[c]]
    offsets = np.zeros(k + 1, dtype=np.int64)
    for c in range(k):
        offsets[c + 1] = offsets[c] + sizes[c]
    cluster_of = np.empty(n, dtype=np.int64)
    members = np.empty(offsets[k], dtype=np.int64)
    fill = offsets[:k].copy()
    centres = np.zeros((k, 3))
    weight = np.zeros(k)
    for i in range(n):
        c = rank[labels[i]]
        cluster_of[i] = c
        if c < k:
            members[fill[c]] = i
            fill[c] += 1
            for a in range(3):
                centres[c, a] += points[i, a]
            weight[c] += weights[i]
    for c in range(k):
        for a in range(3):
            centres[c, a] /= sizes[c]
    return cluster_of, members, offsets, sizes, centres, weight


@nb.njit(**_JIT)
def common_count(a, b):
    """How many values two ascending unique int arrays share: len(np.intersect1d(a, b))."""
    i = j = n = 0
    while i < len(a) and j < len(b):
        if a[i] < b[j]:
            i += 1
        elif a[i] > b[j]:
            j += 1
        else:
            n += 1
            i += 1
            j += 1
    return n


@nb.njit(**_JIT)
def score_clusters(cols, inside, leaf, tolerance, min_size, max_size, center3d, weight, penalty, n_box):
    """Segmentation of one box (see ``segmentation.core`` for the reading of eq. 1):
    voxel grid of the box's points (``cols`` (3, N) where ``inside``), clusters of its voxels,
    each cluster's eq. 1 score w * q_L / n_box + (1 - w) * closeness - penalty * continuation,
    with continuation from the ring's points (the others): their voxels count for the cluster
    of the nearest box voxel within the tolerance.
    Needs at least one box point. Returns a ``ScoredClusters``."""
    n = cols.shape[1]
    n_in = 0
    for i in range(n):
        if inside[i]:
            n_in += 1
    box_cols = np.empty((3, n_in), dtype=np.float32)
    ring_cols = np.empty((3, n - n_in), dtype=np.float32)
    b = 0
    r = 0
    for i in range(n):
        if inside[i]:
            for a in range(3):
                box_cols[a, b] = cols[a, i]
            b += 1
        else:
            for a in range(3):
                ring_cols[a, r] = cols[a, i]
            r += 1
    keys = pcl_voxel_keys(box_cols, leaf)
    if len(keys) < n_in:
        raise ValueError("box points span too many voxels")
    cent, counts, point_voxel = voxels_of_keys(keys, box_cols)
    cent64 = cent.astype(np.float64)
    labels = components(cent64, tolerance)
    cluster_of, members, offsets, sizes, centres, q_l = cluster_table(
        labels, cent64, counts.astype(np.float64), min_size, max_size)
    k = len(sizes)
    continuation = np.zeros(k)
    if k > 0 and n_in < n:
        ring_cent, ring_counts, _ = voxels_of_keys(pcl_voxel_keys(ring_cols, leaf), ring_cols)
        near = nearest_within(cent64, ring_cent.astype(np.float64), tolerance)
        q_ring = np.zeros(k)
        for j in range(len(near)):
            if near[j] >= 0 and cluster_of[near[j]] < k:
                q_ring[cluster_of[near[j]]] += ring_counts[j]
        ring_share = 1.0 - n_in / n
        for c in range(k):
            continuation[c] = min(1.0, q_ring[c] / (q_l[c] + q_ring[c]) / ring_share)
    ext = np.float32(0.0)
    for a in range(3):
        e = box_cols[a].max() - box_cols[a].min()  # float32, as before
        ext += e * e
    h_max = np.sqrt(np.float64(ext))
    scores = np.empty(k)
    for c in range(k):
        if h_max > 0:
            d = 0.0
            for a in range(3):
                d += (centres[c, a] - center3d[a]) ** 2
            closeness = 1.0 - min(1.0, np.sqrt(d) / h_max)
        else:
            closeness = 1.0
        scores[c] = weight * q_l[c] / n_box + (1.0 - weight) * closeness - penalty * continuation[c]
    return ScoredClusters(box_cols, cent, point_voxel, cluster_of, members, offsets, centres, scores, continuation)


@nb.njit(**_JIT)
def _pixel_bounds(x0, y0, x1, y1, w, h):
    # geometry.pixel_bounds: whole-pixel bounds rounded outwards and clipped, none when not finite
    out = np.zeros(4, dtype=np.int64)
    if not (np.isfinite(x0) and np.isfinite(y0) and np.isfinite(x1) and np.isfinite(y1)):
        return out
    out[0] = np.int64(min(max(np.floor(x0), 0.0), float(w)))  # clipped as floats: no int overflow
    out[1] = np.int64(min(max(np.floor(y0), 0.0), float(h)))
    out[2] = np.int64(min(max(np.ceil(x1), 0.0), float(w)))
    out[3] = np.int64(min(max(np.ceil(y1), 0.0), float(h)))
    return out


@nb.njit(**_JIT)
def box_center(depth, fx, fy, cx, cy, box, center_window, max_range):
    """The box's 3D centre (``segmentation.core``'s reading of eq. 1): the mean point of a window of
    ``center_window`` x the box around the float ``box``'s 2D centre (at least 1 px each side, clipped to the box), doubled until it
    holds valid depth. Returns ``(ok, mean)``; not ok when the median range there is beyond
    ``max_range`` or the whole box has no valid depth."""
    h, w = depth.shape[0], depth.shape[1]
    cu, cv = (box[0] + box[2]) / 2.0, (box[1] + box[3]) / 2.0
    hu = max(1.0, center_window * (box[2] - box[0]) / 2.0)
    hv = max(1.0, center_window * (box[3] - box[1]) / 2.0)
    while True:
        win = _pixel_bounds(max(box[0], cu - hu), max(box[1], cv - hv), min(box[2], cu + hu),
                            min(box[3], cv + hv), w, h)
        status, mean = window_mean(depth, fx, fy, cx, cy, win, max_range)
        if status == 0:
            return True, mean
        if status == 2:
            return False, mean
        if hu >= box[2] - box[0] and hv >= box[3] - box[1]:
            return False, mean
        hu, hv = hu * 2.0, hv * 2.0


@nb.njit(**_JIT)
def segment_box(depth, cam, box, outer, stride, ground, ground_off, p):
    """One detection's compiled segmentation (float xyxy ``box`` and its grown ``outer`` box;
    ``cam`` a ``Pinhole``, ``p`` a ``BoxParams``; the floor plane ``ground`` . x < ``ground_off``
    kept, ``ground`` all zero: no floor): its cloud (``box_cloud`` up to ``p.cloud_range``), the
    "beyond the range" and "no points" tests, the box's 3D centre (``box_center``) and its clusters
    and eq. 1 scores (``score_clusters``), in one call: the Python between these steps cost ~0.1 ms
    a box. (Running a frame's boxes on two threads, largest first, with the arguments prepared on
    the calling thread, was slower in the stage: 6.2 -> 6.7 ms a frame median on office seed 11,
    though the calls alone went 2.46 -> 1.92 ms.) Returns a ``BoxSegmentation``."""
    fx, fy, cx, cy = cam.fx, cam.fy, cam.cx, cam.cy
    h, w = depth.shape[0], depth.shape[1]
    opx = _pixel_bounds(outer[0], outer[1], outer[2], outer[3], w, h)
    bpx = _pixel_bounds(box[0], box[1], box[2], box[3], w, h)
    cols, inside, n_far, n_valid = box_cloud(depth, fx, fy, cx, cy, opx, stride, p.cloud_range, bpx, ground,
                                             ground_off)
    n_in = np.count_nonzero(inside)
    status = OK
    if n_far > p.far_fraction * n_valid:
        status = BEYOND_RANGE
    elif n_in == 0:
        status = NO_POINTS
    ok, center3d = box_center(depth, fx, fy, cx, cy, box, p.center_window, p.max_range) if status == OK \
        else (False, np.zeros(3))
    if status == OK and not ok:
        status = CENTRE_BEYOND_RANGE
    # One call site (a second one doubled the compile time): a dropped box clusters a one-point
    # placeholder of the same types.
    c, ins, lo_size, hi_size, q_p = cols, inside, p.min_size, p.max_size, float(n_in)
    if status != OK:
        c, ins, lo_size, hi_size, q_p = np.zeros((3, 1), dtype=np.float32), np.ones(1, dtype=np.bool_), 1, 1, 1.0
    scored = score_clusters(c, ins, p.leaf, p.tolerance, lo_size, hi_size, center3d, p.weight, p.penalty, q_p)
    return BoxSegmentation(status, cols, inside, center3d, scored)


@nb.njit(**_JIT)
def cluster_bounds(box_cols, point_voxel, cluster_of, c):
    """Bounds (float64 lo, hi) of the box points whose voxel is in cluster ``c``."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for i in range(box_cols.shape[1]):
        if cluster_of[point_voxel[i]] == c:
            for a in range(3):
                v = np.float64(box_cols[a, i])
                lo[a] = min(lo[a], v)
                hi[a] = max(hi[a], v)
    return lo, hi


@nb.njit(**_JIT)
def projected_bounds(points, fx, fy, cx, cy):
    """xyxy image bounds of the camera-frame (M, 3) points in front of the camera (z > 1e-6),
    projected in float64; all zero when there are none. Returns ``(bounds (4,), count)``."""
    out = np.array([np.inf, np.inf, -np.inf, -np.inf])
    n = 0
    for i in range(points.shape[0]):
        z = np.float64(points[i, 2])
        if not z > 1e-6:
            continue
        u = np.float64(points[i, 0]) / z * fx + cx
        v = np.float64(points[i, 1]) / z * fy + cy
        out[0] = min(out[0], u)
        out[1] = min(out[1], v)
        out[2] = max(out[2], u)
        out[3] = max(out[3], v)
        n += 1
    if n == 0:
        out[:] = 0.0
    return out, n
