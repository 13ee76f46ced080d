"""Adapted WBF: the full WBF against the ensemble-boxes oracle, the paper's CNN/motion clustering
against ensemble-boxes on the same clusters, and the semantic rules (dynamic person, moving object)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from semmap_core import classes
from semmap_core.config import FusionConfig, PipelineConfig
from semmap_core.errors import ConfigError
from semmap_core.frame import Detection
from semmap_core.fusion import CONF_TYPES, fuse, weighted_boxes_fusion
from semmap_core.geometry import iou_xyxy

W, H = 640.0, 480.0


def same_output(got, want, tol=1e-6):
    """Outputs equal as multisets of (label, score, box): the order of equal scores is unspecified."""
    (b, s, l), (eb, es, el) = got, want
    eb = np.asarray(eb, float).reshape(-1, 4)
    if len(b) != len(eb):
        return False
    free = list(range(len(b)))
    for k in range(len(eb)):
        hit = [m for m in free if l[m] == el[k] and abs(s[m] - es[k]) < tol and np.abs(b[m] - eb[k]).max() < tol]
        if not hit:
            return False
        free.remove(hit[0])
    return True


def test_wbf_matches_oracle(shared):
    cases = json.loads((shared / "oracles" / "wbf.json").read_text())["cases"]
    assert len(cases) == 64
    for i, c in enumerate(cases):
        got = weighted_boxes_fusion(c["boxes_list"], c["scores_list"], c["labels_list"], c["weights"],
                                    c["iou_thr"], c["skip_box_thr"], c["conf_type"], c["allows_overflow"])
        assert same_output(got, (c["out_boxes"], c["out_scores"], c["out_labels"])), f"case {i} ({c['conf_type']})"


def test_wbf_matches_ensemble_boxes_on_random_cases():
    from ensemble_boxes import weighted_boxes_fusion as ref

    rng = np.random.default_rng(7)
    for k in range(40):
        n_models = int(rng.integers(1, 4))
        boxes, scores, labels = [], [], []
        for _ in range(n_models):
            n = int(rng.integers(0, 6))
            xy = rng.uniform(0, 0.7, (n, 2))
            wh = rng.uniform(0.05, 0.3, (n, 2))
            boxes.append(np.hstack([xy, xy + wh]).round(4).tolist())
            scores.append(rng.uniform(0.05, 1, n).round(3).tolist())
            labels.append(rng.integers(0, 2, n).tolist())
        weights = None if k % 2 else rng.integers(1, 3, n_models).tolist()
        conf_type = CONF_TYPES[k % 4]
        args = (boxes, scores, labels, weights, 0.4, 0.1, conf_type)
        assert same_output(weighted_boxes_fusion(*args), ref(*args)), k


def det(box, score, cls, source="yolox", class_scores=None):
    return Detection(box=np.array(box, float), score=score, class_id=cls, source=source,
                     class_scores=class_scores)


def moving(box, score=0.6, source="motion"):
    return det(box, score, classes.MOVING_OBJECT, source=source)


@pytest.mark.parametrize("conf_type", CONF_TYPES)
@pytest.mark.parametrize("weights", [(1.0, 1.0), (2.0, 1.0)])
def test_clusters_fuse_like_ensemble_boxes(conf_type, weights):
    """Each fused box and score equals ensemble-boxes' WBF run on the same cluster (the CNN box
    and its assigned motion boxes as two models' predictions)."""
    from ensemble_boxes import weighted_boxes_fusion as ref

    cfg = FusionConfig(conf_type=conf_type, cnn_weight=weights[0], motion_weight=weights[1])
    cnn = [det([100, 100, 200, 300], 0.9, classes.PERSON, class_scores=np.full(classes.NUM_CLASSES, 0.01)),
           det([400, 120, 500, 260], 0.7, classes.class_id("dog"))]
    mo = [moving([110, 90, 210, 310], 0.5), moving([95, 120, 190, 290], 0.8),  # both -> person
          moving([390, 110, 520, 270], 0.4),  # -> dog
          moving([10, 10, 60, 60], 0.9)]  # alone
    out = fuse({"yolox": cnn, "motion": mo}, cfg)
    clusters = {0: (cnn[0], mo[:2]), 1: (cnn[1], mo[2:3])}
    fused = [d for d in out if d.source == "fused"]
    assert len(fused) == 2
    for j, (c, ms) in clusters.items():
        norm = np.array([W, H, W, H])
        rb, rs, _rl = ref([[list(c.box / norm)], [list(m.box / norm) for m in ms]],
                          [[c.score], [m.score for m in ms]], [[0], [0] * len(ms)],
                          weights=list(weights), iou_thr=-1.0, conf_type=conf_type)  # -1: one cluster
        assert len(rb) == 1
        f = fused[j]
        assert f.class_id == c.class_id and f.dynamic
        np.testing.assert_allclose(f.box / norm, rb[0], atol=1e-6)
        assert f.score == pytest.approx(rs[0], abs=1e-6)
    assert fused[0].class_scores is cnn[0].class_scores  # the CNN's class distribution is kept
    lone = [d for d in out if d.source == "motion"]
    assert len(lone) == 1 and lone[0].class_id == classes.MOVING_OBJECT and lone[0].dynamic


def test_assignment_rule():
    """A motion box goes to the CNN box it overlaps most, only if that IoU exceeds the threshold."""
    cfg = FusionConfig(iou_threshold=0.3, dynamic_classes=[])
    chair = det([0, 0, 100, 100], 0.8, classes.class_id("chair"))
    tv = det([60, 0, 160, 100], 0.8, classes.class_id("tv"))
    m = moving([50, 0, 150, 100])  # IoU 0.33 with chair, 0.82 with tv
    out = fuse({"yolox": [chair, tv], "motion": [m]}, cfg)
    assert [(d.class_name, d.source, d.dynamic) for d in out] == [("chair", "yolox", False), ("tv", "fused", True)]
    far = moving([0, 0, 100, 40])  # IoU 0.4 with chair at threshold 0.4: not above, so not fused
    out = fuse({"yolox": [chair], "motion": [far]}, FusionConfig(iou_threshold=0.4, dynamic_classes=[]))
    assert iou_xyxy(np.array([far.box]), np.array([chair.box]))[0, 0] == pytest.approx(0.4)
    assert [(d.class_name, d.dynamic) for d in out] == [("chair", False), ("moving object", True)]


def test_semantic_rules():
    cfg = PipelineConfig().fusion  # default dynamic classes include person and dog
    person = det([0, 0, 50, 100], 0.9, classes.PERSON)
    cup = det([200, 200, 220, 230], 0.9, classes.class_id("cup"))
    out = fuse({"yolox": [person, cup], "sim-motion": []}, cfg)
    assert [(d.class_name, d.dynamic, d.source) for d in out] == [("person", True, "yolox"), ("cup", False, "yolox")]
    assert person.dynamic is False  # inputs are not modified
    # sim-motion boxes are motion boxes too (class "moving object")
    out = fuse({"sim": [cup], "sim-motion": [moving([201, 199, 221, 231], source="sim-motion")]}, cfg)
    assert [(d.class_name, d.dynamic, d.source) for d in out] == [("cup", True, "fused")]
    assert fuse({}, cfg) == [] and fuse({"yolox": [], "motion": []}, cfg) == []


def test_dynamic_classes_are_validated():
    with pytest.raises(ConfigError, match="unicorn"):
        PipelineConfig().with_value("fusion.dynamic_classes", ["person", "unicorn"])
