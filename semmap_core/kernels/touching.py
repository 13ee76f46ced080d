"""The touching-objects split's compiled loops (``segmentation.steps.split_touching``): each contested
point of two segments goes to the segment whose own points reach it first along the points
(``geodesic_owner``, a Dijkstra over links shorter than the cluster tolerance), for every pair of
overlapping boxes (``split_touching``).
"""
from __future__ import annotations

import heapq

import numba as nb
import numpy as np

from .common import _JIT, _grid, _neighbour_ranges, nearest_within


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
    """``segmentation.steps.split_touching``'s loop: segment s holds the camera-frame points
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
