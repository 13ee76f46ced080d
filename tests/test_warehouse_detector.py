"""The geometric warehouse detector on small scenes rendered here with Open3D's RaycastingScene
(floor + boxes of known class dimensions), so every expected value is known exactly."""
from __future__ import annotations

import numpy as np
import pytest

from semmap_core import classes
from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detector
from semmap_core.detectors.warehouse import (ClassTable, WarehouseDetection, boundaries, covariance,
                                             fill_gaps, fit_ground_plane, fuse_appearance)
from semmap_core.errors import ConfigError
from semmap_core.frame import Detection, Frame, Intrinsics
from semmap_core.geometry import iou_xyxy

INTR = Intrinsics(640, 480, 554.0, 554.0, 320.0, 240.0)


def camera_pose(pos, yaw: float, pitch: float = 0.0) -> np.ndarray:
    """world_from_camera of an OpenCV camera in a z-up world, heading ``yaw``, tilted down by ``pitch``."""
    f = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), -np.sin(pitch)])
    r = np.cross(f, [0.0, 0.0, 1.0])
    r /= np.linalg.norm(r)
    down = np.cross(f, r)
    T = np.eye(4)
    T[:3, :3] = np.stack([r, down, f], 1)
    T[:3, 3] = pos
    return T


def render_scene(boxes, T, intr=INTR, floor=True):
    """Depth (float32 z, 0 = no hit) and instance ids (0 = floor/none, k = boxes[k-1])."""
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    ids = {}
    if floor:
        m = o3d.geometry.TriangleMesh.create_box(60, 60, 0.01)
        m.translate((-30, -30, -0.01))
        ids[scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))] = 0
    for k, (c, s) in enumerate(boxes, start=1):
        m = o3d.geometry.TriangleMesh.create_box(*s)
        m.translate(np.asarray(c, float) - np.asarray(s, float) / 2)
        ids[scene.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(m))] = k
    rays = scene.create_rays_pinhole(o3d.core.Tensor(intr.matrix), o3d.core.Tensor(np.linalg.inv(T)),
                                     intr.width, intr.height)
    ans = scene.cast_rays(rays)
    t = ans["t_hit"].numpy()
    hit = np.isfinite(t)
    r = rays.numpy()
    p = r[..., :3] + r[..., 3:] * np.where(hit, t, 0)[..., None]
    z = ((p.reshape(-1, 3) - T[:3, 3]) @ T[:3, :2 + 1])[:, 2].reshape(t.shape).astype(np.float32)
    z[~hit] = 0
    gid = ans["geometry_ids"].numpy()
    inst = np.zeros(t.shape, np.int32)
    for g, k in ids.items():
        inst[(gid == g) & hit] = k
    return z, inst


def make_frame(boxes, T, index=0, floor=True):
    z, inst = render_scene(boxes, T, floor=floor)
    return Frame(index, index / 10, np.full((*z.shape, 3), 128, np.uint8), z, INTR, T), inst


# pallet (1.2 x 0.8 x 0.144) seen along its long side, a person-sized box, a cardboard box
# (faces kept 2 cm off multiples of 0.1 m so that no face lies on a grid cell boundary)
SCENE = [((3.02, 0.92, 0.072), (0.8, 1.2, 0.144)),
         ((3.52, -0.98, 0.875), (0.5, 0.5, 1.75)),
         ((4.02, 0.02, 0.25), (0.5, 0.5, 0.5))]
SCENE_CLASSES = ["pallet", "person", "cardboard box"]


def inst_box(inst, k):
    vs, us = np.nonzero(inst == k)
    return np.array([us.min(), vs.min(), us.max() + 1, vs.max() + 1], float)


def test_detects_and_classifies_objects_of_a_rendered_scene():
    T = camera_pose([0, 0, 0.5], 0.0)
    frame, inst = make_frame(SCENE, T)
    det = build_detector("warehouse", PipelineConfig())
    out = det.detect(frame)
    assert det.plane is not None and abs(det.plane.d - 0.5) < 0.02
    assert len(out) == 3, [(d.class_name, d.box) for d in out]
    for k, name in enumerate(SCENE_CLASSES, start=1):
        truth = inst_box(inst, k)
        best = max(out, key=lambda d: iou_xyxy(d.box, truth)[0, 0])
        assert iou_xyxy(best.box, truth)[0, 0] > 0.7, (name, best.box, truth)
        assert best.class_name == name
        assert isinstance(best, WarehouseDetection) and best.source == "warehouse"
        assert best.class_scores is not None and int(np.argmax(best.class_scores)) == best.class_id
    person = next(d for d in out if d.class_name == "person")
    assert abs(person.height_m - 1.75) < 0.05
    box = next(d for d in out if d.class_name == "cardboard box")
    assert abs(box.width_m - 0.5) < 0.05 and abs(box.range_m - 3.77) < 0.05
    # contour points lie on the cardboard box's front face, in the camera frame
    world = box.contour @ T[:3, :3].T + T[:3, 3]
    assert np.all(np.abs(world[:, 0] - 3.77) < 0.03) and np.all(np.abs(world[:, 1] - 0.02) <= 0.26)


def test_ground_plane_of_a_tilted_camera_and_height_scan():
    T = camera_pose([0, 0, 0.8], 0.3, pitch=np.radians(5))
    frame, _ = make_frame([((3.0, 1.0, 0.875), (0.5, 0.5, 1.75))], T)
    det = build_detector("warehouse", PipelineConfig())
    out = det.detect(frame)
    n_world = T[:3, :3] @ det.plane.normal
    assert np.allclose(n_world, [0, 0, 1], atol=0.01) and abs(det.plane.d - 0.8) < 0.02
    assert [d.class_name for d in out] == ["person"]
    assert abs(out[0].height_m - 1.75) < 0.06


def test_ransac_prefers_the_floor_over_a_bigger_wall():
    rng = np.random.default_rng(0)
    floor = np.c_[rng.uniform(-2, 2, 500), np.full(500, 0.6), rng.uniform(1, 5, 500)]
    wall = np.c_[rng.uniform(-2, 2, 3000), rng.uniform(-2, 0.6, 3000), np.full(3000, 3.0)]
    plane = fit_ground_plane(np.r_[floor, wall], 0.02, 35.0, rng)
    assert plane is not None and np.allclose(plane.normal, [0, -1, 0], atol=1e-3) and abs(plane.d - 0.6) < 1e-3


def test_boundaries_of_steps_and_of_a_slanted_face():
    s = np.r_[np.full(20, 4.0), np.full(30, 2.0), np.full(25, 3.0), np.full(10, 4.5)]
    assert list(boundaries(s, 4, 0.09, 0.045)) == [0, 20, 50, 75, 85]
    ramp = np.r_[np.full(20, 3.0), 3.0 + 0.03 * np.arange(1, 31), np.full(20, 5.0)]  # slope, then a step
    assert list(boundaries(ramp, 4, 0.09, 0.045)) == [0, 50, 70]
    # one stray empty cone is filled from its neighbour, a wide hole is not
    g = fill_gaps(np.r_[2.0, np.inf, 2.0, np.inf, np.inf, np.inf, 2.0])
    assert g[1] == 2.0 and np.all(np.isinf(g[3:6]))


def test_covariance_grows_at_the_image_border_and_with_range():
    cfg = PipelineConfig().detectors.warehouse
    mid = covariance(np.array([200.0]), np.array([400.0]), np.array([200.0]), np.array([2.0]), 640, cfg)[0]
    left = covariance(np.array([0.0]), np.array([100.0]), np.array([200.0]), np.array([2.0]), 640, cfg)[0]
    top = covariance(np.array([200.0]), np.array([400.0]), np.array([0.0]), np.array([2.0]), 640, cfg)[0]
    far = covariance(np.array([200.0]), np.array([400.0]), np.array([200.0]), np.array([5.0]), 640, cfg)[0]
    assert left[0] > 1.9 * mid[0] and left[1] == mid[1]
    assert top[1] > 1.9 * mid[1] and top[0] == mid[0]
    assert np.all(far > mid)
    assert mid[0] / mid[1] == pytest.approx(5.0)  # eq. 10: 0.5 m_w m_r vs 0.1 m_h m_r


def test_class_table_retrieval_and_unknown():
    table = ClassTable({"pallet": [[1.2, 0.144]], "person": [[0.5, 1.75]], "rack": [[2.7, 3.0]]})
    var = np.tile([0.5, 0.1], (3, 1))
    cid, dist, per_class = table.retrieve(np.array([[1.1, 0.15], [0.55, 1.7], [9.0, 0.2]]), var)
    assert [classes.class_name(c) for c in cid[:2]] == ["pallet", "person"]
    assert dist[0] == pytest.approx(np.sqrt(0.01 / 0.5 + 0.006 ** 2 / 0.1))
    assert dist[2] > PipelineConfig().detectors.warehouse.max_distance
    assert np.isfinite(per_class[0, classes.class_id("rack")])
    with pytest.raises(ConfigError, match="unknown class"):
        ClassTable({"spaceship": [[1.0, 1.0]]})
    with pytest.raises(ConfigError, match="width, height"):
        ClassTable({"pallet": [[1.0]]})


def test_unknown_proposals_only_when_asked():
    wall = [((4.5, 0.0, 0.5), (0.3, 4.4, 1.0))]  # 4.4 m wide, 1 m high: far from every class entry
    T = camera_pose([0, 0, 0.5], 0.0)
    frame, _ = make_frame(wall, T)
    cfg = PipelineConfig()
    assert build_detector("warehouse", cfg).detect(frame) == []
    out = build_detector("warehouse", cfg.with_value("detectors.warehouse.emit_unknown", True)).detect(frame)
    assert [d.class_id for d in out] == [classes.UNKNOWN]


def test_ground_validity_check_and_teach_in_repeat():
    cfg = PipelineConfig().with_value("detectors.warehouse.reteach_after", 3)
    cfg = cfg.with_value("detectors.warehouse.teach_in_frames", 1)
    det = build_detector("warehouse", cfg)
    T = camera_pose([0, 0, 0.5], 0.0)
    good, _ = make_frame(SCENE, T)
    det.detect(good)
    plane = det.plane
    blind, _ = make_frame([], T, floor=False)  # nothing in view: no ground
    blind.depth[:] = 0
    for _ in range(2):
        assert det.detect(blind) == []
    assert det.stats["invalid_ground"] == 2 and det.plane is plane
    det.detect(blind)
    assert det.stats["reteach"] == 1 and det.plane is None
    assert det.detect(blind) == [] and det.stats["no_ground"] == 1
    assert len(det.detect(good)) == 3 and det.plane is not None


def test_yolox_class_is_fused_where_it_covers_the_roi():
    geo = WarehouseDetection(box=np.array([100.0, 100, 200, 300]), score=0.8, class_id=classes.class_id("rack"),
                             source="warehouse")
    other = WarehouseDetection(box=np.array([400.0, 100, 450, 300]), score=0.8,
                               class_id=classes.class_id("pallet"), source="warehouse")
    yolo = Detection(box=np.array([105.0, 95, 205, 290]), score=0.9, class_id=classes.PERSON, source="yolox")
    out = fuse_appearance([geo, other], [yolo], 0.5)
    assert [d.class_name for d in out] == ["person", "pallet"]
    assert isinstance(out[0], WarehouseDetection) and geo.class_name == "rack"
