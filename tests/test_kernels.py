"""The compiled loops (semmap_core/kernels/) against plain numpy references."""
import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import cdist

from semmap_core.kernels import common as kc
from semmap_core.kernels import mapping as mk
from semmap_core.kernels import segmentation as ks
from semmap_core.frame import Intrinsics
from semmap_core.geometry import backproject, pixel_bounds

INTR = Intrinsics(fx=500.0, fy=510.0, cx=319.5, cy=239.5, width=640, height=480)


def _reference_labels(pts: np.ndarray, tol: float) -> np.ndarray:
    _, lab = connected_components(cdist(pts, pts) < tol, directed=False)
    first = {k: int(np.flatnonzero(lab == k)[0]) for k in np.unique(lab)}  # smallest member
    return np.array([first[k] for k in lab])


@pytest.mark.parametrize("spread", [1.0, 1e7])
def test_components_equal_brute_force(spread):
    # spread 1e7: the points' range is far more than 2^20 cells of the tolerance, so the grid's
    # cells grow; two tight groups 1e7 apart must still be found
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 1.0, size=(500, 3))
    pts[250:] += spread
    np.testing.assert_array_equal(kc.components(pts, 0.12), _reference_labels(pts, 0.12))


def test_components_single_and_empty():
    assert kc.components(np.zeros((0, 3)), 0.1).tolist() == []
    assert kc.components(np.ones((1, 3)), 0.1).tolist() == [0]
    assert kc.components(np.zeros((3, 3)), 0.1).tolist() == [0, 0, 0]  # coincident points link


def test_nearest_within_equals_brute_force():
    rng = np.random.default_rng(5)
    pts = rng.uniform(0, 2.0, size=(600, 3))
    queries = rng.uniform(-0.6, 2.6, size=(400, 3))  # some outside the points' grid
    got = kc.nearest_within(pts, queries, 0.25)
    d = cdist(queries, pts)
    ref = np.where(d.min(axis=1) < 0.25, d.argmin(axis=1), -1)
    np.testing.assert_array_equal(got, ref)
    assert (got >= 0).sum() > 50 and (got < 0).sum() > 50
    assert kc.nearest_within(np.zeros((0, 3)), queries, 0.1).tolist() == [-1] * len(queries)


def test_box_cloud_equals_backprojection():
    rng = np.random.default_rng(8)
    depth = rng.uniform(0.5, 7.0, size=(480, 640)).astype(np.float32)
    depth[rng.random(depth.shape) < 0.1] = 0.0
    outer, box, r = np.array([90, 80, 400, 300]), np.array([120, 100, 380, 280]), 5.0
    n, off = np.array([0.0, 0.6, 0.8]), 2.0
    for stride in (1, 3):
        cols, inside, n_far, n_valid = ks.box_cloud(depth, INTR.fx, INTR.fy, INTR.cx, INTR.cy, outer, stride,
                                                    r, box, n, off)
        pts, pix = backproject(depth, INTR, outer.astype(float), max_range=r, stride=stride)
        keep = ((pts * pts).sum(axis=1) <= r * r) & (pts @ n < off)
        assert 0 < keep.sum() < 0.9 * len(pts)  # the plane does remove points
        np.testing.assert_array_equal(cols.T, pts[keep])
        u, v = pix[keep] % 640, pix[keep] // 640
        np.testing.assert_array_equal(inside, (u >= 120) & (u < 380) & (v >= 100) & (v < 280))
        sub = depth[100:280:stride, 120:380:stride]
        assert (n_far, n_valid) == (np.count_nonzero(sub > r), np.count_nonzero(sub > 0))
    cols, _, _, _ = ks.box_cloud(depth, INTR.fx, INTR.fy, INTR.cx, INTR.cy, outer, 1, r, box, np.zeros(3), 0.0)
    pts = backproject(depth, INTR, outer.astype(float), max_range=r)[0]
    assert cols.shape[1] == np.count_nonzero((pts * pts).sum(axis=1) <= r * r)  # no plane: only the radius


def test_window_mean():
    depth = np.zeros((480, 640), dtype=np.float32)
    depth[200:210, 300:310] = 2.0
    depth[205:210, 300:310] = 9.0  # half the window beyond the range: the median decides
    status, mean = ks.window_mean(depth, INTR.fx, INTR.fy, INTR.cx, INTR.cy, np.array([300, 200, 310, 205]), 5.0)
    pts, _ = backproject(depth, INTR, np.array([300.0, 200.0, 310.0, 205.0]))
    assert status == 0 and np.allclose(mean, pts.astype(np.float64).mean(axis=0))
    assert ks.window_mean(depth, INTR.fx, INTR.fy, INTR.cx, INTR.cy, np.array([300, 204, 310, 210]), 5.0)[0] == 2
    assert ks.window_mean(depth, INTR.fx, INTR.fy, INTR.cx, INTR.cy, np.array([0, 0, 10, 10]), 5.0)[0] == 1




def test_compiled_pixel_bounds_equal_geometry_pixel_bounds():
    # ks._pixel_bounds is the compiled twin of geometry.pixel_bounds (the boxes' and the centre
    # window's bounds inside segment_box): same rounding, clipping and "no pixels" for non-finite
    rng = np.random.default_rng(4)
    boxes = rng.uniform(-100, 800, size=(500, 4))
    boxes[:5] = [[np.nan, 0, 10, 10], [0, 0, np.inf, 10], [1e30, -1e30, 2e30, 1e30], [3.0, 4.0, 3.0, 4.0],
                 [639.5, 479.5, 640.2, 480.7]]
    for b in boxes:
        np.testing.assert_array_equal(ks._pixel_bounds(*b, 640, 480), pixel_bounds(b, 640, 480))

def test_box_center_doubles_its_window_until_it_holds_depth():
    # box 100..300 x 100..300: the 10 % window around (200, 200) is 190..210; it has no depth, the
    # doubled window 180..220 holds the valid patch at 215..220, whose mean is the centre
    depth = np.zeros((480, 640), dtype=np.float32)
    depth[215:220, 215:220] = 2.0
    box = np.array([100.0, 100.0, 300.0, 300.0])
    ok, mean = ks.box_center(depth, INTR.fx, INTR.fy, INTR.cx, INTR.cy, box, 0.1, 5.0)
    pts, _ = backproject(depth, INTR, np.array([215.0, 215.0, 220.0, 220.0]))
    assert ok and np.allclose(mean, pts.astype(np.float64).mean(axis=0))
    depth[215:220, 215:220] = 9.0  # beyond the range there: no centre
    assert not ks.box_center(depth, INTR.fx, INTR.fy, INTR.cx, INTR.cy, box, 0.1, 5.0)[0]
    assert not ks.box_center(np.zeros_like(depth), INTR.fx, INTR.fy, INTR.cx, INTR.cy, box, 0.1, 5.0)[0]


@pytest.mark.parametrize("depth_m, status", [(2.0, 0), (9.0, 1), (0.0, 2)])
def test_segment_box_status(depth_m, status):
    # a flat patch filling the box: segmented at 2 m, "beyond the range" at 9 m, "no point" without depth
    depth = np.zeros((480, 640), dtype=np.float32)
    depth[100:200, 100:200] = depth_m
    box = np.array([110.0, 110.0, 190.0, 190.0])
    outer = np.array([102.0, 102.0, 198.0, 198.0])
    res = ks.segment_box(depth, ks.Pinhole(INTR.fx, INTR.fy, INTR.cx, INTR.cy), box, outer, 1, np.zeros(3), 0.0,
                         ks.BoxParams(5.5, 0.5, 0.1, 5.0, 0.05, 0.1, 3, 100000, 0.75, 0.3))
    assert res.status == status
    if status == ks.OK:
        assert res.inside.sum() == 80 * 80 and res.cols.shape[1] == 96 * 96
        assert len(res.scored.scores) == 1 and abs(res.center3d[2] - 2.0) < 1e-6  # one cluster, the patch


def test_non_finite_points_are_refused_or_ignored():
    from semmap_core.segmentation import euclidean_clusters, voxel_downsample

    pts = np.array([[0.0, 0, 0], [np.nan, 0, 0], [0.05, 0, 0]])
    with pytest.raises(ValueError, match="finite"):
        euclidean_clusters(pts, 0.1)
    assert voxel_downsample(pts, 0.1).shape == (1, 3)  # PCL ignores them


def test_links_just_under_the_tolerance_survive_grid_rounding():
    # rounding of (p - lo) / edge once put these two points, 0.2 - 1e-15 apart, two cells apart
    pts = np.array([[-6.884430510559356, 0, 0], [3.7155694894406444, 0, 0], [3.915569489440644, 0, 0]])
    assert ((pts[1] - pts[2]) ** 2).sum() < 0.2 ** 2
    assert kc.components(pts, 0.2).tolist() == [0, 1, 1]
    assert kc.nearest_within(pts[:2], pts[2:], 0.2).tolist() == [1]


def test_range_limit_is_float32_as_before():
    # the array code compared float32 depths and squared norms with Python floats (float32 under
    # NumPy 2's rules); the kernel keeps that, so a depth of exactly float32(max_range) is in range
    depth = np.zeros((5, 5), dtype=np.float32)
    depth[2, 2] = 3.4  # on the optical axis: x = y = 0
    px = np.array([0, 0, 5, 5])
    cols, _, n_far, n_valid = ks.box_cloud(depth, 100.0, 100.0, 2.0, 2.0, px, 1, 3.4, px, np.zeros(3), 0.0)
    z = depth[2:3, 2]
    assert (n_far, n_valid) == (np.count_nonzero(z > 3.4), 1) == (0, 1)
    assert cols.shape[1] == np.count_nonzero(z * z <= 3.4 * 3.4)


def test_plane_counts_equal_the_distance_matrix():
    rng = np.random.default_rng(5)
    pts = rng.uniform(-3, 3, (2000, 3))
    nrm = rng.normal(size=(40, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    c = rng.uniform(-1, 1, 40)
    below, support = ks.plane_counts(pts, nrm, c, 0.05)
    dist = pts @ nrm.T - c
    assert below.tolist() == np.count_nonzero(dist > 0.05, axis=0).tolist()
    assert support.tolist() == np.count_nonzero(np.abs(dist) < 0.05, axis=0).tolist()
    assert support.sum() > 0 and below.sum() > 0



def test_ground_hypothesis_equals_the_array_code():
    # a floor at y = 1.2 (camera frame, y down) under a table top at y = 0.45 that holds more points
    rng = np.random.default_rng(2)
    floor = np.column_stack([rng.uniform(-2, 2, 600), 1.2 + rng.normal(0, 0.01, 600), rng.uniform(1, 5, 600)])
    top = np.column_stack([rng.uniform(-0.5, 0.5, 900), 0.45 + rng.normal(0, 0.01, 900), rng.uniform(1, 2, 900)])
    pts = np.concatenate([floor, top])
    down, cos_tilt, dist, frac = np.array([0.0, 1.0, 0.0]), np.cos(np.radians(35.0)), 0.04, 0.1
    idx = rng.integers(0, len(pts), size=(96, 3))
    tri = pts[idx]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ln = np.linalg.norm(nrm, axis=1)
    ok = ln > 1e-9
    nrm, tri = nrm[ok] / ln[ok, None], tri[ok]
    nrm *= np.sign(nrm @ down)[:, None]
    ok = nrm @ down >= cos_tilt
    nrm, tri = nrm[ok], tri[ok]
    c = (nrm * tri[:, 0]).sum(axis=1)
    below, support = ks.plane_counts(pts, np.ascontiguousarray(nrm), c, dist)
    good = (support >= 0.25 * support.max()) & (support >= frac * len(pts))
    i = np.flatnonzero(good)
    k = i[np.lexsort((-support[i], below[i]))[0]]
    same = good & (np.abs(c - c[k]) < 3 * dist) & (nrm @ nrm[k] > np.cos(np.radians(10.0)))
    k = np.flatnonzero(same)[np.argmax(support[same])]
    found, n, off = ks.ground_hypothesis(pts, idx, down, cos_tilt, dist, frac)
    assert found and np.allclose(n, nrm[k], atol=1e-12) and abs(off - c[k]) < 1e-12
    assert abs(off - 1.2) < 0.05  # the floor, not the better-supported table top
    assert not ks.ground_hypothesis(pts, idx, np.array([1.0, 0.0, 0.0]), cos_tilt, dist, frac)[0]

def test_evidence_voxel_kernels_equal_the_array_code():
    from semmap_core.geometry import voxel_indices, voxel_keys
    rng = np.random.default_rng(9)
    for dtype in (np.float32, np.float64):
        pts = rng.uniform(-40, 40, (3000, 3)).astype(dtype)
        pts[:500] = pts[500:1000]  # repeated voxels
        assert kc.unique_voxel_keys(pts, 0.05).tolist() == np.unique(voxel_keys(pts, 0.05)).tolist()
    keys = np.unique(voxel_keys(rng.uniform(-3, 3, (400, 3)), 0.05))
    counts = rng.integers(1, 30, len(keys))
    lo, hi, cent = mk.supported_voxels(keys, counts, 0.4, 0.05)
    v = voxel_indices(keys[counts >= max(1.0, 0.4 * counts.max())])
    assert 0 < len(v) < len(keys)
    np.testing.assert_array_equal(cent, ((v + 0.5) * 0.05).astype(np.float32))
    np.testing.assert_array_equal(lo, v.min(axis=0) * 0.05)
    np.testing.assert_array_equal(hi, (v.max(axis=0) + 1) * 0.05)


def test_aabb_equals_numpy_min_max_and_keeps_nan():
    rng = np.random.default_rng(11)
    for dtype in (np.float32, np.float64):
        pts = rng.normal(size=(257, 3)).astype(dtype)
        lo, hi = kc.aabb(pts)
        np.testing.assert_array_equal(lo, pts.min(axis=0))
        np.testing.assert_array_equal(hi, pts.max(axis=0))
    pts = np.array([[1.0, 2.0, 3.0], [np.nan, 0.0, 5.0], [0.0, -1.0, 9.0]])
    lo, hi = kc.aabb(pts)
    np.testing.assert_array_equal(lo, pts.min(axis=0))  # NaN in x, as numpy
    np.testing.assert_array_equal(hi, pts.max(axis=0))


def test_window_medians_equal_the_array_code():
    # the array code it replaces: a clipped window gathered by fancy indexing, invalid depth
    # sorted to the end, the lower middle value of the valid ones
    rng = np.random.default_rng(12)
    depth = (rng.uniform(0.2, 5.0, (48, 64)) * (rng.uniform(size=(48, 64)) > 0.6)).astype(np.float32)
    depth[:8, :8] = 0.0  # a corner without valid depth
    depth[20, 20] = np.nan
    u, v = rng.uniform(-3, 70, 300), rng.uniform(-3, 50, 300)
    u[:5], v[:5] = 2.0, 2.0
    half = 2
    ui, vi = np.clip(u.astype(int), 0, 63), np.clip(v.astype(int), 0, 47)
    off = np.arange(-half, half + 1)
    win = depth[np.clip(vi[:, None, None] + off[None, :, None], 0, 47),
                np.clip(ui[:, None, None] + off[None, None, :], 0, 63)].reshape(len(u), -1).astype(np.float64)
    nvalid = (win > 0).sum(axis=1)
    win[~(win > 0)] = np.inf
    win.sort(axis=1)
    want = win[np.arange(len(u)), np.maximum(nvalid - 1, 0) // 2]
    med, has = mk.window_medians(depth, u.astype(np.int64), v.astype(np.int64), half)
    np.testing.assert_array_equal(has, nvalid > 0)
    assert not has[:5].any() and has.sum() > 250
    np.testing.assert_array_equal(med[has], want[has])
    assert np.isinf(med[~has]).all()


def test_seen_behind_equals_the_array_code():
    # the array code it replaces in ObjectMap._depth_evidence: project, floor to pixels, keep those
    # in the image with valid depth at or behind the object's near side, count those seeing past
    rng = np.random.default_rng(13)
    depth = (rng.uniform(0.5, 4.0, (48, 64)) * (rng.uniform(size=(48, 64)) > 0.2)).astype(np.float32)
    pc = np.column_stack([rng.uniform(-2, 2, 400), rng.uniform(-1.5, 1.5, 400), rng.uniform(-0.5, 4.0, 400)])
    fx, fy, cx, cy = 50.0, 50.0, 31.5, 23.5
    for near_z in (0.0, 1.5, 3.0):
        q = pc[pc[:, 2] > 0.1]
        u = np.floor(q[:, 0] / q[:, 2] * fx + cx).astype(np.int64)
        v = np.floor(q[:, 1] / q[:, 2] * fy + cy).astype(np.int64)
        ok = (u >= 0) & (u < 64) & (v >= 0) & (v < 48)
        d = depth[v[ok], u[ok]]
        valid = (d > 0) & (d >= np.float64(near_z) - 0.15)
        z = q[ok, 2][valid]
        want = (int(valid.sum()), int(np.count_nonzero(d[valid] > z + 0.15)),
                int(np.count_nonzero(np.abs(d[valid] - z) <= 0.15)))
        assert mk.seen_behind(pc, depth, fx, fy, cx, cy, 64, 48, near_z, 0.15) == want
        assert want[0] > 20 and 0 < want[1] < want[0] and 0 < want[2] < want[0]
    # an image narrower than the depth array (the intrinsics') counts only its own pixels
    q = pc[pc[:, 2] > 0.1]
    u = np.floor(q[:, 0] / q[:, 2] * fx + cx).astype(np.int64)
    v = np.floor(q[:, 1] / q[:, 2] * fy + cy).astype(np.int64)
    ok = (u >= 0) & (u < 32) & (v >= 0) & (v < 48)
    d = depth[v[ok], u[ok]]
    valid = d > 0
    z = q[ok, 2][valid]
    want = (int(valid.sum()), int(np.count_nonzero(d[valid] > z + 0.15)), int(np.count_nonzero(np.abs(d[valid] - z) <= 0.15)))
    assert mk.seen_behind(pc, depth, fx, fy, cx, cy, 32, 48, 0.0, 0.15) == want


def test_counts_at_equals_a_binary_search():
    rng = np.random.default_rng(14)
    keys = np.unique(rng.integers(0, 5000, 800))
    counts = rng.integers(1, 50, len(keys))
    queries = np.unique(rng.integers(-10, 5100, 600))
    idx = np.minimum(np.searchsorted(keys, queries), len(keys) - 1)
    want = np.where(keys[idx] == queries, counts[idx], 0)
    np.testing.assert_array_equal(mk.counts_at(keys, counts, queries), want)
    assert (want > 0).sum() > 50


def test_first_in_voxels_equals_numpy_unique():
    from semmap_core.geometry import voxel_keys

    rng = np.random.default_rng(15)
    pts = rng.uniform(-3, 3, (900, 3))
    for leaf in (0.1, 0.3, 1.0):
        want = np.sort(np.unique(voxel_keys(pts, leaf), return_index=True)[1])
        np.testing.assert_array_equal(mk.first_in_voxels(pts, leaf), want)


def test_iou_sizes_equals_geometry_iou_of_sizes():
    from semmap_core.geometry import iou_of_sizes

    rng = np.random.default_rng(16)
    sizes = rng.uniform(0.0, 2.0, (500, 3))
    sizes[:20, 1] = 0.0  # empty boxes: union 0 against an empty size
    for size in (rng.uniform(0.1, 2.0, 3), np.array([0.5, 0.0, 0.3])):
        np.testing.assert_array_equal(mk.iou_sizes(sizes, size), iou_of_sizes(sizes, size[None, :]))


def test_common_count_equals_intersect1d():
    rng = np.random.default_rng(17)
    for n, m in ((0, 5), (40, 0), (300, 500), (1000, 30)):
        a, b = np.unique(rng.integers(0, 900, n)), np.unique(rng.integers(0, 900, m))
        assert ks.common_count(a, b) == len(np.intersect1d(a, b, assume_unique=True))
