"""Simulated detectors, old models (independent misses, false alarms on turns only) on the original
office: measured rates over 500 frames match their settings; determinism. The calibrated models
are tested in test_sim_realism.py."""
from __future__ import annotations

import numpy as np
import pytest

from semmap_core.classes import MOVING_OBJECT, NUM_CLASSES
from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detector, build_detectors
from semmap_core.detectors.simulated import CONFUSABLE, eligible, with_old_models
from semmap_core.errors import SemmapError
from semmap_core.frame import Frame
from semmap_core.geometry import iou_xyxy
from semmap_core.sim import Simulator


@pytest.fixture(scope="module")
def frames500():
    # The detectors read only the truth; a small noise-free rendering gives the same truth
    # (areas are fractions of the image) at a sixteenth of the cost.
    sim = Simulator("office", seed=7, frames=500, width=96, height=72, noise=False, layout="fixed")
    return [sim.render(i) for i in range(500)]


def _measure(det, frames, cfg):
    eligible_n = matched = fps = confusable = confused = 0
    for f in frames:
        tr = f.truth
        rows = eligible(tr, cfg.min_area, cfg.max_range, tr.instance.size)
        dets = det.detect(f)
        eligible_n += len(rows)
        if not dets:
            continue
        boxes = np.array([d.box for d in dets])
        used = np.zeros(len(dets), bool)
        if len(rows):
            tb = np.array([tr.boxes[int(tr.ids[r])] for r in rows])
            iou = iou_xyxy(tb, boxes)
            for k in np.argsort(-iou.max(axis=1)):  # greedy one-to-one, best first
                j = int(np.argmax(np.where(used, -1, iou[k])))
                if iou[k, j] >= 0.5 and not used[j]:
                    used[j] = True
                    matched += 1
                    true_cls = int(tr.class_ids[rows[k]])
                    if true_cls in CONFUSABLE:
                        confusable += 1
                        confused += dets[j].class_id != true_cls
        fps += int((~used).sum())
    return 1 - matched / eligible_n, fps / len(frames), confused / max(confusable, 1), eligible_n


def test_measured_miss_and_false_positive_rates_match_the_settings(frames500):
    cfg = with_old_models(PipelineConfig())
    det = build_detector("sim", cfg)
    miss, fp, conf, n = _measure(det, frames500, cfg.detectors.sim)
    assert n > 2000
    assert miss == pytest.approx(0.2, rel=0.10)
    assert fp == pytest.approx(0.3, rel=0.10)
    assert conf == pytest.approx(0.05, rel=0.5)  # few thousand draws: a loose check only
    # other settings are honoured too
    cfg2 = cfg.with_value("detectors.sim.miss_rate", 0.5).with_value("detectors.sim.false_positives", 1.0)
    miss2, fp2, _, _ = _measure(build_detector("sim", cfg2), frames500[::2], cfg2.detectors.sim)
    assert miss2 == pytest.approx(0.5, rel=0.10) and fp2 == pytest.approx(1.0, rel=0.10)


def test_sim_detections_are_deterministic_and_carry_class_scores(frames500):
    cfg = with_old_models(PipelineConfig())
    a, b = build_detector("sim", cfg), build_detector("sim", cfg)
    other = build_detector("sim", cfg.with_value("detectors.sim.seed", 5))
    differs = False
    for f in frames500[:60]:
        da, db, dc = a.detect(f), b.detect(f), other.detect(f)
        assert [(d.class_id, d.score, tuple(d.box)) for d in da] == [(d.class_id, d.score, tuple(d.box)) for d in db]
        differs |= [tuple(d.box) for d in da] != [tuple(d.box) for d in dc]
        for d in da:
            assert d.source == "sim" and not d.dynamic and 0.5 <= d.score <= 1.0
            assert d.class_scores.shape == (NUM_CLASSES,) and int(np.argmax(d.class_scores)) == d.class_id
            if d.class_id in CONFUSABLE:
                assert max(d.class_scores[p] for p in CONFUSABLE[d.class_id]) > 0
            w, h = f.intrinsics.width, f.intrinsics.height
            assert 0 <= d.box[0] < d.box[2] <= w and 0 <= d.box[1] < d.box[3] <= h
    assert differs


def test_motion_detector_boxes_moving_objects_and_false_alarms_on_fast_turns(frames500):
    cfg = with_old_models(PipelineConfig()).with_value("detectors.sim_motion.miss_rate", 0.0)
    det = build_detector("sim-motion", cfg)
    on_person = off = calm_off = turning_frames = calm_frames = 0
    for f in frames500:
        tr = f.truth
        moving = [tr.boxes[int(tr.ids[r])] for r in np.flatnonzero(tr.dynamic & tr.visible)
                  if np.linalg.norm(tr.velocities[r]) > 0.15]
        dets = det.detect(f)
        turning = tr.camera_angular_speed > cfg.detectors.sim_motion.turn_threshold
        turning_frames += turning
        calm_frames += not turning
        for d in dets:
            assert d.class_id == MOVING_OBJECT and d.dynamic and d.source == "sim-motion"
            hit = len(moving) and iou_xyxy(np.array(moving), d.box[None]).max() > 0.4
            on_person += bool(hit)
            if not hit:
                off += 1
                calm_off += not turning
    assert on_person > 50
    assert calm_off == 0  # no false alarms while the camera turns slowly
    assert turning_frames > 20 and off > 5


def test_sim_detectors_need_truth():
    frame = Frame(0, 0.0, np.zeros((4, 4, 3), np.uint8), np.zeros((4, 4), np.float32),
                  Simulator("office", frames=1, width=16, height=16).intrinsics)
    for det in build_detectors("sim,sim-motion", PipelineConfig()):
        with pytest.raises(SemmapError, match="simulated recording"):
            det.detect(frame)
