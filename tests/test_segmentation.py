"""Voxel grid and euclidean clustering against PCL's outputs, and the segmentation stage (eq. 1)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import cdist

from semmap_core.config import SegmentationConfig
from semmap_core.frame import Detection, Frame, Intrinsics
from semmap_core.geometry import backproject, project, transform_points
from semmap_core.segmentation import Segmenter, euclidean_clusters, voxel_downsample
from semmap_core.sources.sevenscenes import SevenScenesSource

INTR = Intrinsics(640, 480, 585.0, 585.0, 320.0, 240.0)


@pytest.fixture(scope="module")
def oracle(shared):
    return json.loads((shared / "oracles" / "pcl_open3d.json").read_text())


def test_voxel_grid_matches_pcl(oracle):
    differs_from_open3d = 0
    for case in oracle["voxel"]:
        got = voxel_downsample(np.array(case["points"]), case["leaf"])
        ref = np.array(case["pcl_voxelgrid_centroids_pcl_order"])
        assert got.shape == ref.shape, (case["input"], case["leaf"])
        np.testing.assert_allclose(got, ref, atol=2e-6)  # PCL accumulates in float32; same order
        o3d = np.array(case["open3d_voxel_down_sample_sorted"])
        if got.shape != o3d.shape or not np.allclose(np.sort(got, axis=0), np.sort(o3d, axis=0), atol=1e-5):
            differs_from_open3d += 1
    assert differs_from_open3d >= 2  # the anchoring difference the oracle was made to show


def _partition(clusters):
    return sorted(tuple(sorted(c)) for c in clusters)


def test_euclidean_clusters_match_pcl(oracle):
    for case in oracle["euclidean_cluster"]:
        got = euclidean_clusters(np.array(case["points"]), case["tolerance"], case["min_size"], case["max_size"])
        ref = case["clusters_pcl_order"]
        assert _partition([g.tolist() for g in got]) == _partition(ref)
        assert [len(g) for g in got] == [len(r) for r in ref]  # largest first, as PCL
        assert all(np.all(np.diff(g) > 0) for g in got)  # indices ascending inside a cluster


def test_clustering_is_strict_less_than():
    pts = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0 - 1e-6, 0, 0]])
    got = _partition([c.tolist() for c in euclidean_clusters(pts, 1.0)])
    assert got == [(0,), (1, 2)]  # |p0 p1| == tol is not linked, |p1 p2| < tol is


def test_clustering_equals_single_linkage_brute_force():
    rng = np.random.default_rng(4)
    pts = rng.uniform(0, 3, size=(400, 3)).astype(np.float32)
    tol = 0.2
    adj = cdist(pts.astype(np.float64), pts.astype(np.float64)) < tol
    n, lab = connected_components(adj, directed=False)
    sizes = np.bincount(lab)
    for lo, hi in [(1, 10**6), (3, 20)]:
        ref = [np.flatnonzero(lab == k).tolist() for k in range(n) if lo <= sizes[k] <= hi]
        got = euclidean_clusters(pts, tol, lo, hi)
        assert _partition([g.tolist() for g in got]) == _partition(ref)
        assert [len(g) for g in got] == sorted((len(r) for r in ref), reverse=True)


def test_clustering_equals_open3d_dbscan_min_points_1():
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(7)
    pts = np.concatenate([rng.normal(c, 0.05, size=(150, 3)) for c in ([0, 0, 1], [0.3, 0, 1], [1, 1, 2])])
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    lab = np.asarray(pc.cluster_dbscan(eps=0.06, min_points=1))
    ref = [np.flatnonzero(lab == k).tolist() for k in np.unique(lab)]
    got = euclidean_clusters(pts, 0.06)
    assert _partition([g.tolist() for g in got]) == _partition(ref)


def _voxel_reference(pts: np.ndarray, leaf: float) -> np.ndarray:
    """Straightforward PCL VoxelGrid: float32 floor(p * (1/leaf)), centroid per voxel, (k, j, i) order."""
    p32 = pts.astype(np.float32)
    ijk = np.floor(p32 * (np.float32(1) / np.float32(leaf))).astype(np.int64)
    groups: dict[tuple, list] = {}
    for key, p in zip(map(tuple, ijk[:, ::-1]), p32.astype(np.float64)):
        groups.setdefault(key, []).append(p)
    return np.array([np.mean(groups[k], axis=0) for k in sorted(groups)], dtype=np.float32)


@pytest.mark.parametrize("leaf,scale", [(0.05, 2.0), (0.37, 5.0), (0.004, 30.0), (1e-4, 5000.0)])
def test_voxel_grid_equals_reference_on_random_points(leaf, scale):
    # the last two cases exceed 2^24 and 2^53 cells: the float64 and the row-ranking fallbacks
    rng = np.random.default_rng(int(leaf * 1e4))
    pts = rng.uniform(-scale, scale, size=(3000, 3))
    pts[1500:] = np.round(pts[1500:] / leaf) * leaf + 0.3 * leaf  # many points sharing voxels
    order = np.argsort(pts[:, 2])  # runs of equal voxels in the input, like image rows
    pts = pts[order]
    np.testing.assert_allclose(voxel_downsample(pts, leaf), _voxel_reference(pts, leaf), rtol=0, atol=2e-6 * scale)


def test_voxel_grid_equals_reference_on_image_ordered_points():
    # a slanted wall seen by the camera: rows of ~15 consecutive pixels share a voxel (long runs)
    v, u = np.mgrid[0:480, 0:640]
    depth = (2.0 + 0.002 * u + 0.001 * v).astype(np.float32)
    pts, _ = backproject(depth, INTR, np.array([100.0, 100.0, 400.0, 250.0]))
    np.testing.assert_allclose(voxel_downsample(pts, 0.05), _voxel_reference(pts, 0.05), rtol=0, atol=2e-6)


def test_voxel_grid_edge_cases():
    assert voxel_downsample(np.zeros((0, 3)), 0.1).shape == (0, 3)
    pts = np.array([[0.05, 0.05, 0.05], [np.nan, 0, 0], [0.06, 0.04, 0.05], [-0.01, 0.0, 0.0]])
    got = voxel_downsample(pts, 0.1)  # the NaN point is ignored; -0.01 falls in voxel -1
    np.testing.assert_allclose(got, [[-0.01, 0.0, 0.0], [0.055, 0.045, 0.05]], atol=1e-7)
    with pytest.raises(ValueError):
        voxel_downsample(pts, 0.0)


# ---- the stage -------------------------------------------------------------------------------------
def _frame(depth: np.ndarray) -> Frame:
    h, w = depth.shape
    return Frame(index=0, timestamp=1.5, rgb=np.zeros((h, w, 3), np.uint8), depth=depth.astype(np.float32),
                 intrinsics=INTR)


def _det(box) -> Detection:
    return Detection(box=np.array(box, float), score=0.9, class_id=56, source="sim")


def test_picks_the_object_not_the_background():
    depth = np.full((480, 640), 4.0, np.float32)  # wall at 4 m
    depth[200:300, 280:360] = 2.0  # object facing the camera at 2 m, box 80 x 100 px
    seg = Segmenter(SegmentationConfig(max_box_pixels=0)).segment(_frame(depth), [_det([260, 180, 380, 320])])
    assert len(seg) == 1
    s = seg[0]
    assert len(s.clusters) == 2 and len(s.scores) == 2
    assert s.chosen == int(np.argmax(s.scores))
    assert abs(s.center[2] - 2.0) < 1e-3
    uv, _ = project(s.center[None], INTR)
    assert np.allclose(uv[0], [319.5, 249.5], atol=5)  # mean of voxel centroids: a few px off
    assert np.all(s.box_min <= s.center) and np.all(s.center <= s.box_max)
    # the box encloses the object's raw points: x from pixel 280 to 359 at 2 m
    assert s.box_min[0] == pytest.approx((280 - 320) / 585 * 2.0, abs=1e-5)
    assert s.box_max[0] == pytest.approx((359 - 320) / 585 * 2.0, abs=1e-5)
    assert abs(s.points[:, 2] - 2.0).max() < 1e-5
    # the object's 80 x 100 px fill 0.48 of the 120 x 140 px box; box_fit projects its voxel
    # centroids, which lie up to half a voxel (~15 px here) inside the object's outline
    assert 0.3 < s.box_fit < 80 * 100 / (120 * 140)



def test_an_hd_frame_is_sampled_like_a_working_width_one():
    # the scene above at 2x the pixels (each pixel 2 x 2, the pinhole scaled alike): the box is
    # sampled every 2nd pixel, so it costs what the 640 px frame does and gives the same segment
    from semmap_core.segmentation import steps

    depth = np.full((480, 640), 4.0, np.float32)
    depth[200:300, 280:360] = 2.0
    hd = np.repeat(np.repeat(depth, 2, axis=0), 2, axis=1)
    intr2 = Intrinsics(1280, 960, 2 * INTR.fx, 2 * INTR.fy, 2 * INTR.cx + 0.5, 2 * INTR.cy + 0.5)
    box = np.array([260.0, 180.0, 380.0, 320.0])
    cfg = SegmentationConfig(max_box_pixels=0)
    s, = Segmenter(cfg).segment(_frame(depth), [_det(box)])
    frame2 = Frame(index=0, timestamp=1.5, rgb=np.zeros((960, 1280, 3), np.uint8), depth=hd, intrinsics=intr2)
    s2, = Segmenter(cfg).segment(frame2, [_det(2 * box)])
    assert steps.box_stride(2 * box, 1280, cfg) == 2 and steps.box_stride(box, 640, cfg) == 1
    assert np.linalg.norm(s2.center - s.center) < 0.01 and s2.chosen == s.chosen
    assert abs(len(s2.points) - len(s.points)) <= 0.1 * len(s.points)
    # working_width 0: every pixel of the HD box (4x the points before the voxel grid)
    assert steps.box_stride(2 * box, 1280, cfg.model_copy(update={"working_width": 0})) == 1


def test_a_config_naming_a_removed_step_loads_with_one_warning(tmp_path, caplog):
    from semmap_core import config

    path = tmp_path / "old.toml"
    path.write_text("[segmentation]\nwall_removal = true\nexplained = 0.8\nvoxel_size = 0.04\n")
    config.pipeline._warned_retired.discard("segmentation.wall_removal")
    with caplog.at_level("WARNING", logger="semmap.config"):
        cfg = config.PipelineConfig.load(path)
        config.PipelineConfig.load(path)
    assert cfg.segmentation.voxel_size == 0.04 and not hasattr(cfg.segmentation, "wall_removal")
    said = [r.getMessage() for r in caplog.records if "segmentation.wall_removal" in r.getMessage()]
    assert len(said) == 1 and "docs/decisions.md" in said[0] and str(path) in said[0]

def test_distance_term_prefers_the_cluster_at_the_box_centre():
    # two equal flat patches at the same depth, one under the box centre (x = 350), one at its edge
    depth = np.zeros((480, 640), np.float32)
    depth[220:260, 330:370] = 2.0
    depth[220:260, 410:450] = 2.0
    s = Segmenter(SegmentationConfig()).segment(_frame(depth), [_det([250, 160, 450, 320])])[0]
    assert len(s.clusters) == 2
    assert s.center[0] == pytest.approx((350 - 320) / 585 * 2.0, abs=0.03)  # the centred patch
    assert s.scores[s.chosen] > min(s.scores)  # equal pixel counts: closeness decided


def test_size_term_and_weight():
    # a small patch at the box centre and a large one at the box edge
    depth = np.zeros((480, 640), np.float32)
    depth[230:250, 340:360] = 2.0
    depth[170:330, 380:450] = 2.0
    box = [250, 160, 450, 320]
    paper = SegmentationConfig(score_weight=0.75, context_margin=0.0, max_box_pixels=0)  # eq. 1 alone, every pixel
    big = Segmenter(paper).segment(_frame(depth), [_det(box)])[0]
    assert big.center[0] > (380 - 320) / 585 * 2.0  # w = 0.75: the cluster holding most pixels
    near = Segmenter(paper.model_copy(update={"score_weight": 0.0})).segment(_frame(depth), [_det(box)])[0]
    assert near.center[0] == pytest.approx((350 - 320) / 585 * 2.0, abs=0.03)  # w = 0: closeness only
    # eq. 1 as read: v = w q_L / q_P + (1 - w) (1 - h_L / h_max), q in pixels
    pts, _ = backproject(depth, INTR, np.array(box, float))
    c3d = backproject(depth, INTR, np.array([340.0, 232.0, 360.0, 248.0]))[0].mean(axis=0)  # 0.1 x box
    h_max = np.linalg.norm(pts.max(axis=0) - pts.min(axis=0))
    q_small, q_big = 20 * 20, 150 * 70  # the big patch's rows 170-319 lie in the box
    assert len(pts) == q_small + q_big
    w = 0.75
    expect = w * q_big / (q_small + q_big) + (1 - w) * (1 - np.linalg.norm(big.center - c3d) / h_max)
    assert max(big.scores) == pytest.approx(expect, abs=1e-6)


def test_drops_boxes_without_depth_or_beyond_range():
    depth = np.zeros((480, 640), np.float32)
    depth[100:140, 100:140] = 7.0  # beyond the 5 m radius
    depth[300:340, 300:340] = 2.0
    seg = Segmenter(SegmentationConfig())
    out = seg.segment(_frame(depth), [_det([90, 90, 150, 150]), _det([400, 10, 500, 60]),
                                      _det([290, 290, 350, 350]), _det([5, 5, 5, 40])])
    assert len(out) == 1 and out[0].detection.box[0] == 290
    from semmap_core.segmentation import Dropped

    assert all(isinstance(d, Dropped) for d in seg.dropped)
    reasons = [d.reason for d in seg.dropped]
    assert len(reasons) == 3
    assert any("max_range" in r for r in reasons) and any("no valid depth" in r for r in reasons)
    assert seg.segment(_frame(depth), []) == []


def test_far_background_cannot_outvote_a_near_object():
    depth = np.full((480, 640), 6.0, np.float32)  # wall beyond the 5 m radius
    depth[200:280, 280:360] = 2.0  # object at the box centre, more than half of the box
    s = Segmenter(SegmentationConfig()).segment(_frame(depth), [_det([270, 190, 370, 290])])
    assert len(s) == 1 and abs(s[0].center[2] - 2.0) < 1e-3 and len(s[0].clusters) == 1
    # when most of the box is beyond the range, so is the detected object: the box is dropped
    # rather than segmented into whatever nearer thing it also holds
    depth[:] = 6.0
    depth[230:250, 310:330] = 2.0
    seg = Segmenter(SegmentationConfig())
    assert seg.segment(_frame(depth), [_det([250, 180, 390, 300])]) == []
    assert "beyond max_range" in seg.dropped[0][1]
    s = Segmenter(SegmentationConfig(far_fraction=1.0)).segment(_frame(depth), [_det([250, 180, 390, 300])])
    assert len(s) == 1 and abs(s[0].center[2] - 2.0) < 1e-3
    # points are cut by the radius, not by depth alone: at 4.9 m depth the box corner is > 5 m away
    # (the paper's cut: no range_margin)
    depth = np.full((480, 640), 4.9, np.float32)
    s = Segmenter(SegmentationConfig(range_margin=0.0)).segment(_frame(depth), [_det([0, 0, 640, 480])])[0]
    lateral = np.sqrt(5.0**2 - 4.9**2)  # 0.995 m, where the full image reaches 2.7 m
    assert -lateral - 1e-4 <= s.box_min[0] < -0.9 and 0.9 < s.box_max[0] <= lateral + 1e-4
    assert np.linalg.norm(s.points, axis=1).max() <= 5.0 + 1e-5


def test_range_margin_keeps_a_long_object_whole_past_the_range_sphere():
    """A couch seen along its length from 4.2 to 5.4 m (its box centre 4.8 m away): with
    range_margin 0.5 (the default) its points are taken up to 5.5 m, so its segment reaches 5.4 m;
    the paper's cut (margin 0) ends it at 5 m. An object whose box centre is beyond max_range is
    dropped either way."""
    depth = np.zeros((480, 640), np.float32)
    depth[200:300, 220:420] = np.linspace(4.2, 5.4, 200, dtype=np.float32)[None, :]  # within 5.5 m of the camera
    couch = Detection(box=np.array([220.0, 200.0, 420.0, 300.0]), score=0.9, class_id=57, source="sim")
    s = Segmenter(SegmentationConfig()).segment(_frame(depth), [couch])
    assert SegmentationConfig().range_margin == 0.5
    assert len(s) == 1 and s[0].box_max[2] == pytest.approx(5.4, abs=0.01)
    cut = Segmenter(SegmentationConfig(range_margin=0.0)).segment(_frame(depth), [couch])
    assert len(cut) == 1 and cut[0].box_max[2] < 5.0
    far = depth + np.float32(0.5)  # box centre 5.3 m away
    seg = Segmenter(SegmentationConfig(range_margin=0.5))
    assert seg.segment(_frame(far), [couch]) == [] and "box centre is beyond max_range" in seg.dropped[0][1]


def test_center_window_falls_back_when_centre_has_no_depth():
    depth = np.zeros((480, 640), np.float32)
    depth[200:300, 250:300] = 2.0  # a ring-free object left of the (empty) box centre
    s = Segmenter(SegmentationConfig()).segment(_frame(depth), [_det([240, 190, 400, 310])])
    assert len(s) == 1 and abs(s[0].center[2] - 2.0) < 1e-3


def test_non_finite_depth_does_not_break_a_box():
    depth = np.zeros((480, 640), np.float32)
    depth[200:260, 300:340] = 2.0
    depth[230:232, 318:322] = np.inf  # right at the box centre
    s = Segmenter(SegmentationConfig()).segment(_frame(depth), [_det([290, 190, 350, 270])])
    assert len(s) == 1 and np.isfinite(s[0].center).all() and abs(s[0].center[2] - 2.0) < 1e-3


def test_real_kitchen_frame(shared):
    frame = SevenScenesSource(str(shared / "data" / "7scenes-redkitchen")).read(0)
    box = [180.0, 200.0, 460.0, 470.0]
    s = Segmenter(SegmentationConfig()).segment(frame, [_det(box)])
    assert len(s) == 1
    s = s[0]
    uv, z = project(s.center[None], INTR)
    assert box[0] <= uv[0, 0] <= box[2] and box[1] <= uv[0, 1] <= box[3] and 0.3 < z[0] < 5.0
    assert np.all(s.box_min <= s.center + 1e-6) and np.all(s.center <= s.box_max + 1e-6)
    assert np.all(np.diff(s.points, axis=0).any(axis=1))  # voxel centroids, no duplicates


def test_core_stages_benchmark_runs_quick(shared):
    from semmap_app.benchmarks import run_area

    figs = {f.name: f for f in run_area("core_stages", quick=True)}
    ratio = figs["segmentation speed-up vs Open3D (ratio of medians)"]
    assert np.isfinite(ratio.value) and ratio.value > 0
    assert figs["sort update_arrays per frame (first pass) median"].value > 0
    assert "7-Scenes" in figs["segmentation voxel+cluster per box (ours, PCL semantics) median"].note


# ---- supporting-plane removal ------------------------------------------------------------------------
def _pose(height: float, pitch_deg: float, roll_deg: float = 0.0) -> np.ndarray:
    """world_from_camera: world z up, floor z = 0, camera at ``height`` looking along +x, pitched down."""
    p = np.radians(pitch_deg)
    z = np.array([np.cos(p), 0.0, -np.sin(p)])
    x = np.array([0.0, -1.0, 0.0])
    y = np.cross(z, x)
    r = np.radians(roll_deg)  # roll about the optical axis
    x, y = np.cos(r) * x + np.sin(r) * y, -np.sin(r) * x + np.cos(r) * y
    T = np.eye(4)
    T[:3, :3] = np.stack([x, y, z], axis=1)
    T[:3, 3] = [0.0, 0.0, height]
    return T


def _render(T: np.ndarray, front_x: float = 2.5, half_y: float = 0.3, top: float = 0.8) -> np.ndarray:
    """Depth of a floor (z = 0) and an object's front face (x = front_x, |y| < half_y, z < top)."""
    h, w = INTR.height, INTR.width
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    d = np.stack([(uu - INTR.cx) / INTR.fx, (vv - INTR.cy) / INTR.fy, np.ones_like(uu)], axis=-1)  # z = 1
    dw = d @ T[:3, :3].T
    o = T[:3, 3]
    depth = np.zeros((h, w))
    with np.errstate(divide="ignore", invalid="ignore"):
        t_floor = -o[2] / dw[..., 2]
        t_face = (front_x - o[0]) / dw[..., 0]
    hit = o + t_face[..., None] * dw
    face = (t_face > 0) & (np.abs(hit[..., 1]) < half_y) & (hit[..., 2] > 0) & (hit[..., 2] < top)
    floor = (t_floor > 0) & ~face
    depth[floor] = t_floor[floor]
    depth[face] = t_face[face]
    depth[depth > 8] = 0
    return depth.astype(np.float32)


def _posed_frame(T: np.ndarray) -> Frame:
    return Frame(index=3, timestamp=0.1, rgb=np.zeros((480, 640, 3), np.uint8), depth=_render(T),
                 intrinsics=INTR, world_from_camera=T)


def _object_box(T: np.ndarray) -> list[float]:
    """The object's 2D box, grown by 40 px so that it holds floor on three sides."""
    corners = np.array([[2.5, y, z] for y in (-0.3, 0.3) for z in (0.0, 0.8)])
    pc = (corners - T[:3, 3]) @ T[:3, :3]
    uv, _ = project(pc, INTR)
    return [uv[:, 0].min() - 40, uv[:, 1].min() - 40, uv[:, 0].max() + 40, uv[:, 1].max() + 40]


@pytest.mark.parametrize("axis", ["camera", "+z"])
def test_floor_in_the_box_is_removed_before_clustering(axis):
    T = _pose(1.2, 20.0)
    frame = _posed_frame(T)
    det = _det(_object_box(T))
    seg = Segmenter(SegmentationConfig(ground_axis=axis))
    s = seg.segment(frame, [det])[0]
    n, c = seg.ground
    assert n @ (T[:3, :3].T @ np.array([0, 0, -1.0])) > 0.999 and c == pytest.approx(1.2, abs=0.01)
    world = s.points @ T[:3, :3].T + T[:3, 3]
    assert world[:, 2].min() > 0.03  # no floor left in the chosen cluster
    assert np.allclose(world[:, 0], 2.5, atol=0.03)  # only the object's face
    centre = T[:3, :3] @ s.center + T[:3, 3]
    assert abs(centre[1]) < 0.05 and abs(centre[2] - 0.4) < 0.08
    # without the removal the floor joins the face into one cluster that reaches the floor
    off = Segmenter(SegmentationConfig(ground_removal=False)).segment(frame, [det])[0]
    world_off = off.points @ T[:3, :3].T + T[:3, 3]
    assert world_off[:, 2].min() < 0.02 and world_off[:, 0].min() < 2.3


def test_ground_plane_is_the_lowest_supported_plane_not_the_largest():
    rng = np.random.default_rng(0)
    down = np.array([0.0, 1.0, 0.0])  # camera frame, upright camera: y points down
    floor = np.column_stack([rng.uniform(-2, 2, 300), np.full(300, 1.2), rng.uniform(1, 4, 300)])
    table = np.column_stack([rng.uniform(-1, 1, 900), np.full(900, 0.45), rng.uniform(1, 2, 900)])
    wall = np.column_stack([rng.uniform(-2, 2, 600), rng.uniform(-1, 1.2, 600), np.full(600, 4.0)])
    pts = np.vstack([floor, table, wall]) + rng.normal(0, 0.005, (1800, 3))
    from semmap_core.segmentation import fit_ground_plane
    n, c = fit_ground_plane(pts, down, 35.0, 0.04, 0.05, seed=1)
    assert n @ down > 0.999 and c == pytest.approx(1.2, abs=0.01)
    # no horizontal plane with enough support: none
    assert fit_ground_plane(wall, down, 35.0, 0.04, 0.05) is None


def test_rolled_camera_needs_the_world_up_axis():
    # camera rolled by 90 degrees: its image-down axis is horizontal, so "camera" finds no floor
    # within the tilt limit, while the pose's world up (+z) still gives it
    T = _pose(1.2, 20.0, roll_deg=90.0)
    frame = _posed_frame(T)
    cam = Segmenter(SegmentationConfig(ground_axis="camera"))
    assert cam.ground_plane(frame) is None
    n, c = Segmenter(SegmentationConfig(ground_axis="+z")).ground_plane(frame)
    assert n @ (T[:3, :3].T @ np.array([0, 0, -1.0])) > 0.999 and c == pytest.approx(1.2, abs=0.01)


# ---- scenes of boxes: floor tracking, context ring, one cluster one object, table trim ------------
def _raycast(T: np.ndarray, boxes: list[tuple]) -> tuple[np.ndarray, np.ndarray]:
    """Depth (z, metres) and box index per pixel of world AABBs ``(lo, hi)`` seen from pose T."""
    h, w = INTR.height, INTR.width
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    d = np.stack([(uu - INTR.cx) / INTR.fx, (vv - INTR.cy) / INTR.fy, np.ones_like(uu)], axis=-1) @ T[:3, :3].T
    o = T[:3, 3]
    best = np.full((h, w), np.inf)
    which = np.full((h, w), -1)
    with np.errstate(divide="ignore", invalid="ignore"):
        for i, (lo, hi) in enumerate(boxes):
            t0 = (np.asarray(lo, float) - o) / d
            t1 = (np.asarray(hi, float) - o) / d
            near = np.nanmax(np.minimum(t0, t1), axis=-1)
            far = np.nanmin(np.maximum(t0, t1), axis=-1)
            hit = (far >= near) & (near > 0) & (near < best)
            best[hit], which[hit] = near[hit], i
    depth = np.where(np.isfinite(best), best, 0.0)  # t along a ray of unit z = depth
    return depth.astype(np.float32), which


FLOOR = ((-10.0, -10.0, -0.1), (10.0, 10.0, 0.0))
TABLE_TOP = ((1.6, -1.0, 0.72), (2.6, 1.0, 0.75))
CUP = ((1.95, -0.05, 0.75), (2.05, 0.05, 0.87))


def _box_of(which: np.ndarray, i: int) -> list[float]:
    vs, us = np.nonzero(which == i)
    return [float(us.min()), float(vs.min()), float(us.max() + 1), float(vs.max() + 1)]


def _scene_frame(T: np.ndarray, boxes: list[tuple], index: int = 0) -> tuple[Frame, np.ndarray]:
    depth, which = _raycast(T, boxes)
    return Frame(index=index, timestamp=0.1 * index, rgb=np.zeros((480, 640, 3), np.uint8), depth=depth,
                 intrinsics=INTR, world_from_camera=T), which


def test_floor_is_kept_when_a_frame_shows_only_a_table_top():
    seg = Segmenter(SegmentationConfig())
    T = _pose(1.2, 30.0)
    first, _ = _scene_frame(T, [FLOOR], 0)
    n, c = seg.ground_plane(first)
    assert c == pytest.approx(1.2, abs=0.01)  # camera height above the floor
    # close over a wide table: no floor in view, the lowest well-supported plane is the top
    near, _ = _scene_frame(T, [FLOOR, ((0.0, -3.0, 0.72), (5.0, 3.0, 0.75))], 1)
    alone = Segmenter(SegmentationConfig()).ground_plane(near)
    assert alone[1] == pytest.approx(1.2 - 0.75, abs=0.01)  # on its own the top passes for the floor
    n, c = seg.ground_plane(near)
    assert c == pytest.approx(1.2, abs=0.01)  # the tracked floor is used instead
    # and without a pose each frame stands alone
    posefree = Frame(index=2, timestamp=0.2, rgb=near.rgb, depth=near.depth, intrinsics=INTR)
    assert seg.ground_plane(posefree)[1] == pytest.approx(0.45, abs=0.01)


def test_context_ring_prefers_the_object_to_a_surface_that_carries_on():
    # a box on the floor in front of a wide wall; the detector's box is tight around the object,
    # the wall fills the rest of it and carries on past it
    T = _pose(1.0, 0.0)
    wall = ((3.0, -5.0, 0.0), (3.1, 5.0, 3.0))
    obj = ((2.0, -0.25, 0.0), (2.4, 0.25, 0.5))
    frame, which = _scene_frame(T, [FLOOR, wall, obj])
    x0, y0, x1, y1 = _box_of(which, 2)
    gx, gy = 0.2 * (x1 - x0), 0.8 * (y1 - y0)
    box = np.array([x0 - gx, y0 - gy, x1 + gx, y1])  # larger than the object: wall above and beside it
    det = Detection(box=box, score=0.9, class_id=58, source="sim")  # potted plant (not floor furniture)
    paper = Segmenter(SegmentationConfig(context_margin=0.0, max_box_pixels=0)).segment(frame, [det])[0]
    s = Segmenter(SegmentationConfig(max_box_pixels=0)).segment(frame, [det])[0]
    assert paper.center[2] > 2.9  # eq. 1 alone: the wall holds most of the box's pixels
    assert s.center[2] < 2.5 and s.continuation < 0.2  # with the ring: the object
    # the ring costs the wall (which carries on all round) the full penalty, the object nothing
    assert len(s.scores) == len(paper.scores) == 2
    wall = paper.chosen
    assert s.scores[wall] == pytest.approx(paper.scores[wall] - 0.3, abs=0.02)
    assert s.scores[1 - wall] == pytest.approx(paper.scores[1 - wall], abs=1e-9)


def test_pixel_grid_sampling_keeps_the_segments_quality():
    """Sampling large boxes on a pixel grid (the default) against every pixel, on simulated frames,
    detection by detection: the grid segments nearly every box the full cloud does, and the
    sampled boxes' segment centres stay near the full cloud's distance from the true centres.
    Measured here (seed 2, every 10th of 300 frames at 320x240, 2,048 px): 131 boxes segmented
    both ways, on the 66 sampled ones a median error of 0.220 m full and 0.257 m grid (boxes
    often hold clusters of nearly equal score, and the grid moves which one wins); the map's
    evidence box, not one segment's centre, is what the position bars measure."""
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors import build_detectors
    from semmap_core.geometry import iou_xyxy
    from semmap_core.recording import open_source

    from semmap_core.detectors.simulated import with_old_models

    # The old detector on the original office: the boxes these figures were measured on.
    src = open_source("sim://office?seed=2&frames=300&size=320x240&layout=fixed")
    det = build_detectors("sim", with_old_models(PipelineConfig()))[0]
    # (trim_above_top off: it moves table segments by which 2 cm band holds the most points, and
    # that band is what the grid changes most; this test is about the clusters)
    full = Segmenter(SegmentationConfig(max_box_pixels=0, trim_above_top=False))
    grid = Segmenter(SegmentationConfig(max_box_pixels=2048, trim_above_top=False))
    errs: dict[tuple[int, int], dict[str, float]] = {}  # (frame, detection) -> segment centre error per mode
    sampled: set[tuple[int, int]] = set()
    for k, frame in enumerate(src):
        if k % 10:
            continue
        tr, T = frame.truth, frame.world_from_camera
        ids = list(tr.boxes)
        tboxes = np.array([tr.boxes[i] for i in ids])
        dets = det.detect(frame)
        index = {id(d): j for j, d in enumerate(dets)}  # the detections live while this frame's loop runs
        for name, seg in (("full", full), ("grid", grid)):
            for s in seg.segment(frame, dets):
                iou = iou_xyxy(s.detection.box, tboxes)[0]
                if iou.max() < 0.5:
                    continue
                r = int(np.flatnonzero(tr.ids == ids[int(iou.argmax())])[0])
                err = np.linalg.norm(T[:3, :3] @ s.center + T[:3, 3] - tr.centers[r])
                key = (k, index[id(s.detection)])
                errs.setdefault(key, {})[name] = err
                if s.detection.area > 2 * 2048:
                    sampled.add(key)
    src.close()
    both = [k for k, v in errs.items() if len(v) == 2]
    assert len(both) >= 100 and len(both) >= 0.9 * sum("full" in v for v in errs.values())
    big = [k for k in both if k in sampled]
    assert len(big) >= 40
    full_med = np.median([errs[k]["full"] for k in big])
    grid_med = np.median([errs[k]["grid"] for k in big])
    assert grid_med <= full_med + 0.06, (grid_med, full_med)


def _chair_before_table():
    """A chair-like box in front of a wide table top: (pose, frame, chair detection, table
    detection); the table's box is the union of both objects' pixels, so it holds the chair."""
    T = _pose(1.2, 20.0)
    chair_box = ((2.0, -0.3, 0.0), (2.3, 0.3, 0.9))
    table_top = ((2.4, -1.2, 0.7), (3.4, 1.2, 0.75))
    frame, which = _scene_frame(T, [FLOOR, chair_box, table_top])
    a, b = _box_of(which, 1), _box_of(which, 2)
    chair = Detection(box=np.array(a), score=0.9, class_id=56, source="sim")
    table = Detection(box=np.array([min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]),
                      score=0.9, class_id=60, source="sim")
    return T, frame, chair, table


def test_one_cluster_one_object():
    # a chair-like box in front of a wide table top; the table's box holds the chair, which wins
    # eq. 1 in both boxes: the table's detection (whose box fits that cluster worse) is dropped
    _, frame, chair, table = _chair_before_table()
    # (trim_above_top off: the table's segment here is the chair, whose top the trim would cut)
    both = Segmenter(SegmentationConfig(exclusive=False, trim_above_top=False)).segment(frame, [chair, table])
    assert len(both) == 2 and np.linalg.norm(both[0].center - both[1].center) < 0.05  # the chair twice
    seg = Segmenter(SegmentationConfig(trim_above_top=False))
    out = seg.segment(frame, [table, chair])
    assert [s.detection.class_id for s in out] == [56]
    assert seg.dropped[0][0] is table and "better-fitting" in seg.dropped[0][1]
    # two boxes of one object (two classes, nearly the same box) are both kept
    couch = Detection(box=np.asarray(chair.box) + [2, 0, -2, 0], score=0.5, class_id=57, source="sim")
    assert len(Segmenter(SegmentationConfig()).segment(frame, [chair, couch])) == 2


def test_a_tilted_first_floor_is_replaced_by_consistent_fits():
    seg = Segmenter(SegmentationConfig())
    T = _pose(1.2, 20.0)
    R, t = T[:3, :3], T[:3, 3]
    down_w = np.array([0.0, 0.0, -1.0])

    def plane(n_world, height):  # camera-frame (n, c) of the plane n_w . p = c_w through z = height
        n_world = n_world / np.linalg.norm(n_world)
        c_w = float(n_world @ np.array([t[0], t[1], height]))
        return R.T @ n_world, c_w - n_world @ t

    tilted = down_w + np.array([np.tan(np.radians(10.0)), 0.0, 0.0])
    seg.floor.update(plane(tilted, 0.0), T, seg.cfg)  # the first fit is 10 degrees off
    true = plane(down_w, 0.0)
    for k in range(4):  # refused for their tilt: the known (tilted) floor is returned
        n, _ = seg.floor.update(true, T, seg.cfg)
        assert (R @ n) @ down_w < np.cos(np.radians(8.0))
    n, c = seg.floor.update(true, T, seg.cfg)  # the fifth consistent fit replaces it
    assert (R @ n) @ down_w > np.cos(np.radians(0.5)) and c == pytest.approx(1.2, abs=1e-6)
    # table tops (higher than the floor by more than floor_jump) never replace it, however many
    for k in range(10):
        n, c = seg.floor.update(plane(down_w, 0.75), T, seg.cfg)
        assert c == pytest.approx(1.2, abs=1e-6)


def test_what_stands_on_a_table_is_trimmed_from_its_segment():
    # a 0.75 m table with a 0.3 m box on its top: with the trim the segment ends at the top
    T = _pose(1.6, 30.0)
    top = ((2.4, -0.7, 0.71), (3.2, 0.7, 0.75))
    legs = [((x, y, 0.0), (x + 0.06, y + 0.06, 0.71)) for x in (2.45, 3.09) for y in (-0.65, 0.59)]
    box_on_top = ((2.7, -0.15, 0.75), (2.95, 0.15, 1.05))
    frame, which = _scene_frame(T, [FLOOR, top, *legs, box_on_top])
    b = np.array(_box_of(which, 1), dtype=float)
    for k in range(2, 7):  # the table's detection covers its legs and the box on it
        bk = _box_of(which, k)
        b = np.array([min(b[0], bk[0]), min(b[1], bk[1]), max(b[2], bk[2]), max(b[3], bk[3])], dtype=float)
    det = Detection(box=b, score=0.9, class_id=60, source="t")  # dining table
    tops = {}
    for trim in (False, True):
        s, = Segmenter(SegmentationConfig(ground_axis="+z", trim_above_top=trim)).segment(frame, [det])
        tops[trim] = transform_points(T, s.points)[:, 2].max()
    assert tops[False] > 1.0 and tops[True] < 0.8, tops


def _touching_scene():
    # a couch-like block and a plant-like block 2.5 cm apart (linked into one cluster at the 0.1 m
    # tolerance), each with its detector box a little larger than its pixels, so the boxes overlap
    T = _pose(1.2, 20.0)
    couch_blk = ((2.5, -1.2, 0.0), (3.3, -0.025, 0.85))
    plant_blk = ((2.6, 0.0, 0.0), (3.1, 0.5, 0.85))
    frame, which = _scene_frame(T, [FLOOR, couch_blk, plant_blk])
    grow = np.array([-30.0, -12.0, 30.0, 12.0])
    couch = Detection(box=np.array(_box_of(which, 1)) + grow, score=0.9, class_id=57, source="sim")
    plant = Detection(box=np.array(_box_of(which, 2)) + grow, score=0.9, class_id=58, source="sim")
    return T, frame, couch, plant


def test_two_touching_objects_each_keep_their_own_points():
    T, frame, couch, plant = _touching_scene()

    def world_y(cfg):
        out = {s.detection.class_id: s for s in Segmenter(cfg).segment(frame, [couch, plant])}
        assert sorted(out) == [57, 58]
        return {c: (T[:3, :3] @ np.asarray(s.points, float).T).T[:, 1] + T[1, 3] for c, s in out.items()}

    base = SegmentationConfig(split_touching=False, exclusive=False)
    linked = world_y(base)
    assert np.mean(linked[58] < -0.02) > 0.15  # the plant's segment took a strip of the couch
    split = world_y(base.model_copy(update={"split_touching": True}))
    assert np.mean(split[58] < -0.02) < 0.02 and split[57].max() < 0.0  # each its own side of the gap
    assert len(split[58]) > 0.8 * np.count_nonzero(linked[58] > -0.0125)  # the plant kept its own points


def test_the_split_runs_before_exclusive_so_both_touching_objects_keep_a_segment():
    # a low block (a seat) in front of a taller one, touching it: both boxes hold one linked cluster,
    # so exclusive alone gives it to one detection and drops the other; parted first, both stay
    T = _pose(1.2, 20.0)
    front, back = ((2.5, -0.25, 0.0), (3.0, 0.25, 0.5)), ((3.025, -0.05, 0.0), (3.525, 0.45, 0.9))
    frame, which = _scene_frame(T, [FLOOR, front, back])
    grow = np.array([-8.0, -8.0, 8.0, 8.0])
    dets = [Detection(box=np.array(_box_of(which, k)) + grow, score=0.9, class_id=56, source="sim") for k in (1, 2)]
    alone = Segmenter(SegmentationConfig(split_touching=False))
    assert len(alone.segment(frame, dets)) == 1 and len(alone.dropped) == 1
    both = Segmenter(SegmentationConfig()).segment(frame, dets)
    assert len(both) == 2
    far = [transform_points(T, np.asarray(s.points, float))[:, 0] for s in both]
    assert min(np.mean(x > 3.01) for x in far) < 0.05 < max(np.mean(x > 3.01) for x in far)  # one each side
