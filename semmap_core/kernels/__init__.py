"""Compiled inner loops (numba, nopython, cached on disk next to each module), one module a stage:
``common`` (voxel keys and grids, components, nearest point within a radius: more than one stage uses them),
``segmentation``, ``mapping`` (the object map and the over-segmentation merger), ``sort``, ``motion``.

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
This package imports nothing at import time (the Rerun logger's process has no numba); import the
stage's module: ``from semmap_core.kernels import mapping as mk``.
"""
from __future__ import annotations

import numpy as np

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

    from . import common, mapping, motion, sort
    from . import segmentation as seg

    t0 = time.perf_counter()
    depth = np.ones((4, 4), dtype=np.float32)
    px = np.array([0, 0, 4, 4], dtype=np.int64)
    cols, _, _, _ = seg.box_cloud(depth, 1.0, 1.0, 2.0, 2.0, px, 1, 5.0, px, np.zeros(3), 0.0)
    seg.window_mean(depth, 1.0, 1.0, 2.0, 2.0, px, 5.0)
    keys = common.pcl_voxel_keys(cols, 0.05)
    cent, counts, _ = common.voxels_of_keys(keys, cols)
    pts = cent.astype(np.float64)
    labels = common.components(pts, 0.1)
    common.nearest_within(pts, pts, 0.1)
    seg.cluster_table(labels, pts, counts.astype(np.float64), 1, 100)
    mapping.merge_counts(keys[:0], keys[:0], keys[:0], keys[:0])
    mapping.counts_at(keys[:0], keys[:0], keys[:0])
    seg.common_count(keys[:0], keys[:0])
    mapping.supported_voxels(keys[:0], keys[:0], 0.2, 0.05)
    mapping.supported_footprint(keys, counts.astype(np.int64), 0.2, 0.05, np.array([0.0, 0.0, 1.0]), 0.2)
    common.unique_voxel_keys(cent, 0.05)
    common.unique_voxel_keys(pts, 0.05)
    mapping.first_in_voxels(pts, 0.05)
    inside = np.arange(cols.shape[1]) % 2 == 0
    out = seg.score_clusters(cols, inside, 0.05, 0.1, 1, 100, np.zeros(3), 0.75, 0.5, 1.0)
    seg.cluster_bounds(out.box_cols, out.point_voxel, out.cluster_of, 0)
    f4 = np.array([0.0, 0.0, 4.0, 4.0])
    seg.segment_box(depth, seg.Pinhole(1.0, 1.0, 2.0, 2.0), f4, f4, 1, np.zeros(3), 0.0,
                    seg.BoxParams(5.0, 0.9, 0.1, 5.0, 0.05, 0.1, 1, 100, 0.75, 0.5))
    seg.projected_bounds(cent, 1.0, 1.0, 2.0, 2.0)
    common.aabb(cent)
    from . import touching
    touching.split_touching(pts, np.array([0, 1, len(pts)], dtype=np.int64), np.array([f4, f4]), 1.0, 1.0, 2.0, 2.0,
                            np.array([[0, 1]], dtype=np.int64), 0.1)
    mapping.iou_sizes(pts, pts[0])
    mapping.seen_behind(pts, depth, 1.0, 1.0, 2.0, 2.0, 4, 4, 0.0, 0.1)
    common.aabb(pts)
    mapping.window_medians(depth, px[:2], px[:2], 2)
    seg.plane_counts(pts, np.eye(3), np.zeros(3), 0.1)
    seg.ground_hypothesis(pts, np.zeros((1, 3), dtype=np.int64), np.array([0.0, 1.0, 0.0]), 0.8, 0.04, 0.1)
    z = np.zeros((2, 3, 3), dtype=np.float32)
    f32 = np.float32(1.0)
    motion.warp_block_model(np.eye(3).ravel(), z[0], z[0], f32, z, z, z, z, z, z, f32, f32, f32, f32, f32, f32)
    ones = np.ones(1, dtype=np.int64)
    mapping.splat_labels(ones, ones, np.ones(1), ones, ones, 4, 4)
    xs, ps, ms = np.ones((1, 7)), np.ones((1, 7, 7)), np.zeros((1, 3), dtype=np.int64)
    b = sort.sort_predict(xs, ps, np.ones(7), ms, 1, 2)
    sort.unique_matches(sort.sort_iou(b, b), 0.3)
    sort.boxes_of_states(xs)
    sort.states_of_boxes(b)
    sort.sort_update(xs, ps, np.ones(4), np.zeros(1, dtype=np.int64), b)
    _warm = True
    return time.perf_counter() - t0
