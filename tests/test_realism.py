"""Detector realism measures (semmap_core.realism) on hand-made frames with answers worked out by
hand: a 100x100 camera with f = 100 at the origin looking down +z, objects of 0.4 m cubes."""
from __future__ import annotations

import json

import numpy as np
import pytest

from semmap_core.frame import Intrinsics
from semmap_core.realism import (RealismConfig, TruthFrame, chain_spans, object_views, observe_frame, runs,
                                 summarize)

INTR = Intrinsics(100, 100, 100.0, 100.0, 50.0, 50.0)
EYE = np.eye(4)
CFG = RealismConfig()


def depth(value: float) -> np.ndarray:
    return np.full((100, 100), value, np.float32)


def truth(centers, classes=None, moving=None, size=0.4) -> TruthFrame:
    centers = np.asarray(centers, float).reshape(-1, 3)
    n = len(centers)
    return TruthFrame(list(range(n)), classes or ["chair"] * n, centers, np.full((n, 3), size), moving)


def test_visibility_front_image_range_and_depth_occlusion():
    t = truth([[0, 0, 2], [0, 0, -2], [5, 0, 2], [0, 0, 6]])
    v = object_views(t, depth(3.0), EYE, INTR, CFG)
    assert v.visible.tolist() == [True, False, False, False]  # behind, outside the image, beyond 5 m
    assert v.in_front.tolist() == [True, False, True, True]
    assert v.uv[0] == pytest.approx([50, 50])
    one = truth([[0, 0, 2]])
    # Occluded when the depth at the centre is nearer than 2 - (0.3 + 0.4 / 2) = 1.5 m.
    assert object_views(one, depth(1.4), EYE, INTR, CFG).occluded.tolist() == [True]
    assert object_views(one, depth(1.6), EYE, INTR, CFG).visible.tolist() == [True]
    assert object_views(one, depth(0.0), EYE, INTR, CFG).visible.tolist() == [True]  # no depth: cannot tell
    # Occluder only near the centre: the 11x11 window's median decides.
    d = depth(3.0)
    d[45:56, 45:56] = 1.0
    assert object_views(one, d, EYE, INTR, CFG).occluded.tolist() == [True]
    # The pose moves the camera: the camera at x = 1 sees the object at world x = 1 in the middle.
    pose = np.eye(4)
    pose[0, 3] = 1.0
    assert object_views(truth([[1, 0, 2]]), depth(3.0), pose, INTR, CFG).uv[0] == pytest.approx([50, 50])


def test_pixel_size_and_truncation():
    v = object_views(truth([[0, 0, 2], [0.9, 0, 2]]), depth(3.0), EYE, INTR, CFG)
    # Near corners at z = 1.8: 50 +- 100 * 0.2 / 1.8 = 50 +- 11.11 px.
    side = 200 / 9
    assert v.pixels[0] == pytest.approx(side * side)
    assert v.truncation[0] == pytest.approx(0.0)
    # x = 0.9: u spans 50 + 100 * 0.7 / 2.2 = 81.82 to 50 + 100 * 1.1 / 1.8 = 111.11, clipped at 100.
    lo, hi = 50 + 70 / 2.2, 50 + 110 / 1.8
    assert v.truncation[1] == pytest.approx(1 - (100 - lo) / (hi - lo))
    assert v.pixels[1] == pytest.approx((100 - lo) * side)
    assert v.visible[1]


def test_runs_break_at_invisible_and_missing_frames():
    assert runs([1, 1, 0, 0, 0, 1], range(6), [1] * 6) == ([2, 1], [3])
    assert runs([0, 0, 0, 0, 1], range(5), [1, 1, 0, 1, 1]) == ([1], [2, 1])
    assert runs([0, 0, 0], [0, 1, 3], [1, 1, 1]) == ([], [2, 1])
    assert runs([], [], []) == ([], [])


def test_chains_of_false_boxes_by_place_class_and_gap():
    p, q = np.zeros(3), np.array([1.0, 0, 0])
    pts = [(0, "chair", p), (1, "chair", p + 0.1), (2, "chair", p + 0.2), (5, "chair", p + 0.2),
           (0, "cup", p), (1, "chair", q)]
    # chair at p: frames 0-2, then 5 (gap of 2 missing frames continues the chain): span 6; chair at
    # q: 1; cup at p: another class, its own chain.
    assert sorted(chain_spans(pts, 0.3, 2)) == [1, 1, 6]
    assert sorted(chain_spans(pts, 0.3, 1)) == [1, 1, 1, 3]


def _box(cx, cy, half):
    return np.array([cx - half, cy - half, cx + half, cy + half], float)


def test_one_to_one_assignment_duplicates_size_gate_and_confusion():
    t = truth([[-0.3, 0, 2], [0.3, 0, 2]])  # chairs at u = 35 and u = 65
    wide = np.array([22.0, 35, 82, 65])  # both centres inside; nearer the right one
    ob = observe_frame(0, t, {"cnn": [(wide, "chair")]}, depth(3.0), EYE, INTR, ["chair", "cup", "dining table"])
    assert ob.detected["cnn"].tolist() == [False, True]
    assert ob.false_boxes["cnn"] == []
    one = truth([[0, 0, 2]])
    boxes = [(_box(50, 50, 11), "chair"), (_box(51, 50, 11), "chair"),  # a hit and a duplicate
             (np.array([0.0, 0, 100, 100]), "dining table"),  # side 100 vs 22: not on the chair
             (_box(50, 50, 10), "cup"),  # a cup box on the chair: confusion
             (_box(50, 50, 10), "bench")]  # not evaluated: a confusion, no false box
    ob = observe_frame(0, one, {"cnn": boxes}, depth(3.0), EYE, INTR, ["chair", "cup", "dining table"])
    assert ob.detected["cnn"].tolist() == [True]
    assert [c for c, _ in ob.false_boxes["cnn"]] == ["dining table", "cup"]
    assert ob.confusions["cnn"] == ["chair->cup", "chair->bench"]
    assert ob.n_false_confusion["cnn"] == {"cup": 1}
    # A box on a chair truncated by the border (centre outside the image) matches by IoU.
    edge = truth([[1.2, 0, 2]])
    v = object_views(edge, depth(3.0), EYE, INTR, CFG)
    assert not v.in_image[0]
    ob = observe_frame(0, edge, {"cnn": [(v.boxes[0], "chair")]}, depth(3.0), EYE, INTR, ["chair"])
    assert ob.false_boxes["cnn"] == []


def test_summary_rates_runs_false_boxes_persistence_confusions_and_motion():
    t = truth([[0, 0, 2]])
    hit_frames = {0, 1, 2, 6, 7, 8, 9}
    obs = []
    for f in range(10):
        boxes = [(_box(50, 50, 11), "chair")] if f in hit_frames else []
        if f < 5:
            boxes.append((np.array([0.0, 0, 10, 10]), "chair"))  # a false chair in the corner, frames 0-4
        if f == 8:
            boxes.append((np.array([80.0, 0, 95, 15]), "chair"))  # another, once
        if f == 3:
            boxes.append((_box(50, 50, 10), "cup"))  # a cup box on the chair
        if f < 3:
            boxes.append((np.array([60.0, 80, 80, 95]), "sink"))  # a class not evaluated, on no object
        motion = [(np.array([0.0, 0, 40, 40]), "moving object")] * (2 if f == 0 else int(f == 5))
        obs.append(observe_frame(f, t, {"cnn": boxes, "mo": motion}, depth(3.0), EYE, INTR, ["chair", "cup"],
                                 motion_sources=["mo"]))
    s = summarize(obs, "cnn", ["chair", "cup"], "mo")
    chair = s["per_class"]["chair"]
    assert chair["visible_frames"] == 10
    assert chair["detection_rate"] == pytest.approx(0.7)
    assert (chair["miss_run_mean"], chair["miss_run_max"], chair["miss_runs"]) == (3.0, 3.0, 1)
    assert chair["hit_run_mean"] == pytest.approx(3.5)
    assert s["per_class"]["cup"]["visible_frames"] == 0 and s["per_class"]["cup"]["detection_rate"] is None
    assert s["false_boxes_per_frame"] == {"chair": pytest.approx(0.6), "cup": pytest.approx(0.1)}
    assert s["false_boxes_not_confusion_per_frame"] == pytest.approx(0.6)
    assert s["false_boxes_not_confusion_by_class"] == {"chair": pytest.approx(0.6), "cup": 0.0}
    assert s["false_box_persistence_frames"]["chains"] == 3  # corner chair, other chair, the cup
    assert s["false_box_persistence_frames"]["max"] == 5
    assert s["false_box_persistence_frames"]["median"] == 1
    assert s["confusions"] == {"chair->cup": 1}
    assert s["other_class_boxes_per_frame"] == {"sink": pytest.approx(0.3)}
    assert (s["other_class_box_persistence_frames"]["chains"], s["other_class_box_persistence_frames"]["max"]) == (1, 3)
    mf = s["motion_false_alarms"]
    assert mf["per_frame"] == pytest.approx(0.3)
    assert mf["frames_with_any"] == pytest.approx(0.2)
    assert mf["median_depth_m"] == pytest.approx(3.0)
    px = {tuple(b[:2]): b[2:] for b in chair["rate_by_pixels"]}
    assert px[(0.0, 1000.0)] == [pytest.approx(0.7), 10]  # 22.2^2 = 494 px²
    json.dumps(s)  # plain types: the simulator's fit reads the JSON
    # The keys the simulator's fit reads (issue 30's contract).
    assert {"visible_frames", "detection_rate", "miss_run_mean", "miss_run_median", "miss_run_p90", "miss_run_max",
            "hit_run_mean", "rate_by_pixels"} <= set(chair)
    assert {"mean", "median", "max"} <= set(s["false_box_persistence_frames"])
    assert {"per_frame", "frames_with_any", "median_depth_m"} <= set(mf)


def test_false_box_persistence_is_anchored_in_the_world():
    # The camera moves 0.1 m per frame along x; a false box on a world point 3 m ahead moves in the
    # image (u = 50 - 100 * x / 3) and forms one chain of 6 frames. A box fixed in the image while
    # the camera moves 0.4 m per frame is at a new world place each frame: 6 chains of 1.
    t = truth([[0, 0, -5]])  # nothing in view
    anchored, fixed = [], []
    for f in range(6):
        pose = np.eye(4)
        pose[0, 3] = 0.1 * f
        u = 50 - 100 * pose[0, 3] / 3
        anchored.append(observe_frame(f, t, {"cnn": [(_box(u, 50, 5), "chair")]}, depth(3.0), pose, INTR, ["chair"]))
        pose = np.eye(4)
        pose[0, 3] = 0.4 * f
        fixed.append(observe_frame(f, t, {"cnn": [(_box(50, 50, 5), "chair")]}, depth(3.0), pose, INTR, ["chair"]))
    assert anchored[3].false_boxes["cnn"][0][1] == pytest.approx([0, 0, 3])
    a = summarize(anchored, "cnn", ["chair"])["false_box_persistence_frames"]
    assert (a["chains"], a["max"]) == (1, 6)
    b = summarize(fixed, "cnn", ["chair"])["false_box_persistence_frames"]
    assert (b["chains"], b["max"]) == (6, 1)


def test_motion_box_on_a_moving_object_is_no_false_alarm():
    t = truth([[0, 0, 2], [0.6, 0, 2]], ["person", "chair"], moving=[True, False])
    boxes = [(_box(50, 50, 12), "moving object"),  # on the walking person
             (_box(80, 50, 12), "moving object")]  # on the chair that stands still
    ob = observe_frame(0, t, {"mo": boxes}, depth(2.0), EYE, INTR, ["chair"], motion_sources=["mo"])
    assert ob.motion_alarms["mo"] == [pytest.approx(2.0)]


# ---- the command ---------------------------------------------------------------------------------

def test_command_names_a_missing_truth_file(tmp_path, capsys):
    from semmap_app.benchmarks.realism import main

    missing = tmp_path / "nope.json"
    assert main([str(tmp_path), "--truth", str(missing), "--sim-seeds", ""]) == 2
    err = capsys.readouterr().err
    assert str(missing) in err and "not found" in err


def test_command_refuses_a_recording_without_poses(tmp_path):
    import cv2

    from semmap_app.benchmarks.realism import measure
    from semmap_app.benchmarks.realism import _config
    from semmap_core.errors import RecordingError

    for i in range(2):
        cv2.imwrite(str(tmp_path / f"c{i}.png"), np.zeros((48, 64, 3), np.uint8))
        cv2.imwrite(str(tmp_path / f"d{i}.png"), np.full((48, 64), 1000, np.uint16))
    (tmp_path / "manifest.toml").write_text('color = "c%d.png"\ndepth = "d%d.png"\ndepth_scale = 1000.0\n'
                                            '[color_intrinsics]\nfx = 50.0\nfy = 50.0\ncx = 32.0\ncy = 24.0\n')
    with pytest.raises(RecordingError, match="has no poses") as e:
        measure(str(tmp_path), ["sim"], None, None, 1, _config(None))
    assert str(tmp_path) in str(e.value)


def test_sim_side_counts_what_the_sim_detector_was_told():
    # The old independent simulated detector with no misses, false boxes, confusion or jitter puts
    # a box on every visible object above its min_area: by the shared definitions (truth at the
    # visible parts, as in a real truth file) every visible chair and table is detected and no box
    # is false; with every object missed nothing is detected.
    from semmap_app.benchmarks.realism import _config, measure, sim_truth_frame, sim_visible_parts
    from semmap_core.config import SimDetectorConfig
    from semmap_core.realism import summarize

    sets = ["detectors.sim.miss_rate=0", "detectors.sim.false_positives=0", "detectors.sim.confusion=0",
            "detectors.sim.jitter=0"]
    if "model" in SimDetectorConfig.model_fields:
        sets.append("detectors.sim.model=independent")
    uri = "sim://office?seed=1&frames=30"
    parts = sim_visible_parts(uri, None)
    assert parts, "no visible parts found"
    for miss, rate in ((0.0, 1.0), (1.0, 0.0)):
        cfg = _config(None, sets + [f"detectors.sim.miss_rate={miss}"])
        obs = measure(uri, ["sim"], lambda f: sim_truth_frame(f.truth, 0, parts), None, None, cfg)
        s = summarize(obs, "sim", ["chair", "dining table"])
        for c in ("chair", "dining table"):
            assert s["per_class"][c]["visible_frames"] > 10
            assert s["per_class"][c]["detection_rate"] == pytest.approx(rate, abs=0.03), c
        assert s["false_boxes_per_frame"]["chair"] <= 0.05 and s["false_boxes_per_frame"]["dining table"] <= 0.05


def test_visible_parts_take_the_10_90_percent_span():
    from semmap_core.realism import visible_parts

    xs = np.arange(101, dtype=float)  # 0..100: p10 = 10, p90 = 90
    pts = np.stack([xs, 2 * xs, np.zeros_like(xs)], axis=1)
    parts = visible_parts({"a": [pts[:50], pts[50:]], "b": [pts[:5]]})
    assert set(parts) == {"a"}  # too few points for b
    centre, span = parts["a"]
    assert centre == pytest.approx([50, 100, 0]) and span == pytest.approx([80, 160, 0])
