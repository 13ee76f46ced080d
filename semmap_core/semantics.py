"""Class probabilities per map object (Nakajima & Saito, section III-D, eq. 4).

Nakajima & Saito keep one class distribution P(c | I_1..t) and a confidence Gamma per geometric
segment instead of per surfel. Here the segments are our map objects (``mapping.store.MapObject``);
the functions below are the hooks the object map calls:

- ``detection_distribution(det)``: the detector's full class distribution of one detection,
- ``fuse_class_probs(probs, gamma, det, cfg)``: eq. 4,
- ``class_similarity(p, q)``: the "semantic" association rule,
- ``merge_class_probs(pa, ga, pb, gb)``: the class state of two merged objects.

Only numpy, no state. The over-segmentation merge (eqs. 5-8) is ``mapping.merger``.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from .classes import CLASS_NAMES, MOVING_OBJECT, NUM_CLASSES
from .frame import Detection

__all__ = ["detection_distribution", "fuse_class_probs", "class_similarity", "merge_class_probs",
           "top_classes", "top_score", "is_motion_only", "semantic_state_bytes"]


# ---------------------------------------------------------------------------------------------
# class distributions
# ---------------------------------------------------------------------------------------------
def top_score(det: Detection) -> float:
    """max_c P(c | I_t) of eqs. 2 and 5. We read it as the detection's reported score: for YOLOX
    that is obj x cls of its top class, which is also the maximum of its ``class_scores``; for
    fused detections it is the WBF score the rest of the pipeline thresholds on."""
    return float(det.score)


def is_motion_only(det: Detection) -> bool:
    """A box from the motion detector alone: "something moves here", nothing about its class."""
    return det.class_id == MOVING_OBJECT and det.class_scores is None


def detection_distribution(det: Detection) -> np.ndarray:
    """The detection's class distribution over the registry, (NUM_CLASSES,) float64, sums to 1.

    ``det.class_scores`` when the detector gave one (YOLOX's per-class scores are independent
    sigmoids, so they are normalised here; a shorter vector, e.g. YOLOX's 80 COCO scores, is
    zero-padded because COCO ids come first in the registry). Otherwise (or when the scores are
    all zero or not finite) a peaked distribution: ``score`` on ``class_id`` and the rest
    ``1 - score`` spread evenly over the other classes, i.e. "the detector is ``score`` sure".
    """
    if det.class_scores is not None:
        s = np.asarray(det.class_scores, dtype=np.float64).ravel()
        if s.size > NUM_CLASSES:
            s = s[:NUM_CLASSES]
        elif s.size < NUM_CLASSES:
            s = np.concatenate([s, np.zeros(NUM_CLASSES - s.size)])
        s = np.where(np.isfinite(s), np.maximum(s, 0.0), 0.0)
        total = s.sum()
        if total > 0:
            return s / total
    p = min(max(float(det.score) if math.isfinite(det.score) else 0.0, 0.0), 1.0)  # np.clip: ~6 us a call
    cid = int(det.class_id) if 0 <= det.class_id < NUM_CLASSES else None
    if cid is None:
        return np.full(NUM_CLASSES, 1.0 / NUM_CLASSES)
    out = np.full(NUM_CLASSES, (1.0 - p) / (NUM_CLASSES - 1))
    out[cid] = p
    # A score below 1/N would make the reported class not the arg-max; keep it the peak.
    if p < 1.0 / NUM_CLASSES:
        out[:] = 0.0
        out[cid] = 1.0
    return out / out.sum()


def fuse_class_probs(probs: np.ndarray | None, gamma: float, det: Detection,
                     cfg: Any) -> tuple[np.ndarray | None, float]:
    """Eq. 4: P <- (Gamma P + P_det) / (Gamma + 1), normalised, Gamma <- Gamma + 1.

    Applied only when the detection's top score exceeds ``cfg.sigma_low`` (eq. 2). Returns new
    arrays (the input is not modified). Two readings where the paper is silent:

    - An object with no distribution yet (``probs is None``) that meets a detection below
      sigma_low gets that detection's distribution with Gamma = 0: a provisional guess that the
      first real update replaces completely (eq. 4 with Gamma = 0 gives P = P_det), matching the
      paper's "initialised to 0, Gamma 0" while giving the semantic association rule something
      to compare.
    - A motion-only detection ("moving object", no class scores) carries no class evidence, so it
      does not change an existing distribution (it still initialises a missing one, as above).
    """
    if probs is not None and is_motion_only(det):
        return probs, float(gamma)
    pd = detection_distribution(det)
    if top_score(det) <= cfg.sigma_low:
        if probs is None:
            return pd, 0.0
        return probs, float(gamma)
    g = max(0.0, float(gamma))
    if probs is None:
        g = 0.0
        prev = np.zeros(NUM_CLASSES)
    else:
        prev = np.asarray(probs, dtype=np.float64)
    new = (g * prev + pd) / (g + 1.0)
    total = new.sum()  # Z of eq. 4
    new = new / total if total > 0 else pd
    return new, g + 1.0


def class_similarity(p: np.ndarray | None, q: np.ndarray | None) -> float:
    """Cosine similarity (dot product of L2-normalised vectors) of two class distributions, in [0, 1].

    Why cosine and not the Bhattacharyya coefficient sum(sqrt(p q)): both give 1 for equal
    distributions, but the square root amplifies the diffuse low mass every real distribution
    has (YOLOX's 80 small sigmoid scores, the even remainder of a peaked fallback): two score-0.5
    detections of unrelated classes with the remainder spread over 86 classes already have
    BC ~ 0.6, so BC cannot separate "chair vs tv" from "chair vs bench". The cosine is dominated
    by the peaks: unrelated classes give ~0.03, a chair seen once as a bench (the bench report
    keeping part of its mass on chair) ~0.5-0.7, equal classes ~0.95+.
    None (no distribution) is similar to nothing: 0.
    """
    if p is None or q is None:
        return 0.0
    a = np.asarray(p, dtype=np.float64)
    b = np.asarray(q, dtype=np.float64)
    # np.linalg.norm's arithmetic (the flattened vector's dot product with itself, square-rooted)
    # without its call overhead: this runs for every candidate pair of every frame
    ar, br = a.ravel(), b.ravel()
    na = math.sqrt(float(ar.dot(ar)))
    nb = math.sqrt(float(br.dot(br)))
    if na <= 0 or nb <= 0 or not math.isfinite(na) or not math.isfinite(nb):
        return 0.0
    return min(max(float(np.dot(a, b)) / (na * nb), 0.0), 1.0)


def merge_class_probs(pa: np.ndarray | None, ga: float, pb: np.ndarray | None,
                      gb: float) -> tuple[np.ndarray | None, float]:
    """Class state of two merged objects: the Gamma-weighted mean of their distributions (each
    object's P is the mean of Gamma detections, so this is the mean over all of them), Gamma
    the sum. Equal weights when both Gammas are 0; a missing distribution yields the other."""
    ga, gb = max(0.0, float(ga)), max(0.0, float(gb))
    if pa is None and pb is None:
        return None, ga + gb
    if pa is None:
        return np.asarray(pb, dtype=np.float64).copy(), ga + gb
    if pb is None:
        return np.asarray(pa, dtype=np.float64).copy(), ga + gb
    wa, wb = (ga, gb) if ga + gb > 0 else (1.0, 1.0)
    p = (wa * np.asarray(pa, dtype=np.float64) + wb * np.asarray(pb, dtype=np.float64)) / (wa + wb)
    total = p.sum()
    return (p / total if total > 0 else p), ga + gb


def top_classes(probs: np.ndarray | None, k: int = 3) -> list[tuple[str, float]]:
    """The k most probable (class name, probability), for labels and the map file."""
    if probs is None:
        return []
    p = np.asarray(probs, dtype=np.float64)
    idx = np.argsort(-p, kind="stable")[:k]
    return [(CLASS_NAMES[i] if i < len(CLASS_NAMES) else f"class {i}", float(p[i])) for i in idx if p[i] > 0]


def semantic_state_bytes(probs_dtype: np.dtype | type = np.float32, num_classes: int = NUM_CLASSES) -> int:
    """Bytes of one object's semantic state: its distribution plus Gamma (same dtype)."""
    return int(np.dtype(probs_dtype).itemsize * (num_classes + 1))
