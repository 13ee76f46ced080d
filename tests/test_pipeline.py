"""Pipeline: stage composition, timings, config changes, snapshot/restore, map export."""
from __future__ import annotations

import json

import numpy as np
import pytest

from semmap_core.classes import class_id
from semmap_core.config import PipelineConfig
from semmap_core.detectors.base import Detector
from semmap_core.frame import Detection, Frame, Intrinsics
from semmap_core.config import rebuild_paths
from semmap_core.pipeline import Pipeline

INTR = Intrinsics(160, 120, 100.0, 100.0, 80.0, 60.0)
CHAIR = class_id("chair")
BOX = (60.0, 40.0, 100.0, 80.0)


def scene_frame(i: int, t: float, with_box: bool = True, pose: bool = True) -> Frame:
    """A wall at 4 m and, when ``with_box``, a 40x40 px box at 2 m in front of it."""
    d = np.full((INTR.height, INTR.width), 4.0, np.float32)
    if with_box:
        x0, y0, x1, y1 = (int(v) for v in BOX)
        d[y0:y1, x0:x1] = 2.0
    T = np.eye(4) if pose else None
    return Frame(i, t, np.zeros((INTR.height, INTR.width, 3), np.uint8), d, INTR, world_from_camera=T)


class BoxDetector(Detector):
    """Reports the box whenever the frame shows it (its depth is 2 m)."""

    name = "boxes"

    def detect(self, frame: Frame) -> list[Detection]:
        x0, y0, x1, y1 = (int(v) for v in BOX)
        if np.any(np.abs(frame.depth[y0:y1, x0:x1] - 2.0) < 1e-3):
            return [Detection(np.array(BOX), 0.9, CHAIR, self.name)]
        return []


def cfg() -> PipelineConfig:
    c = PipelineConfig()
    c.semantics.merge_enabled = False
    return c


def test_process_builds_the_object_with_timings():
    p = Pipeline(cfg(), [BoxDetector()])
    results = [p.process(scene_frame(i, i / 15)) for i in range(6)]
    r = results[-1]
    for key in ("detect", "detect.boxes", "fusion", "tracking", "segmentation", "map", "total"):
        assert key in r.timings_ms and r.timings_ms[key] >= 0
    assert len(r.detections["boxes"]) == 1 and len(r.fused) == 1 and len(r.segments) == 1
    assert r.tracked[0].track_id != -1  # SORT confirmed after min_hits
    assert len(r.objects) == 1
    o = r.objects[0]
    assert o.class_id == CHAIR and o.updates == 6 and not o.dynamic
    # the box's front face is at z = 2 m, centred on the optical axis
    assert abs(o.position[0] - 0.0) < 0.05 and abs(o.position[2] - 2.0) < 0.1
    p.close()


def test_missing_pose_is_a_counted_skip_and_removed_object_is_deleted(tmp_path):
    p = Pipeline(cfg(), [BoxDetector()])
    for i in range(10):
        p.process(scene_frame(i, i / 15))
    r = p.process(scene_frame(10, 10 / 15, pose=False))
    assert len(r.skipped) == 1 and r.skipped[0].frame == 10 and len(r.objects) == 1
    deleted_at = None
    for i in range(11, 400):
        r = p.process(scene_frame(i, i / 15, with_box=False))
        if r.deleted:
            deleted_at = i
            break
    assert deleted_at is not None and r.objects == []
    assert r.deleted[0].frame == deleted_at
    from semmap_core.map_io import read_map

    out = tmp_path / "map.json"
    p.export_map(out)
    data = read_map(out)
    assert data["objects"] == [] and len(data["deleted"]) == 1
    assert data["deleted"][0]["deleted_frame"] == deleted_at
    assert data["frames"] == p.frames
    assert not list(tmp_path.glob("*.tmp*"))  # atomic: no temporary left behind
    json.loads(out.read_text())


def test_snapshot_restore_replays_identically():
    p = Pipeline(cfg(), [BoxDetector()])
    for i in range(5):
        p.process(scene_frame(i, i / 15))
    snap = p.snapshot()

    def tail():
        out = []
        for i in range(5, 12):
            r = p.process(scene_frame(i, i / 15, with_box=i % 3 != 0))
            out.append([(o.id, o.updates, round(o.persistence, 12), tuple(np.round(o.position, 9)))
                        for o in r.objects])
        return out

    first = tail()
    p.restore(snap)
    second = tail()
    p.restore(snap)
    assert tail() == first == second
    assert p.frames == 12


def test_set_config_applies_at_next_frame():
    p = Pipeline(cfg(), [BoxDetector()])
    p.process(scene_frame(0, 0.0))
    new = p.config.with_value("association.max_distance", 0.01)
    p.set_config(new)
    assert p.map.cfg.association.max_distance == 1.0  # not before the next frame
    assert p.config.association.max_distance == 0.01
    p.process(scene_frame(1, 1 / 15))
    assert p.map.cfg.association.max_distance == 0.01 and p.rebuilt == []
    new = p.config.with_value("tracking.min_hits", 1)
    p.set_config(new)
    p.process(scene_frame(2, 2 / 15))
    assert p.tracker.min_hits == 1


def test_rebuild_paths_lists_changed_rebuild_fields():
    a = PipelineConfig()
    b = a.with_value("detectors.yolox.input_size", 640).with_value("association.max_distance", 0.5)
    assert rebuild_paths(a, b) == {"detectors.yolox.input_size"}
    assert rebuild_paths(a, a) == set()


def test_no_detectors_and_no_detections():
    p = Pipeline(cfg())
    r = p.process(scene_frame(0, 0.0))
    assert r.objects == [] and r.fused == [] and r.segments == [] and r.deleted == []
    r = p.process(scene_frame(1, 0.1), detections={"boxes": [Detection(np.array(BOX), 0.9, CHAIR, "boxes")]})
    assert len(r.segments) == 1
