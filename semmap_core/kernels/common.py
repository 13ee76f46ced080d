"""Compiled loops more than one stage uses: PCL voxel keys and grid (``pcl_voxel_keys``,
``voxels_of_keys``), single-linkage components and the nearest point within a radius on a grid of edge =
tolerance (``components``, ``nearest_within``), ``geometry.voxel_keys`` packing (``unique_voxel_keys``) and
bounds (``aabb``).

numba's on-disk cache checks only the caching function's own file: after changing a kernel here, delete
``semmap_core/kernels/__pycache__`` so the other stages' kernels that call it compile again.
"""
from __future__ import annotations

import numba as nb
import numpy as np

_JIT = dict(cache=True, nogil=True, error_model="numpy")  # x / 0 gives inf or nan, as in numpy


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
