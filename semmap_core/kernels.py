"""Compiled inner loops (numba, nopython, cached on disk next to this file): the segmentation's
per-point and per-voxel work, the floor and wall fits' RANSAC scoring, the object evidence's count merge and
the object map's small per-object steps (bounds, window medians, the empty-place counts),
the motion detector's warp, SORT's per-track filter steps.

Why compiled: a detection's box holds ~10^4 depth points and a few hundred to a few thousand
voxels. The numpy formulation needs some 60 array calls a box, and at these sizes their call
overhead, not the arithmetic, was most of the stage's time (~1 ms a detection; the mapping-core
issue's budget is 5 ms a frame for tracking, segmentation and map together). One pass in compiled
code does the same work in tens of microseconds.

Each kernel states the arithmetic it keeps bit-for-bit (float32 where PCL and the numpy code
used float32), so results are the same as the array code they replace: voxel indices are
floor(p * float32(1 / leaf)) in float32 as PCL computes them; distances are compared squared in
float64 with a strict ``<``.
The first call of each kernel compiles it (a second to 20 s each) unless numba's cache holds it.
"""
from __future__ import annotations

import heapq

import numba as nb
import numpy as np

_JIT = dict(cache=True, nogil=True, error_model="numpy")  # x / 0 gives inf or nan, as in numpy


@nb.njit(**_JIT)
def _camera_xy(u, v, z, fx, fy, cx, cy):
    # pixel (u, v) at float32 depth z: x, y in float64, stored as float32 (as the array code did)
    return np.float32((u - cx) / fx * np.float64(z)), np.float32((v - cy) / fy * np.float64(z))


@nb.njit(**_JIT)
def box_cloud(depth, fx, fy, cx, cy, outer, stride, max_range, box, ground, ground_off, walls, wall_dist):
    """The points of one detection's outer box (its box plus the context ring).

    ``outer`` and ``box`` are whole-pixel bounds (x0, y0, x1, y1), clipped to the image; pixels
    are taken every ``stride`` from the outer box's corner. A pixel is kept when 0 < z <= max_range,
    its point lies within the ``max_range`` ball (float32 squared norm, as before) and, when
    ``ground`` is not all zero, above the plane: ground . p < ground_off, and outside the slab
    |n . p - c| < wall_dist of each wall, a row (n, c) of ``walls`` (K, 4).
    Returns ``(cols (3, N) float32, inside (N,) bool, n_far, n_valid, n_wall)``: ``inside`` marks
    the points of the box itself; n_far / n_valid count the box's pixels (grid from the box's own
    corner) with z > max_range and z > 0, for the "object beyond the range" test; n_wall counts
    the points of the box itself removed as a wall's.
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
    n_wall = 0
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
            on_wall = False
            for k in range(walls.shape[0]):
                if abs(walls[k, 0] * x + walls[k, 1] * y + walls[k, 2] * z - walls[k, 3]) < wall_dist:
                    on_wall = True
                    break
            if on_wall:
                if bx0 <= u < bx1 and by0 <= v < by1:
                    n_wall += 1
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
    return np.ascontiguousarray(cols[:, :n]), inside[:n].copy(), n_far, n_valid, n_wall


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
    and how many within it (|n . p - c| < distance). The RANSAC scoring of the floor and wall
    fits without the (N, H) distance matrix."""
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
def pcl_voxel_keys(cols, leaf):
    """Each point's linear voxel index (x fastest, offset to the smallest) for finite (3, N) float32
    points, with PCL's voxel (i, j, k) = floor(p * (1 / leaf)) computed in float32; or an empty
    array when the grid's cell count would not be exact in float64 (absurd extents for the leaf)."""
    inv = np.float32(1.0) / np.float32(leaf)
    n = cols.shape[1]
    f = np.empty((3, n))
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for a in range(3):
        la, ha = np.inf, -np.inf
        for i in range(n):
            v = np.floor(cols[a, i] * inv)  # float32, as PCL
            f[a, i] = v
            if v < la:
                la = v
            if v > ha:
                ha = v
        lo[a], hi[a] = la, ha
    d0 = hi[0] - lo[0] + 1.0
    d1 = hi[1] - lo[1] + 1.0
    if d0 * d1 * (hi[2] - lo[2] + 1.0) >= 2.0 ** 53 or max(-lo.min(), hi.max()) >= 2.0 ** 53:
        return np.empty(0, dtype=np.int64)
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        keys[i] = np.int64((f[0, i] - lo[0]) + d0 * ((f[1, i] - lo[1]) + d1 * (f[2, i] - lo[2])))
    return keys


@nb.njit(**_JIT)
def voxels_of_keys(keys, cols):
    """Voxel grid from each point's voxel key (equal key = same voxel; key order = PCL's output
    order). Returns ``(centroids (M, 3) float32, counts (M,) int64, point_voxel (N,) int64)``.
    Runs of equal key (neighbouring pixels of an image row) are collapsed first, the runs' keys
    go through a hash table, and only the distinct keys are sorted. Centroids are summed in float64."""
    n = len(keys)
    bits = 4
    while (1 << bits) < 2 * n:
        bits += 1
    mask = (1 << bits) - 1
    table = np.full(1 << bits, -1, dtype=np.int64)  # slot -> voxel id (first-seen order)
    distinct = np.empty(n, dtype=np.int64)
    point_voxel = np.empty(n, dtype=np.int64)
    m = 0
    prev = np.int64(0)
    vox = -1
    for i in range(n):
        key = keys[i]
        if i == 0 or key != prev:
            slot = np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits)) & mask
            while table[slot] >= 0 and distinct[table[slot]] != key:
                slot = (slot + 1) & mask
            if table[slot] < 0:
                table[slot] = m
                distinct[m] = key
                m += 1
            vox = table[slot]
            prev = key
        point_voxel[i] = vox
    rank = np.empty(m, dtype=np.int64)
    rank[np.argsort(distinct[:m])] = np.arange(m)  # ascending key = PCL order
    counts = np.zeros(m, dtype=np.int64)
    sums = np.zeros((m, 3))
    for i in range(n):
        v = rank[point_voxel[i]]
        point_voxel[i] = v
        counts[v] += 1
        for a in range(3):
            sums[v, a] += cols[a, i]
    cent = np.empty((m, 3), dtype=np.float32)
    for j in range(m):
        for a in range(3):
            cent[j, a] = sums[j, a] / counts[j]
    return cent, counts, point_voxel


@nb.njit(**_JIT)
def _grid(points, cell):
    """Points binned in cubic cells of edge >= ``cell``, cell (c0, c1, c2) keyed c0 + d * (c1 + d * c2)
    over the points' cell range padded by one cell each side (so a key +- 1 stays in its row).
    Returns ``(order, sorted_keys, lo, edge, d)``: ``order`` sorts the points by key."""
    n = points.shape[0]
    lo = np.empty(3)
    ext = 0.0
    for a in range(3):
        lo[a] = points[:, a].min()
        ext = max(ext, points[:, a].max() - lo[a])
    # at most 2^20 cells an axis: the key stays in int64 and far-apart points still bin correctly;
    # a hair over the tolerance, so that rounding in (p - lo) / edge cannot put two points closer
    # than the tolerance two cells apart
    edge = max(cell, ext / 2.0 ** 20) * (1.0 + 2.0 ** -28)
    d = np.int64(ext / edge) + 3
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        keys[i] = _cell_key(points[i], lo, edge, d)
    order = np.argsort(keys)
    return order, keys[order], lo, edge, d


@nb.njit(**_JIT)
def _cell_key(p, lo, edge, d):
    """The key of p's cell, or -1 when p lies more than one cell off the grid."""
    key = 0
    scale = 1
    for a in range(3):
        c = np.floor((p[a] - lo[a]) / edge) + 1.0
        if not (0.0 <= c <= d - 1.0):
            return -1
        key += np.int64(c) * scale
        scale *= d
    return key


@nb.njit(**_JIT)
def _neighbour_ranges(skeys, qkeys, d):
    """For ascending query cell keys, the ranges [start, end) of ``skeys`` (ascending) holding
    the 9 rows of 3 cells around each query's cell: (Q, 9, 2). Each row's bounds only move
    forward as the query key grows, so one sweep per row replaces 2 binary searches a query."""
    q = len(qkeys)
    n = len(skeys)
    out = np.empty((q, 9, 2), dtype=np.int64)
    for r in range(9):
        off = (r % 3 - 1) * d + (r // 3 - 1) * d * d
        a = 0
        b = 0
        for p in range(q):
            base = qkeys[p] + off
            while a < n and skeys[a] < base - 1:
                a += 1
            if b < a:
                b = a
            while b < n and skeys[b] <= base + 1:
                b += 1
            out[p, r, 0] = a
            out[p, r, 1] = b
    return out


@nb.njit(**_JIT)
def components(points, tolerance):
    """Single-linkage components of float64 (N, 3) points at distance < ``tolerance`` (strict):
    each point's label is the smallest index in its component. A flood fill from each unlabelled
    point in index order (so the seed is its component's smallest index), neighbours searched in
    the 27 cells of a grid of edge >= tolerance; labelled points are skipped before any distance."""
    n = points.shape[0]
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    order, skeys, lo, edge, d = _grid(points, tolerance)
    ranges = _neighbour_ranges(skeys, skeys, d)  # by sorted position
    pos = np.empty(n, dtype=np.int64)
    pos[order] = np.arange(n)
    t2 = tolerance * tolerance
    stack = np.empty(n, dtype=np.int64)
    for seed in range(n):
        if labels[seed] >= 0:
            continue
        labels[seed] = seed
        stack[0] = seed
        top = 1
        while top > 0:
            top -= 1
            i = stack[top]
            px, py, pz = points[i, 0], points[i, 1], points[i, 2]
            pi = pos[i]
            for r in range(9):
                for s in range(ranges[pi, r, 0], ranges[pi, r, 1]):
                    j = order[s]
                    if labels[j] >= 0:
                        continue
                    ex = px - points[j, 0]
                    ey = py - points[j, 1]
                    ez = pz - points[j, 2]
                    if ex * ex + ey * ey + ez * ez < t2:
                        labels[j] = seed
                        stack[top] = j
                        top += 1
    return labels


@nb.njit(**_JIT)
def nearest_within(points, queries, radius):
    """Index of each query's nearest point (float64 (N, 3) points, (Q, 3) queries) at distance
    < ``radius``, or -1 when there is none."""
    q = queries.shape[0]
    out = np.full(q, -1, dtype=np.int64)
    if points.shape[0] == 0 or q == 0:
        return out
    order, skeys, lo, edge, d = _grid(points, radius)
    qkeys = np.empty(q, dtype=np.int64)
    for i in range(q):
        qkeys[i] = _cell_key(queries[i], lo, edge, d)  # -1: no point within one cell
    qorder = np.argsort(qkeys)
    sq = qkeys[qorder]
    first = np.searchsorted(sq, 0)
    ranges = _neighbour_ranges(skeys, sq[first:], d)
    r2 = radius * radius
    for p in range(first, q):
        i = qorder[p]
        best = r2
        for r in range(9):
            for s in range(ranges[p - first, r, 0], ranges[p - first, r, 1]):
                j = order[s]
                ex = queries[i, 0] - points[j, 0]
                ey = queries[i, 1] - points[j, 1]
                ez = queries[i, 2] - points[j, 2]
                e = ex * ex + ey * ey + ez * ez
                if e < best:
                    best = e
                    out[i] = j
    return out


@nb.njit(**_JIT)
def geodesic_owner(points, owner, tolerance):
    """Each point's owner by the nearer of the seeds along the point set: ``owner`` (N,) gives the
    seeds' owner (>= 0) and -1 for the points to decide; those get the owner of the seed with the
    shortest path to them through points linked at distance < ``tolerance`` (path length = sum of
    the links' lengths), or stay -1 when no seed reaches them. A shortest path leaves the seeds
    once, so each free point starts at its nearest seed within the tolerance and a Dijkstra runs
    over the free points alone (they are the few in a strip; the seeds are the many)."""
    out = owner.copy()
    free = np.flatnonzero(owner < 0)
    seeds = np.flatnonzero(owner >= 0)
    if len(free) == 0 or len(seeds) == 0:
        return out
    fp = np.ascontiguousarray(points[free])
    first = nearest_within(np.ascontiguousarray(points[seeds]), fp, tolerance)
    f = len(free)
    dist = np.full(f, np.inf)
    lab = np.full(f, -1, dtype=np.int64)
    heap = [(0.0, np.int64(0))]
    heap.pop()
    for k in range(f):
        if first[k] >= 0:
            sp = points[seeds[first[k]]]
            e = 0.0
            for c in range(3):
                e += (fp[k, c] - sp[c]) ** 2
            dist[k] = np.sqrt(e)
            lab[k] = owner[seeds[first[k]]]
            heapq.heappush(heap, (dist[k], np.int64(k)))
    if len(heap) == 0:
        return out
    order, skeys, lo, edge, d = _grid(fp, tolerance)
    ranges = _neighbour_ranges(skeys, skeys, d)
    pos = np.empty(f, dtype=np.int64)
    pos[order] = np.arange(f)
    t2 = tolerance * tolerance
    done = np.zeros(f, dtype=np.bool_)
    while len(heap) > 0:
        di, i = heapq.heappop(heap)
        if done[i]:
            continue
        done[i] = True
        pi = pos[i]
        for r in range(9):
            for s in range(ranges[pi, r, 0], ranges[pi, r, 1]):
                j = order[s]
                if done[j]:
                    continue
                ex = fp[i, 0] - fp[j, 0]
                ey = fp[i, 1] - fp[j, 1]
                ez = fp[i, 2] - fp[j, 2]
                e = ex * ex + ey * ey + ez * ez
                if e < t2:
                    nd = di + np.sqrt(e)
                    if nd < dist[j]:
                        dist[j] = nd
                        lab[j] = lab[i]
                        heapq.heappush(heap, (nd, j))
    for k in range(f):
        out[free[k]] = lab[k]
    return out


@nb.njit(**_JIT)
def _mark_contested(owner, at, u, v, k0, k1, box, label):
    """For the points k0..k1 (image coordinates u, v): owner[at + k - k0] = -1 (contested) where
    the point projects into ``box`` (xyxy), else ``label``; returns how many are contested."""
    n = 0
    for k in range(k0, k1):
        inside = box[0] <= u[k] <= box[2] and box[1] <= v[k] <= box[3]
        owner[at + k - k0] = -1 if inside else label
        n += inside
    return n


@nb.njit(**_JIT)
def split_touching(points, offsets, boxes, fx, fy, cx, cy, pairs, tolerance):
    """``Segmenter._split_touching``'s loop: segment s holds the camera-frame points
    points[offsets[s]:offsets[s + 1]] and the detection box boxes[s] (xyxy); for each pair (i, j)
    of ``pairs``, i's points projecting into box j and j's into box i are contested, the rest are
    the two cores, and a contested point is removed from its segment when the other core reaches
    it first (``geodesic_owner`` on the two segments' points). Pairs that do not touch (no point
    of one within ``tolerance`` of the other), or where one segment lies wholly in the other's box,
    are skipped. Returns the (N,) keep mask."""
    n = points.shape[0]
    keep = np.ones(n, dtype=np.bool_)
    u = np.empty(n)
    v = np.empty(n)
    for k in range(n):
        z = max(points[k, 2], 1e-6)
        u[k] = points[k, 0] / z * fx + cx
        v[k] = points[k, 1] / z * fy + cy
    for p in range(pairs.shape[0]):
        a, b = pairs[p, 0], pairs[p, 1]
        a0, a1, b0, b1 = offsets[a], offsets[a + 1], offsets[b], offsets[b + 1]
        m = (a1 - a0) + (b1 - b0)
        owner = np.empty(m, dtype=np.int64)
        n_ca = _mark_contested(owner, 0, u, v, a0, a1, boxes[b], 0)
        n_cb = _mark_contested(owner, a1 - a0, u, v, b0, b1, boxes[a], 1)
        if n_ca + n_cb == 0 or n_ca == a1 - a0 or n_cb == b1 - b0:
            continue
        pa = points[a0:a1]
        pb = points[b0:b1]
        gap = 0.0
        for c in range(3):
            g = max(0.0, max(pa[:, c].min() - pb[:, c].max(), pb[:, c].min() - pa[:, c].max()))
            gap += g * g
        if gap >= tolerance * tolerance:
            continue
        near = nearest_within(pa, pb, tolerance)
        touching = False
        for k in range(len(near)):
            if near[k] >= 0:
                touching = True
                break
        if not touching:
            continue
        both = np.empty((m, 3))
        both[:a1 - a0] = pa
        both[a1 - a0:] = pb
        got = geodesic_owner(both, owner, tolerance)
        for k in range(a1 - a0):
            if got[k] == 1:
                keep[a0 + k] = False
        for k in range(b1 - b0):
            if got[a1 - a0 + k] == 0:
                keep[b0 + k] = False
    return keep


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


# As geometry.voxel_keys: three 21-bit voxel indices in one int64. Defined here, not imported:
# numba's on-disk cache does not see a change to another module's global (the kernel tests
# compare with geometry.voxel_keys).
_VOXEL_OFF = 1 << 20


@nb.njit(**_JIT)
def _voxel_keys(points, leaf):
    """``geometry.voxel_keys`` of (N, 3) points, one int64 per point."""
    n = points.shape[0]
    keys = np.empty(n, dtype=np.int64)
    for i in range(n):
        k = np.int64(0)
        for a in range(3):
            k = (k << 21) | (np.int64(np.floor(np.float64(points[i, a]) / leaf)) + _VOXEL_OFF)
        keys[i] = k
    return keys


@nb.njit(**_JIT)
def unique_voxel_keys(points, leaf):
    """Sorted distinct ``geometry.voxel_keys`` of (N, 3) points: np.unique(voxel_keys(points, leaf))."""
    n = points.shape[0]
    keys = _voxel_keys(points, leaf)
    keys.sort()
    m = 0
    for i in range(n):
        if i == 0 or keys[i] != keys[m - 1]:
            keys[m] = keys[i]
            m += 1
    return keys[:m].copy()


@nb.njit(**_JIT)
def first_in_voxels(points, leaf):
    """Ascending indices of the first point of (N, 3) ``points`` in each ``geometry.voxel_keys``
    voxel: np.sort(np.unique(voxel_keys(points, leaf), return_index=True)[1])."""
    n = points.shape[0]
    keys = _voxel_keys(points, leaf)
    order = np.argsort(keys, kind="mergesort")  # stable: a run of equal keys starts at its first point
    first = np.empty(n, dtype=np.int64)
    m = 0
    for t in range(n):
        if t == 0 or keys[order[t]] != keys[order[t - 1]]:
            first[m] = order[t]
            m += 1
    return np.sort(first[:m])


@nb.njit(**_JIT)
def _support_need(counts, fraction):
    """The hits a voxel needs to be supported: max(1, ``fraction`` x the largest count)."""
    top = 0
    for c in counts:
        top = max(top, c)
    return max(1.0, fraction * np.float64(top))


@nb.njit(**_JIT)
def supported_voxels(keys, counts, fraction, leaf):
    """The voxels of packed ``keys`` hit at least max(1, ``fraction`` x the largest count) times:
    ``(lo, hi, centres)``: their bounds (voxel corners, float64) and centres (float32, key order);
    lo > hi when there are none."""
    need = _support_need(counts, fraction)
    m = 0
    for c in counts:
        if c >= need:
            m += 1
    cent = np.empty((m, 3), dtype=np.float32)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    mask = np.int64((1 << 21) - 1)
    j = 0
    for i in range(len(keys)):
        if counts[i] < need:
            continue
        for a in range(3):
            v = ((keys[i] >> (21 * (2 - a))) & mask) - _VOXEL_OFF
            cent[j, a] = np.float32((v + 0.5) * leaf)
            lo[a] = min(lo[a], v * leaf)
            hi[a] = max(hi[a], (v + 1) * leaf)
        j += 1
    return lo, hi, cent


@nb.njit(**_JIT)
def supported_footprint(keys, counts, fraction, leaf, up, link):
    """``supported_voxels``, then, with ``link`` > 0, only the voxels whose footprint lies in the
    single-linkage group of footprints (distance <= ``link``) with the most hits (the first such
    group on a tie): ``(lo, hi, centres)``. A footprint is the ``leaf`` cell, on the plane normal
    to the unit ``up``, that a voxel centre projects into: the voxels of a column share one, so
    the linkage runs on the cells (a table's 1,000 voxels stand on ~200), not on every voxel."""
    lo, hi, cent = supported_voxels(keys, counts, fraction, leaf)
    m = cent.shape[0]
    if link <= 0.0 or m < 2:
        return lo, hi, cent
    need = _support_need(counts, fraction)
    w = np.empty(m)
    j = 0
    for i in range(len(keys)):
        if counts[i] >= need:
            w[j] = counts[i]
            j += 1
    # an orthonormal basis (e1, e2) of the plane normal to up
    k = 0 if abs(up[0]) <= abs(up[1]) and abs(up[0]) <= abs(up[2]) else (1 if abs(up[1]) <= abs(up[2]) else 2)
    e1 = np.zeros(3)
    e1[k] = 1.0
    d = e1[0] * up[0] + e1[1] * up[1] + e1[2] * up[2]
    for a in range(3):
        e1[a] -= d * up[a]
    e1 /= np.sqrt(e1[0] ** 2 + e1[1] ** 2 + e1[2] ** 2)
    e2 = np.array([up[1] * e1[2] - up[2] * e1[1], up[2] * e1[0] - up[0] * e1[2], up[0] * e1[1] - up[1] * e1[0]])
    cell = np.empty(m, dtype=np.int64)
    for j in range(m):
        a = np.int64(np.floor((cent[j, 0] * e1[0] + cent[j, 1] * e1[1] + cent[j, 2] * e1[2]) / leaf))
        b = np.int64(np.floor((cent[j, 0] * e2[0] + cent[j, 1] * e2[1] + cent[j, 2] * e2[2]) / leaf))
        cell[j] = ((a + _VOXEL_OFF) << 21) | (b + _VOXEL_OFF)
    order = np.argsort(cell)
    of = np.empty(m, dtype=np.int64)  # voxel -> footprint index
    nf = 0
    for r in range(m):
        if r == 0 or cell[order[r]] != cell[order[r - 1]]:
            nf += 1
        of[order[r]] = nf - 1
    if nf < 2:
        return lo, hi, cent
    mask = np.int64((1 << 21) - 1)
    foot = np.zeros((nf, 3))
    for j in range(m):
        f = of[j]
        foot[f, 0] = (((cell[j] >> 21) & mask) - _VOXEL_OFF + 0.5) * leaf
        foot[f, 1] = ((cell[j] & mask) - _VOXEL_OFF + 0.5) * leaf
    # cell centres lie on the leaf lattice, so a gap of exactly ``link`` is common: it links
    # (distance <= link up to rounding), as it does between voxel centres seen under a slight tilt
    labels = components(foot, link + 1e-6)
    tot = np.zeros(nf)
    for j in range(m):
        tot[labels[of[j]]] += w[j]
    best = 0
    for f in range(nf):
        if tot[f] > tot[best]:
            best = f
    n = 0
    for j in range(m):
        if labels[of[j]] == best:
            n += 1
    if n == m:
        return lo, hi, cent
    out = np.empty((n, 3), dtype=np.float32)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    n = 0
    for j in range(m):
        if labels[of[j]] != best:
            continue
        for a in range(3):
            out[n, a] = cent[j, a]
            lo[a] = min(lo[a], np.float64(cent[j, a]) - leaf / 2)
            hi[a] = max(hi[a], np.float64(cent[j, a]) + leaf / 2)
        n += 1
    return lo, hi, out


@nb.njit(**_JIT)
def merge_counts(keys, counts, new_keys, new_counts):
    """Sorted unique ``keys`` with ``counts`` plus sorted unique ``new_keys`` with ``new_counts``:
    the sorted union, counts added where a key is in both (one linear merge)."""
    n, m = len(keys), len(new_keys)
    out_k = np.empty(n + m, dtype=np.int64)
    out_c = np.empty(n + m, dtype=np.int64)
    i = j = o = 0
    while i < n or j < m:
        if j == m or (i < n and keys[i] < new_keys[j]):
            out_k[o], out_c[o] = keys[i], counts[i]
            i += 1
        elif i == n or new_keys[j] < keys[i]:
            out_k[o], out_c[o] = new_keys[j], new_counts[j]
            j += 1
        else:
            out_k[o], out_c[o] = keys[i], counts[i] + new_counts[j]
            i += 1
            j += 1
        o += 1
    return out_k[:o].copy(), out_c[:o].copy()


@nb.njit(**_JIT)
def counts_at(keys, counts, queries):
    """``counts`` at each of the ascending ``queries`` in the ascending unique ``keys`` (0 where
    absent): one merge of the two sorted lists instead of a binary search per query."""
    out = np.zeros(len(queries), dtype=np.int64)
    j = 0
    n = len(keys)
    for i in range(len(queries)):
        q = queries[i]
        while j < n and keys[j] < q:
            j += 1
        if j < n and keys[j] == q:
            out[i] = counts[j]
    return out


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
    """Segmentation of one box (the body of ``Segmenter._pick``, see there for the reading of eq. 1):
    voxel grid of the box's points (``cols`` (3, N) where ``inside``), clusters of its voxels,
    each cluster's eq. 1 score w * q_L / n_box + (1 - w) * closeness - penalty * continuation,
    with continuation from the ring's points (the others): their voxels count for the cluster
    of the nearest box voxel within the tolerance.
    Needs at least one box point. Returns ``(box_cols, cent, point_voxel, cluster_of, members,
    offsets, centres, scores, continuation)`` (``cluster_table``'s layout for the clusters)."""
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
    return box_cols, cent, point_voxel, cluster_of, members, offsets, centres, scores, continuation


@nb.njit(**_JIT)
def support_plane(hgt, band, min_fraction, cols, inside, n, distance, limit):
    """The tests of ``Segmenter._split_support`` after its first pick, in one pass each: the
    chosen cluster's heights ``hgt`` (float64, along the support normal ``n``) in ``band`` bins,
    the dominant bin +-1 (it must hold ``min_fraction`` of them), its median height ``level``;
    the box's points (``cols`` (3, N) float32, ``inside``: in the box, the rest is the ring)
    within ``distance`` of that level must carry on past the box (``limit`` x the ring's share
    of the points) when there is a ring, and some box point must lie off the plane.
    Returns ``(split, off_cols, off_inside, n_box)``: the points off the plane (to cluster
    again) and the box's point count; ``split`` false (and nothing to cluster) when a test fails.
    Same arithmetic as the array code: floor(hgt / band), np.bincount's lowest mode, a sort
    median, n . p summed left to right in float64, counts over counts."""
    none = (False, cols[:, :0], inside[:0], 0)
    m = len(hgt)
    bins = np.empty(m, dtype=np.int64)
    for i in range(m):
        bins[i] = np.int64(np.floor(hgt[i] / band))
    b0 = bins.min()
    tally = np.zeros(bins.max() - b0 + 1, dtype=np.int64)
    for i in range(m):
        tally[bins[i] - b0] += 1
    mode = b0 + np.argmax(tally)
    sel = np.empty(m)
    k = 0
    for i in range(m):
        if abs(bins[i] - mode) <= 1:
            sel[k] = hgt[i]
            k += 1
    if k < min_fraction * m:
        return none
    s = np.sort(sel[:k])
    level = s[k // 2] if k % 2 else (s[k // 2 - 1] + s[k // 2]) / 2.0
    n_all = cols.shape[1]
    h_all = np.empty(n_all)
    n_in = 0
    for i in range(n_all):
        h_all[i] = 0.0 + n[0] * np.float64(cols[0, i]) + n[1] * np.float64(cols[1, i]) + n[2] * np.float64(cols[2, i])
        if inside[i]:
            n_in += 1
    on = 0  # points on the plane, and how many of them are in the ring
    on_ring = 0
    n_off = 0  # points off the plane, and whether one is in the box
    off_in = False
    for i in range(n_all):
        e = abs(h_all[i] - level)
        if e < distance:
            on += 1
            if not inside[i]:
                on_ring += 1
        elif e >= distance:
            n_off += 1
            if inside[i]:
                off_in = True
    if n_in < n_all and on_ring / max(1, on) < limit * (1.0 - n_in / n_all):
        return none  # with a ring, the plane itself must carry on past the box
    if not off_in:
        return none
    off_cols = np.empty((3, n_off), dtype=cols.dtype)
    off_inside = np.empty(n_off, dtype=np.bool_)
    j = 0
    for i in range(n_all):
        if abs(h_all[i] - level) >= distance:
            for a in range(3):
                off_cols[a, j] = cols[a, i]
            off_inside[j] = inside[i]
            j += 1
    return True, off_cols, off_inside, n_in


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
    """The box's 3D centre (``Segmenter``'s reading of eq. 1): the mean point of a window of ``center_window`` x the box around
    the float ``box``'s 2D centre (at least 1 px each side, clipped to the box), doubled until it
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
def segment_box(depth, fx, fy, cx, cy, box, outer, stride, cloud_range, ground, ground_off, walls, wall_dist,
                on_wall, far_fraction, center_window, max_range, leaf, tolerance, min_size, max_size, weight,
                penalty):
    """The compiled part of ``Segmenter.segment_one`` for one detection (float xyxy ``box`` and its
    grown ``outer`` box): its cloud (``box_cloud``; without the walls when more than ``on_wall``
    of the box is wall), the "beyond the range" and "no points" tests, the box's 3D centre
    (``box_center``) and its clusters and eq. 1 scores (``score_clusters``), in one call: the
    Python between these steps cost ~0.1 ms a box. (Running a frame's boxes on two threads, largest
    first, with the arguments prepared on the calling thread, was slower in the stage: 6.2 -> 6.7 ms
    a frame median on office seed 11, though the calls alone went 2.46 -> 1.92 ms.)
    Returns ``(status, cols, inside, center3d, scored)``: status 0 = segmented, 1 = most of
    the box's depth is beyond the range, 2 = no box point, 3 = the object at the box centre is
    beyond the range (or no valid depth near it); ``scored`` is ``score_clusters``' tuple (for
    status 0; a placeholder otherwise)."""
    h, w = depth.shape[0], depth.shape[1]
    opx = _pixel_bounds(outer[0], outer[1], outer[2], outer[3], w, h)
    bpx = _pixel_bounds(box[0], box[1], box[2], box[3], w, h)
    cols, inside, n_far, n_valid, n_wall = box_cloud(depth, fx, fy, cx, cy, opx, stride, cloud_range, bpx, ground,
                                                     ground_off, walls, wall_dist)
    n_in = np.count_nonzero(inside)
    if n_wall > on_wall * (n_wall + n_in):
        # nearly all of the box is wall: the object hangs on it and keeps the wall's points
        cols, inside, n_far, n_valid, n_wall = box_cloud(depth, fx, fy, cx, cy, opx, stride, cloud_range, bpx,
                                                         ground, ground_off, np.zeros((0, 4)), 0.0)
        n_in = np.count_nonzero(inside)
    status = 0
    if n_far > far_fraction * n_valid:
        status = 1
    elif n_in == 0:
        status = 2
    ok, center3d = box_center(depth, fx, fy, cx, cy, box, center_window, max_range) if status == 0 \
        else (False, np.zeros(3))
    if status == 0 and not ok:
        status = 3
    # One call site (a second one doubled the compile time): a dropped box clusters a one-point
    # placeholder of the same types.
    c, ins, lo_size, hi_size, q_p = cols, inside, min_size, max_size, float(n_in)
    if status != 0:
        c, ins, lo_size, hi_size, q_p = np.zeros((3, 1), dtype=np.float32), np.ones(1, dtype=np.bool_), 1, 1, 1.0
    scored = score_clusters(c, ins, leaf, tolerance, lo_size, hi_size, center3d, weight, penalty, q_p)
    return status, cols, inside, center3d, scored


@nb.njit(**_JIT)
def explained_clusters(cent, members, offsets, k, boxes, fx, fy, cx, cy, need):
    """(k,) bool: cluster c (voxel centroids ``cent[members[offsets[c]:offsets[c + 1]]]``, camera
    frame) has a share ``need`` or more of its voxels projecting into one of ``boxes`` (M, 4), edges
    included (``Segmenter._pick``'s ``explained``)."""
    n = cent.shape[0]
    u = np.empty(n)
    v = np.empty(n)
    for i in range(n):
        z = max(np.float64(cent[i, 2]), 1e-6)
        u[i] = np.float64(cent[i, 0]) / z * fx + cx
        v[i] = np.float64(cent[i, 1]) / z * fy + cy
    out = np.zeros(k, dtype=np.bool_)
    for c in range(k):
        size = offsets[c + 1] - offsets[c]
        for b in range(boxes.shape[0]):
            hits = 0
            for t in range(offsets[c], offsets[c + 1]):
                j = members[t]
                if boxes[b, 0] <= u[j] <= boxes[b, 2] and boxes[b, 1] <= v[j] <= boxes[b, 3]:
                    hits += 1
            if hits / size >= need:
                out[c] = True
                break
    return out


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


@nb.njit(**_JIT)
def aabb(points):
    """Bounds (float64 lo, hi) of (N, 3) points, N >= 1: ``points.min(axis=0), points.max(axis=0)``
    (NaN where a coordinate column holds one), without numpy's strided reductions (~15 us each
    on a few hundred points)."""
    lo = np.empty(3)
    hi = np.empty(3)
    for a in range(3):
        lo[a] = hi[a] = np.float64(points[0, a])
    for i in range(1, points.shape[0]):
        for a in range(3):
            v = np.float64(points[i, a])
            if v < lo[a] or v != v:  # a NaN, once in, stays
                lo[a] = v
            if v > hi[a] or v != v:
                hi[a] = v
    return lo, hi


@nb.njit(**_JIT)
def window_medians(depth, u, v, half):
    """Per pixel (u[i], v[i]) (int; clipped to the image): the median (the lower middle value) of
    the valid (> 0) depth in the (2 half + 1)^2 window around it, border pixels repeated where the
    window leaves the image, as float64, and whether there was any (``object_map._depth_at``; inf
    where there was none)."""
    h, w = depth.shape[0], depth.shape[1]
    n = len(u)
    med = np.full(n, np.inf)
    has = np.zeros(n, dtype=np.bool_)
    buf = np.empty((2 * half + 1) * (2 * half + 1))
    for i in range(n):
        m = 0
        cu, cv = min(max(u[i], 0), w - 1), min(max(v[i], 0), h - 1)
        for dv in range(-half, half + 1):
            y = min(max(cv + dv, 0), h - 1)
            for du in range(-half, half + 1):
                x = min(max(cu + du, 0), w - 1)
                z = np.float64(depth[y, x])
                if z > 0.0:
                    buf[m] = z
                    m += 1
        if m > 0:
            s = np.sort(buf[:m])
            med[i] = s[(m - 1) // 2]
            has[i] = True
    return med, has


@nb.njit(**_JIT)
def seen_behind(pc, depth, fx, fy, cx, cy, width, height, near_z, margin):
    """``ObjectMap._depth_evidence``'s counts for camera-frame (N, 3) points ``pc``: of the points
    with z > 0.1 whose pixel floor(x / z * fx + cx), floor(y / z * fy + cy) lies in the image
    (``width`` x ``height``, the intrinsics', and in ``depth``) and shows depth d > 0 with
    d >= ``near_z`` - ``margin`` (float64), how many there are, how many see d > z + ``margin``
    (the space behind the point) and how many see |d - z| <= ``margin`` (the point's own surface).
    Returns ``(n_valid, n_behind, n_in_place)``."""
    h, w = min(depth.shape[0], height), min(depth.shape[1], width)
    n = 0
    behind = 0
    in_place = 0
    lim = near_z - margin
    for i in range(pc.shape[0]):
        z = pc[i, 2]
        if not z > 0.1:
            continue
        fu = np.floor(pc[i, 0] / z * fx + cx)
        fv = np.floor(pc[i, 1] / z * fy + cy)
        if not (0.0 <= fu < w and 0.0 <= fv < h):
            continue
        d = np.float64(depth[np.int64(fv), np.int64(fu)])
        if d > 0.0 and d >= lim:
            n += 1
            if d > z + margin:
                behind += 1
            elif d >= z - margin:
                in_place += 1
    return n, behind, in_place


@nb.njit(**_JIT)
def iou_sizes(sizes, size):
    """``geometry.iou_of_sizes`` of each row of float64 ``sizes`` (N, 3) with ``size`` (3,): the IoU
    of two boxes at one centre, products in numpy's order (0 where the union is not positive)."""
    out = np.zeros(sizes.shape[0])
    vb = size[0] * size[1] * size[2]
    for i in range(sizes.shape[0]):
        inter = min(sizes[i, 0], size[0]) * min(sizes[i, 1], size[1]) * min(sizes[i, 2], size[2])
        union = sizes[i, 0] * sizes[i, 1] * sizes[i, 2] + vb - inter
        if union > 0:
            out[i] = inter / union
    return out


@nb.njit(**_JIT)
def _block_index(f):
    # a block index from a float32 floor; a non-finite or absurd one (a degenerate homography)
    # becomes far off the grid, as numpy's int cast of such values does
    return np.int64(f) if np.isfinite(f) and abs(f) < 2.0 ** 62 else -(np.int64(1) << 62)


@nb.njit(**_JIT)
def warp_block_model(h, X, Y, b, mean, var, age, prev_mean, prev_var, prev_age,
                     var_interpolate, min_var, init_var, age_decay, var_noise, max_age):
    """The motion detector's block model warped into the current view (``motion.BlockModel.
    motion_compensate``, where the steps are explained), one block at a time with the array
    code's precision: the homography in float64, each step stored as float32. Returns the new
    warped ``(mean, var, age)``, each (2, mh, mw) float32."""
    mh, mw = X.shape
    one = np.float32(1.0)
    half = np.float32(0.5)
    mean_t = np.empty((2, mh, mw), dtype=np.float32)
    var_t = np.empty((2, mh, mw), dtype=np.float32)
    age_t = np.empty((2, mh, mw), dtype=np.float32)
    wk = np.empty(4, dtype=np.float32)
    ik = np.empty(4, dtype=np.int64)
    jk = np.empty(4, dtype=np.int64)
    for j in range(mh):
        for i in range(mw):
            x = np.float64(X[j, i])
            y = np.float64(Y[j, i])
            nw = np.float32(h[6] * x + h[7] * y + h[8])
            ni = np.float32((h[0] * x + h[1] * y + h[2]) / np.float64(nw)) / b
            nj = np.float32((h[3] * x + h[4] * y + h[5]) / np.float64(nw)) / b
            fi = np.floor(ni)
            fj = np.floor(nj)
            di = ni - (fi + half)
            dj = nj - (fj + half)
            idx_i = _block_index(fi)
            idx_j = _block_index(fj)
            adi = abs(di)
            adj = abs(dj)
            si = 1 if di > 0 else -1
            sj = 1 if dj > 0 else -1
            ik[0], jk[0], wk[0] = idx_i + si, idx_j, adi * (one - adj)
            ik[1], jk[1], wk[1] = idx_i, idx_j + sj, adj * (one - adi)
            ik[2], jk[2], wk[2] = idx_i + si, idx_j + sj, adi * adj
            ik[3], jk[3], wk[3] = idx_i, idx_j, (one - adi) * (one - adj)
            sum_w = np.float32(0.0)
            for k in range(4):
                if not (0 <= ik[k] < mw and 0 <= jk[k] < mh):
                    wk[k] = np.float32(0.0)
                    ik[k] = 0
                    jk[k] = 0
                sum_w += wk[k]
            border = idx_i < 1 or idx_i >= mw - 1 or idx_j < 1 or idx_j >= mh - 1
            for m in range(2):
                if sum_w > 0:
                    mu = np.float32(0.0)
                    ag = np.float32(0.0)
                    for k in range(4):
                        mu += wk[k] * mean[m, jk[k], ik[k]]
                        ag += wk[k] * age[m, jk[k], ik[k]]
                    mu = mu / sum_w
                    ag = ag / sum_w
                    va = np.float32(0.0)
                    for k in range(4):
                        d = mu - mean[m, jk[k], ik[k]]
                        va += wk[k] * (var[m, jk[k], ik[k]] + var_interpolate * (d * d))
                    va = va / sum_w
                else:  # no in-grid neighbour: the previous warped state stays
                    mu = prev_mean[m, j, i]
                    ag = prev_age[m, j, i]
                    va = prev_var[m, j, i]
                va = max(va, min_var)
                if va > var_noise:  # exp(0) = 1 exactly: most blocks skip the call
                    ag = ag * np.exp(-age_decay * (va - var_noise))
                ag = min(ag, max_age)
                mean_t[m, j, i] = mu
                var_t[m, j, i] = init_var if border else va
                age_t[m, j, i] = np.float32(0.0) if border else ag
    return mean_t, var_t, age_t


@nb.njit(**_JIT)
def splat_labels(u, v, z, half, owner, w, h):
    """Label image (h * w,) int64 (-1 = none) and z-buffer (inf = none) of square splats: point i
    covers the pixels within ``half[i]`` of (u[i], v[i]) at depth z[i] for object ``owner[i]``;
    the nearest splat of a pixel wins. Splats are visited by radius, then point, then row and
    column offset, and among equally near splats the last one visited wins (the array code's
    order)."""
    zbuf = np.full(h * w, np.inf)
    labels = np.full(h * w, -1, dtype=np.int64)
    radii = np.unique(half)
    for step in range(2):  # 1: the nearest depth of each pixel; 2: the labels of the nearest
        for r in radii:
            for i in range(len(u)):
                if half[i] != r:
                    continue
                for dv in range(-r, r + 1):
                    y = v[i] + dv
                    if y < 0 or y >= h:
                        continue
                    for du in range(-r, r + 1):
                        x = u[i] + du
                        if x < 0 or x >= w:
                            continue
                        p = y * w + x
                        if step == 0:
                            if z[i] < zbuf[p]:
                                zbuf[p] = z[i]
                        elif z[i] <= zbuf[p]:
                            labels[p] = owner[i]
    return labels, zbuf


# ---- SORT (tracking.Sort) ------------------------------------------------------------------------
# The constant-velocity box filter of ``tracking`` written out per track: F = I with F[r, r + 4] = 1
# for r < 3, so F x and F P F^T are sums of two entries (the same single roundings as the matrix
# products, whose other terms are exact zeros), H selects the first four state entries.

@nb.njit(**_JIT)
def _box_of_state(x, out, i):
    # xyxy of state row i (w = sqrt(s * r), h = s / w); NaN where s * r < 0, as the reference
    w = np.sqrt(x[i, 2] * x[i, 3])
    h = x[i, 2] / w
    out[i, 0] = x[i, 0] - w / 2.0
    out[i, 1] = x[i, 1] - h / 2.0
    out[i, 2] = x[i, 0] + w / 2.0
    out[i, 3] = x[i, 1] + h / 2.0


@nb.njit(**_JIT)
def _z_of_box(boxes, j):
    # measurement [u, v, s, r] of xyxy row j, in the reference's operation order (h = 0: inf / nan)
    w = boxes[j, 2] - boxes[j, 0]
    h = boxes[j, 3] - boxes[j, 1]
    return boxes[j, 0] + w / 2.0, boxes[j, 1] + h / 2.0, w * h, w / h


@nb.njit(**_JIT)
def states_of_boxes(boxes):
    """New tracks' states (N, 7) of xyxy ``boxes`` (N, >= 4): the measurement, zero velocity."""
    x = np.zeros((boxes.shape[0], 7))
    for j in range(boxes.shape[0]):
        x[j, 0], x[j, 1], x[j, 2], x[j, 3] = _z_of_box(boxes, j)
    return x


@nb.njit(**_JIT)
def boxes_of_states(x):
    """xyxy boxes (N, 4) of states (N, 7)."""
    out = np.empty((x.shape[0], 4))
    for i in range(x.shape[0]):
        _box_of_state(x, out, i)
    return out


@nb.njit(**_JIT)
def sort_predict(x, P, q, m, tsu, streak):
    """Predict every track in place: states ``x`` (N, 7), covariances ``P`` (N, 7, 7) (+ diagonal
    ``q``), counters ``m`` (N, 3) (frames since update in column ``tsu``: +1, the streak in
    ``streak`` reset when that was > 0). An area velocity that would make the area non-positive is
    zeroed first. Returns the predicted xyxy boxes (N, 4)."""
    n = x.shape[0]
    pred = np.empty((n, 4))
    fp = np.empty((7, 7))
    for i in range(n):
        if x[i, 6] + x[i, 2] <= 0:
            x[i, 6] = 0.0
        for r in range(3):
            x[i, r] = x[i, r] + x[i, r + 4]
        for r in range(7):  # F P
            for c in range(7):
                fp[r, c] = P[i, r, c] + P[i, r + 4, c] if r < 3 else P[i, r, c]
        for r in range(7):  # (F P) F^T + Q
            for c in range(7):
                P[i, r, c] = fp[r, c] + fp[r, c + 4] if c < 3 else fp[r, c]
            P[i, r, r] += q[r]
        if m[i, tsu] > 0:
            m[i, streak] = 0
        m[i, tsu] += 1
        _box_of_state(x, pred, i)
    return pred


@nb.njit(**_JIT)
def sort_iou(dets, trks):
    """IoU (D, T) of xyxy boxes without +1, in the reference's operation order; 0 where it is not
    finite (zero-area boxes: 0 / 0)."""
    out = np.empty((dets.shape[0], trks.shape[0]))
    for d in range(dets.shape[0]):
        area_d = (dets[d, 2] - dets[d, 0]) * (dets[d, 3] - dets[d, 1])
        for t in range(trks.shape[0]):
            wh = (max(0.0, min(dets[d, 2], trks[t, 2]) - max(dets[d, 0], trks[t, 0]))
                  * max(0.0, min(dets[d, 3], trks[t, 3]) - max(dets[d, 1], trks[t, 1])))
            area_t = (trks[t, 2] - trks[t, 0]) * (trks[t, 3] - trks[t, 1])
            v = wh / (area_d + area_t - wh)
            out[d, t] = v if np.isfinite(v) else 0.0
    return out


@nb.njit(**_JIT)
def _inv4(p, r_diag, s, out):
    """(P[:4, :4] + diag(r_diag))^-1 by Gauss-Jordan with partial pivoting (``s`` (4, 8) scratch)."""
    for r in range(4):
        for c in range(4):
            s[r, c] = p[r, c] + (r_diag[r] if r == c else 0.0)
            s[r, c + 4] = 1.0 if r == c else 0.0
    for c in range(4):
        piv = c
        for r in range(c + 1, 4):
            if abs(s[r, c]) > abs(s[piv, c]):
                piv = r
        if piv != c:
            for k in range(8):
                s[c, k], s[piv, k] = s[piv, k], s[c, k]
        d = s[c, c]
        for k in range(8):
            s[c, k] /= d
        for r in range(4):
            if r != c:
                f = s[r, c]
                for k in range(8):
                    s[r, k] -= f * s[c, k]
    for r in range(4):
        for c in range(4):
            out[r, c] = s[r, c + 4]
    return out


@nb.njit(**_JIT)
def unique_matches(iou, threshold):
    """The reference's shortcut before the assignment solver: when every detection and every
    track has at most one IoU above ``threshold`` and some pair has one, those pairs are the
    matches ((K, 2) detection, track rows, detection order); otherwise an empty (0, 2) array and
    False (solve the assignment)."""
    nd, nt = iou.shape
    per_track = np.zeros(nt, dtype=np.int64)
    out = np.empty((min(nd, nt), 2), dtype=np.int64)
    k = 0
    for d in range(nd):
        row = 0
        for t in range(nt):
            if iou[d, t] > threshold:
                row += 1
                per_track[t] += 1
                if row > 1 or per_track[t] > 1:
                    return out[:0], False
                out[k, 0], out[k, 1] = d, t
                k += 1
    return out[:k].copy(), k > 0


@nb.njit(**_JIT)
def sort_update(x, P, r_diag, trk, boxes):
    """Kalman update in place of tracks ``trk`` with xyxy ``boxes`` (one row each), measurement
    noise diagonal ``r_diag``: K = P H^T S^-1, x += K (z - H x), Joseph form
    P = (I - K H) P (I - K H)^T + K R K^T."""
    k_gain = np.empty((7, 4))
    s = np.empty((4, 8))
    s_inv = np.empty((4, 4))
    a = np.empty((7, 7))
    ap = np.empty((7, 7))
    for j in range(len(trk)):
        i = trk[j]
        z = _z_of_box(boxes, j)
        s_inv = _inv4(P[i], r_diag, s, s_inv)
        for r in range(7):
            for c in range(4):
                acc = 0.0
                for t in range(4):
                    acc += P[i, r, t] * s_inv[t, c]
                k_gain[r, c] = acc
        y = (z[0] - x[i, 0], z[1] - x[i, 1], z[2] - x[i, 2], z[3] - x[i, 3])
        for r in range(7):
            acc = 0.0
            for t in range(4):
                acc += k_gain[r, t] * y[t]
            x[i, r] += acc
        for r in range(7):  # A = I - K H
            for c in range(7):
                a[r, c] = (1.0 if r == c else 0.0) - (k_gain[r, c] if c < 4 else 0.0)
        for r in range(7):  # A P
            for c in range(7):
                acc = 0.0
                for t in range(7):
                    acc += a[r, t] * P[i, t, c]
                ap[r, c] = acc
        for r in range(7):  # A P A^T + K R K^T
            for c in range(7):
                acc = 0.0
                for t in range(7):
                    acc += ap[r, t] * a[c, t]
                for t in range(4):
                    acc += k_gain[r, t] * r_diag[t] * k_gain[c, t]
                P[i, r, c] = acc


_warm = False


def warm_up() -> float:
    """Compile (or load from numba's cache) every kernel for the argument types the stages
    pass, so the first frame is not the one that pays for it: about a minute on a fresh install
    (57 s measured on a 2-core machine), about 1 s from the cache. Returns the seconds it took (0
    when already done in this process)."""
    global _warm
    if _warm:
        return 0.0
    import time

    t0 = time.perf_counter()
    depth = np.ones((4, 4), dtype=np.float32)
    px = np.array([0, 0, 4, 4], dtype=np.int64)
    cols, _, _, _, _ = box_cloud(depth, 1.0, 1.0, 2.0, 2.0, px, 1, 5.0, px, np.zeros(3), 0.0, np.zeros((0, 4)), 0.0)
    window_mean(depth, 1.0, 1.0, 2.0, 2.0, px, 5.0)
    keys = pcl_voxel_keys(cols, 0.05)
    cent, counts, _ = voxels_of_keys(keys, cols)
    pts = cent.astype(np.float64)
    labels = components(pts, 0.1)
    nearest_within(pts, pts, 0.1)
    geodesic_owner(pts, np.where(np.arange(len(pts)) == 0, 0, -1).astype(np.int64), 0.1)
    split_touching(pts, np.array([0, len(pts)]), np.zeros((1, 4)), 1.0, 1.0, 2.0, 2.0, np.zeros((0, 2), dtype=np.int64), 0.1)
    cluster_table(labels, pts, counts.astype(np.float64), 1, 100)
    merge_counts(keys[:0], keys[:0], keys[:0], keys[:0])
    counts_at(keys[:0], keys[:0], keys[:0])
    common_count(keys[:0], keys[:0])
    supported_voxels(keys[:0], keys[:0], 0.2, 0.05)
    supported_footprint(keys, counts.astype(np.int64), 0.2, 0.05, np.array([0.0, 0.0, 1.0]), 0.2)
    unique_voxel_keys(cent, 0.05)
    unique_voxel_keys(pts, 0.05)
    first_in_voxels(pts, 0.05)
    inside = np.arange(cols.shape[1]) % 2 == 0
    out = score_clusters(cols, inside, 0.05, 0.1, 1, 100, np.zeros(3), 0.75, 0.5, 1.0)
    cluster_bounds(out[0], out[2], out[3], 0)
    support_plane(pts[:, 2].copy(), 0.02, 0.3, cols, inside, np.array([0.0, 1.0, 0.0]), 0.04, 0.5)
    explained_clusters(out[1], out[4], out[5], len(out[7]), np.zeros((1, 4)), 1.0, 1.0, 2.0, 2.0, 0.8)
    f4 = np.array([0.0, 0.0, 4.0, 4.0])
    segment_box(depth, 1.0, 1.0, 2.0, 2.0, f4, f4, 1, 5.0, np.zeros(3), 0.0, np.zeros((0, 4)), 0.0, 0.9, 0.5, 0.1,
                5.0, 0.05, 0.1, 1, 100, 0.75, 0.5)
    projected_bounds(cent, 1.0, 1.0, 2.0, 2.0)
    aabb(cent)
    iou_sizes(pts, pts[0])
    seen_behind(pts, depth, 1.0, 1.0, 2.0, 2.0, 4, 4, 0.0, 0.1)
    aabb(pts)
    window_medians(depth, px[:2], px[:2], 2)
    plane_counts(pts, np.eye(3), np.zeros(3), 0.1)
    ground_hypothesis(pts, np.zeros((1, 3), dtype=np.int64), np.array([0.0, 1.0, 0.0]), 0.8, 0.04, 0.1)
    z = np.zeros((2, 3, 3), dtype=np.float32)
    f32 = np.float32(1.0)
    warp_block_model(np.eye(3).ravel(), z[0], z[0], f32, z, z, z, z, z, z, f32, f32, f32, f32, f32, f32)
    ones = np.ones(1, dtype=np.int64)
    splat_labels(ones, ones, np.ones(1), ones, ones, 4, 4)
    xs, ps, ms = np.ones((1, 7)), np.ones((1, 7, 7)), np.zeros((1, 3), dtype=np.int64)
    b = sort_predict(xs, ps, np.ones(7), ms, 1, 2)
    unique_matches(sort_iou(b, b), 0.3)
    boxes_of_states(xs)
    states_of_boxes(b)
    sort_update(xs, ps, np.ones(4), np.zeros(1, dtype=np.int64), b)
    _warm = True
    return time.perf_counter() - t0
