"""Detection fusion: Weighted Boxes Fusion (Solovyev et al. 2021) adapted as in the main paper.

The paper (section 3.2): each motion detection is assigned to the CNN detection with which it has
the highest IoU, if that IoU exceeds a threshold; a CNN detection with one or more motion boxes
assigned is a cluster of more than one box and is fused: box and confidence "as described in
(Solovyev et al., 2021)", i.e. the score-weighted mean of the boxes and the WBF confidence rule;
the class is the CNN's, marked dynamic ("dynamic person"). Detections not fused pass unchanged.

How the WBF rules are read for this two-detector case: the CNN and the motion detector are WBF's
two "models" (weights ``cnn_weight``, ``motion_weight``); a cluster's score is what
``ensemble_boxes.weighted_boxes_fusion`` gives that cluster for ``conf_type`` (the test checks it
against ensemble-boxes 1.0.9 on the same clusters). Unfused detections keep their own score
(WBF would rescale single-box clusters too; the paper passes unfused detections on as they are).

Improvement the issue asks for: classes listed in ``cfg.dynamic_classes`` (person, dog, ...) are
dynamic even when no motion box confirmed them, so a person the motion detector missed is still
treated as possibly dynamic. Unfused motion boxes become dynamic "moving object" detections.

``weighted_boxes_fusion`` is a full WBF (same semantics as ensemble-boxes) used by the tests
against ``shared/oracles/wbf.json`` and available for fusing several CNNs.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np

from . import classes
from .config import FusionConfig
from .frame import Detection
from .geometry import iou_xyxy

CONF_TYPES = ("avg", "max", "box_and_model_avg", "absent_model_aware_avg")


def cluster_score(scores: np.ndarray, weights: np.ndarray, models: np.ndarray, all_weights: np.ndarray,
                  conf_type: str, allows_overflow: bool = False) -> float:
    """WBF confidence of one cluster.

    ``scores``/``weights``/``models``: per box its raw score, its model's weight and model index;
    ``all_weights``: every model's weight. WBF works with weighted scores s*w throughout.
    """
    ws = scores * weights
    n = len(ws)
    if conf_type == "max":
        return float(ws.max() / all_weights.max())
    conf = ws.sum() / n
    if conf_type == "box_and_model_avg":
        conf = conf * n / weights.sum()
        _, first = np.unique(models, return_index=True)
        return float(conf * weights[first].sum() / all_weights.sum())
    if conf_type == "absent_model_aware_avg":
        present = np.zeros(len(all_weights), bool)
        present[np.unique(models).astype(int)] = True
        return float(conf * n / (weights.sum() + all_weights[~present].sum()))
    if conf_type != "avg":
        raise ValueError(f"unknown conf_type {conf_type!r}; choose from {CONF_TYPES}")
    if allows_overflow:
        return float(conf * n / all_weights.sum())
    return float(conf * min(len(all_weights), n) / all_weights.sum())


def weighted_box(boxes: np.ndarray, scores: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Score-weighted mean box (weights = score x model weight, as WBF)."""
    ws = scores * weights
    return (boxes * ws[:, None]).sum(axis=0) / ws.sum()


def weighted_boxes_fusion(boxes_list, scores_list, labels_list, weights=None, iou_thr: float = 0.55,
                          skip_box_thr: float = 0.0, conf_type: str = "avg", allows_overflow: bool = False):
    """WBF over several models' boxes (normalised xyxy), same semantics as ensemble-boxes 1.0.9.

    Returns (boxes (K,4), scores (K,), labels (K,)) sorted by score, highest first. Boxes are
    clustered per label in descending weighted score; a box joins the cluster whose running fused
    box it overlaps most if that IoU > iou_thr (strict); coordinates are clipped to [0, 1] and
    zero-area boxes dropped, as ensemble-boxes does.
    """
    n_models = len(boxes_list)
    w_all = np.ones(n_models) if weights is None else np.asarray(weights, dtype=float)
    if len(w_all) != n_models:
        w_all = np.ones(n_models)
    if conf_type not in CONF_TYPES:
        raise ValueError(f"unknown conf_type {conf_type!r}; choose from {CONF_TYPES}")
    rows = []  # label, weighted score, weight, model, score, x1, y1, x2, y2
    for t in range(n_models):
        for box, score, label in zip(boxes_list[t], scores_list[t], labels_list[t]):
            if score < skip_box_thr:
                continue
            x1, y1, x2, y2 = (float(v) for v in box)
            x1, x2 = min(x1, x2), max(x1, x2)
            y1, y2 = min(y1, y2), max(y1, y2)
            x1, y1, x2, y2 = (min(max(v, 0.0), 1.0) for v in (x1, y1, x2, y2))
            if (x2 - x1) * (y2 - y1) == 0.0:
                continue
            rows.append((int(label), float(score) * w_all[t], w_all[t], t, float(score), x1, y1, x2, y2))
    if not rows:
        return np.zeros((0, 4)), np.zeros((0,)), np.zeros((0,))
    arr = np.array(rows, dtype=float)
    out = []
    for label in dict.fromkeys(int(r[0]) for r in rows):
        sub = arr[arr[:, 0] == label]
        sub = sub[sub[:, 1].argsort()[::-1]]  # same (unstable) order as ensemble-boxes
        members: list[list[int]] = []
        fused = np.empty((0, 4))
        for j in range(len(sub)):
            if len(fused):
                ious = iou_xyxy(fused, sub[j:j + 1, 5:9])[:, 0]
                best = int(np.argmax(ious))
                if ious[best] > iou_thr:
                    members[best].append(j)
                    c = sub[members[best]]
                    fused[best] = weighted_box(c[:, 5:9], c[:, 4], c[:, 2])
                    continue
            members.append([j])
            fused = np.vstack([fused, sub[j, 5:9]])
        for k, idx in enumerate(members):
            c = sub[idx]
            score = cluster_score(c[:, 4], c[:, 2], c[:, 3], w_all, conf_type, allows_overflow)
            out.append((score, label, fused[k]))
    out.sort(key=lambda t: -t[0])
    return (np.array([o[2] for o in out]), np.array([o[0] for o in out]),
            np.array([o[1] for o in out], dtype=float))


def fuse(detections: dict[str, list[Detection]], cfg: FusionConfig) -> list[Detection]:
    """Fuse one frame's detections of all detectors (adapted WBF, see the module docstring).

    Motion detections are those of class ``MOVING_OBJECT`` (from ``motion`` or ``sim-motion``);
    every other detection is semantic. Output order: semantic (fused or not), then unfused motion.
    """
    semantic: list[Detection] = []
    motion: list[Detection] = []
    for dets in detections.values():
        for d in dets:
            (motion if d.class_id == classes.MOVING_OBJECT else semantic).append(d)
    dynamic_ids = _dynamic_ids(tuple(cfg.dynamic_classes))
    owner = np.full(len(motion), -1)
    if semantic and motion:
        ious = iou_xyxy(np.array([d.box for d in motion], dtype=float),
                          np.array([d.box for d in semantic], dtype=float))
        best = ious.argmax(axis=1)
        ok = ious[np.arange(len(motion)), best] > cfg.iou_threshold
        owner[ok] = best[ok]
    all_w = np.array([cfg.cnn_weight, cfg.motion_weight], dtype=float)
    out: list[Detection] = []
    for j, d in enumerate(semantic):
        mine = np.nonzero(owner == j)[0]
        if len(mine) == 0:
            out.append(replace(d, dynamic=d.dynamic or d.class_id in dynamic_ids))
            continue
        members = [d] + [motion[k] for k in mine]
        boxes = np.array([m.box for m in members], dtype=float)
        scores = np.array([m.score for m in members], dtype=float)
        w = np.array([cfg.cnn_weight] + [cfg.motion_weight] * len(mine), dtype=float)
        models = np.array([0] + [1] * len(mine))
        if (scores * w).sum() > 0:
            box = weighted_box(boxes, scores, w)
        else:  # all weights zero: nothing to weight by, keep the CNN box
            box = d.box.astype(float)
        score = cluster_score(scores, w, models, all_w, cfg.conf_type) if all_w.max() > 0 else d.score
        out.append(Detection(box=box, score=float(score), class_id=d.class_id, source="fused", dynamic=True,
                             class_scores=d.class_scores, track_id=d.track_id))
    for k, m in enumerate(motion):
        if owner[k] < 0:
            out.append(replace(m, class_id=classes.MOVING_OBJECT, dynamic=True))
    return out


_DYN_CACHE: dict[tuple[str, ...], frozenset[int]] = {}


def _dynamic_ids(names: tuple[str, ...]) -> frozenset[int]:
    """Registry ids of the configured dynamic classes (the config validates the names)."""
    ids = _DYN_CACHE.get(names)
    if ids is None:
        ids = frozenset(classes.class_id(n) for n in names)
        _DYN_CACHE[names] = ids
    return ids
