"""Map layers on small data built here: the semantic grid's end-point update and entropy
inference, its export, the TSDF obstacle layer (with dynamic pixels left out) and MapLayers."""
from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from semmap_core import classes
from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detector
from semmap_core.frame import Detection, Segment
from semmap_core.layers import MapLayers, SemanticGrid, label_accuracy
from semmap_core.layers.semantic_grid import normalised_entropy
from semmap_core.results import FrameResult

from test_warehouse_detector import SCENE, camera_pose, make_frame  # noqa: E402  (tests/ is on sys.path)

PALLET, RACK, BOX = (classes.class_id(n) for n in ("pallet", "rack", "cardboard box"))


def grid_cfg(**kw):
    cfg = PipelineConfig().layers.grid.model_copy(update={"enabled": True, "resolution": 0.1})
    return cfg.model_copy(update=kw)


def one_hot(c, other=None, share=0.0):
    p = np.zeros(classes.NUM_CLASSES, np.float32)
    p[c] = 1 - share
    if other is not None:
        p[other] = share
    return p


def cell_points(i, j, n, z=(0.0, 1.0), res=0.1):
    rng = np.random.default_rng(i * 1000 + j)
    # heights spread evenly over z, ends included, so a cell's top and bottom are exactly z
    return np.c_[(i + rng.uniform(0.1, 0.9, n)) * res, (j + rng.uniform(0.1, 0.9, n)) * res,
                 np.linspace(z[0], z[1], n)]


def test_end_point_update_and_eq23_distribution():
    g = SemanticGrid(grid_cfg(prior_weight=1.0))
    g.add_points(cell_points(3, -2, 6), one_hot(RACK))
    g.add_points(cell_points(3, -2, 2), one_hot(PALLET))
    g.add_points(np.array([[0.05, 0.05, 0.0], [np.nan, 0, 0]]), one_hot(BOX))  # NaN points are dropped
    assert len(g) == 2 and g.points_added == 9
    p = g.distributions()[g._row[(3, -2)]]
    K = classes.NUM_CLASSES
    assert p[RACK] == pytest.approx((6 + 1 / K) / 9) and p[PALLET] == pytest.approx((2 + 1 / K) / 9)
    assert g.labels(use_inference=False)[(3, -2)] == RACK
    assert normalised_entropy(np.full((1, K), 1 / K))[0] == pytest.approx(1.0)


def test_entropy_cases_confident_surface_and_unknown():
    g = SemanticGrid(grid_cfg(entropy_low=0.12, entropy_high=0.5, neighbourhood=1, height_tolerance=0.2))
    for i in range(5):  # a rack front, confident cells
        g.add_points(cell_points(i, 0, 40, (0.0, 3.0)), one_hot(RACK))
    g.add_points(cell_points(2, 1, 3, (0.0, 3.0)), one_hot(PALLET, RACK, 0.45))  # unsure, same surface
    g.add_points(cell_points(2, -1, 3, (0.0, 0.15)), one_hot(PALLET, RACK, 0.45))  # unsure, lower surface
    g.add_points(cell_points(9, 9, 1), np.full(classes.NUM_CLASSES, 1 / classes.NUM_CLASSES, np.float32))
    inf = g.infer()
    by = {tuple(ij): (lab, h, case) for ij, lab, h, case in zip(inf["ij"].tolist(), inf["label"], inf["entropy"],
                                                               inf["case"])}
    assert by[(0, 0)][0] == RACK and by[(0, 0)][2] == 0 and by[(0, 0)][1] < 0.12
    assert by[(2, 1)][2] == 1 and by[(2, 1)][0] == RACK  # the rack's surface outvotes it
    # a pallet cell at the rack's foot but on another surface (height constraint) keeps its own evidence
    assert by[(2, -1)][2] == 1 and by[(2, -1)][0] == PALLET
    assert by[(9, 9)][0] == classes.UNKNOWN and by[(9, 9)][2] == 2
    before = g.labels(use_inference=False)
    assert before[(2, 1)] == PALLET and before[(9, 9)] != classes.UNKNOWN
    truth = {(i, 0): RACK for i in range(5)} | {(2, 1): RACK, (2, -1): PALLET, (7, 7): BOX}
    acc = label_accuracy(g.labels(), truth)
    assert acc["cells"] == 7 and acc["accuracy"] == 1.0 and acc["map_cells"] == 8
    assert label_accuracy(before, truth)["accuracy"] == pytest.approx(6 / 7)


def test_grid_export_png_and_json_legend(tmp_path):
    import cv2

    g = SemanticGrid(grid_cfg())
    g.add_points(cell_points(0, 0, 20), one_hot(RACK))
    g.add_points(cell_points(4, 2, 20), one_hot(PALLET))
    png, js = g.export(tmp_path / "grid")
    img = cv2.imread(str(png))[:, :, ::-1]
    doc = json.loads(js.read_text())
    assert img.shape == (3, 5, 3)
    assert tuple(img[2, 0]) == classes.class_color(RACK) and tuple(img[0, 4]) == classes.class_color(PALLET)
    assert doc["legend"] == {"pallet": list(classes.class_color(PALLET)), "rack": list(classes.class_color(RACK))}
    assert doc["image_origin_cell"] == [0, 0] and doc["resolution"] == 0.1
    cells = {(c[0], c[1]): (c[2], c[3]) for c in doc["cells"]}
    assert cells[(4, 2)][0] == "pallet" and 0 <= cells[(4, 2)][1] < 0.2


def _result(frame, tracked=(), segments=(), detections=None):
    return FrameResult(frame=frame, detections=detections or {}, fused=list(tracked), tracked=list(tracked),
                       segments=list(segments), objects=[], deleted=[], timings_ms={})


def _segment(frame, inst, k, cid, dynamic):
    from semmap_core.geometry import backproject

    vs, us = np.nonzero(inst == k)
    box = np.array([us.min(), vs.min(), us.max() + 1, vs.max() + 1], float)
    det = Detection(box=box, score=0.9, class_id=cid, source="sim", dynamic=dynamic)
    pts, pix = backproject(frame.depth, frame.intrinsics, box)
    pts = pts[inst.ravel()[pix] == k]
    return det, Segment(det, pts.mean(0), pts.min(0), pts.max(0), pts)


def test_tsdf_obstacles_and_dynamic_pixels_left_out(tmp_path):
    import open3d as o3d

    cfg = PipelineConfig().with_value("layers.obstacles.enabled", True).with_value("layers.obstacles.log_every", 2)
    person_box = SCENE[1]
    lo, hi = np.array(person_box[0]) - np.array(person_box[1]) / 2, np.array(person_box[0]) + np.array(person_box[1]) / 2

    def run(exclude):
        layers = MapLayers(cfg.with_value("layers.obstacles.exclude_dynamic", exclude))
        out = None
        for k, yaw in enumerate((0.0, 0.1)):
            frame, inst = make_frame(SCENE, camera_pose([0, 0, 0.5], yaw), index=k)
            det, seg = _segment(frame, inst, 2, classes.PERSON, dynamic=True)
            out = layers.update(_result(frame, [det], [seg]))
        return layers, out

    layers, out = run(exclude=True)
    pts = out["obstacles"]["points"]
    assert out["obstacles"]["frames"] == 2 and len(pts) > 1000 and out["obstacles"]["masked_pixels"] > 0
    # the surfaces are where they were rendered: the floor (z = 0) or a box face
    inside = lambda p, b, m: np.all((p >= b[0] - m) & (p <= b[1] + m), axis=1)  # noqa: E731
    boxes = [(np.array(c) - np.array(s) / 2, np.array(c) + np.array(s) / 2) for c, s in SCENE]
    on_surface = (np.abs(pts[:, 2]) < 0.06) | np.any([inside(pts, b, 0.06) for b in boxes], axis=0)
    assert on_surface.mean() > 0.98
    above = lo + [0, 0, 0.1]  # the floor under the person's footprint edge is fine
    assert not inside(pts, (above, hi), 0.02).any()  # the dynamic person is not in the map
    _, kept = run(exclude=False)
    assert inside(kept["obstacles"]["points"], (above, hi), 0.02).sum() > 50
    ply = layers.export_mesh(tmp_path / "obstacles.ply")
    mesh = o3d.io.read_triangle_mesh(str(ply))
    assert len(mesh.triangles) > 500
    snap = copy.deepcopy(layers)  # snapshots for replay copy the voxel grid
    assert len(snap.obstacles.points()[0]) == len(layers.obstacles.points()[0])


def test_map_layers_grid_from_segments_and_range_scan(tmp_path):
    cfg = PipelineConfig().with_value("layers.grid.enabled", True).with_value("layers.grid.log_every", 1)
    cfg = cfg.with_value("layers.grid.resolution", 0.1).with_value("layers.grid.unconfirmed_weight", 1.0)
    cfg = cfg.with_value("layers.grid.sources", "both")
    layers = MapLayers(cfg)
    det_geo = build_detector("warehouse", cfg)
    T = camera_pose([0, 0, 0.5], 0.0)
    frame, inst = make_frame(SCENE, T)
    geo = det_geo.detect(frame)
    det, seg = _segment(frame, inst, 1, PALLET, dynamic=False)
    pdet, pseg = _segment(frame, inst, 2, classes.PERSON, dynamic=True)
    out = layers.update(_result(frame, [det, pdet], [seg, pseg], {"warehouse": geo}))
    grid = out["grid"]
    labels = layers.grid.labels()
    assert out["stats"]["grid_cells"] == grid["cells"] == len(labels) > 10
    # the pallet's cells (segment + range scan) and the cardboard box's (range scan only) are labelled,
    # the dynamic person (segment) and the geometric "person" (a dynamic class) are not mapped
    res = 0.1
    cell_class = {}
    for (c, s), name in zip(SCENE, ("pallet", "person", "cardboard box")):
        lo = np.floor((np.array(c[:2]) - np.array(s[:2]) / 2) / res).astype(int)
        hi = np.floor((np.array(c[:2]) + np.array(s[:2]) / 2) / res).astype(int)
        for i in range(lo[0], hi[0] + 1):
            for j in range(lo[1], hi[1] + 1):
                cell_class[(i, j)] = classes.class_id(name)
    acc = label_accuracy(labels, {k: v for k, v in cell_class.items() if v != classes.PERSON})
    assert acc["accuracy"] == 1.0 and acc["outside_truth"] == 0.0
    assert not any(cell_class.get(k) == classes.PERSON for k in labels)
    assert set(grid["legend"]) == {"pallet", "cardboard box"} and grid["image"].dtype == np.uint8
    assert grid["cell_centers"].shape == (grid["cells"], 3)
    png, js = layers.export_grid(tmp_path / "g.png")
    assert png.exists() and js.exists()
    assert "grid" in out["timings_ms"] and "grid.infer" in out["timings_ms"]


def test_layers_need_poses_and_say_when_off(tmp_path):
    from semmap_core.errors import SemmapError

    layers = MapLayers(PipelineConfig().with_value("layers.grid.enabled", True))
    frame, _ = make_frame(SCENE, camera_pose([0, 0, 0.5], 0.0))
    frame.world_from_camera = None
    out = layers.update(_result(frame))
    assert out["stats"]["skipped_no_pose"] == 1 and out["stats"]["grid_cells"] == 0
    with pytest.raises(SemmapError, match="obstacle layer is off"):
        layers.export_mesh(tmp_path / "m.ply")


def test_range_scan_confirmed_only_takes_the_appearance_class():
    cfg = PipelineConfig().with_value("layers.grid.enabled", True).with_value("layers.grid.resolution", 0.1)
    cfg = cfg.with_value("layers.grid.unconfirmed_weight", 0.0)
    T = camera_pose([0, 0, 0.5], 0.0)
    frame, inst = make_frame(SCENE, T)
    geo = build_detector("warehouse", cfg).detect(frame)
    box = next(d for d in geo if d.class_name == "cardboard box")
    # a CNN box on the cardboard box's ROI calling it a pallet: only that segment is mapped, as pallet
    cnn = Detection(box=box.box + [1, -2, 1, 2], score=0.9, class_id=PALLET, source="sim")
    layers = MapLayers(cfg)
    layers.update(_result(frame, detections={"warehouse": geo, "sim": [cnn]}))
    labels = layers.grid.labels()
    assert labels and set(labels.values()) == {PALLET}
    assert all(37 <= i <= 38 and -3 <= j <= 2 for i, j in labels)  # the box's front face x = 3.75, |y| <= 0.25
    off = MapLayers(cfg.with_value("layers.grid.sources", "segments"))
    off.update(_result(frame, detections={"warehouse": geo, "sim": [cnn]}))
    assert len(off.grid) == 0
