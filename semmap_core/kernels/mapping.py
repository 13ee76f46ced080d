"""The object map's and the over-segmentation merger's compiled loops: the evidence's count merge,
supported voxels and footprint (``merge_counts``, ``counts_at``, ``supported_voxels``, ``supported_footprint``),
the expectation's window depth medians (``window_medians``), the empty-place counts (``seen_behind``), the IoU of
sizes (``iou_sizes``), the merger's label-image z-buffer (``splat_labels``) and its points thinned by a coarser
grid (``first_in_voxels``).
"""
from __future__ import annotations

import numba as nb
import numpy as np

from .common import _JIT, _VOXEL_OFF, _voxel_keys, components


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
def window_medians(depth, u, v, half):
    """Per pixel (u[i], v[i]) (int; clipped to the image): the median (the lower middle value) of
    the valid (> 0) depth in the (2 half + 1)^2 window around it, border pixels repeated where the
    window leaves the image, as float64, and whether there was any (``mapping.projection.depth_at``; inf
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
