"""Class compatibility of map objects and detections (association, gates, duplicates)."""
from __future__ import annotations

import numpy as np

from .. import semantics
from ..classes import MOVING_OBJECT
from ..config import PipelineConfig
from ..frame import Detection
from .store import MapObject


class Compat:
    """``ok(o, det)``: may detection ``det`` be of object ``o``; one per frame (it caches each
    detection's class distribution)."""

    def __init__(self, cfg: PipelineConfig) -> None:
        self.cfg = cfg
        self._dists: dict[int, np.ndarray] = {}

    def ok(self, o: MapObject, det: Detection) -> bool:
        a = self.cfg.association
        # A motion-only box or an object known only as "moving object" has no class evidence: those
        # fall through to the class-id rules (else the semantic rule would split a person off its motion box).
        if (a.class_rule == "semantic" and o.class_probs is not None
                and det.class_id != MOVING_OBJECT and o.class_id != MOVING_OBJECT):
            q = self._dists.get(id(det))
            if q is None:  # once per detection and frame, not per candidate object
                q = self._dists[id(det)] = semantics.detection_distribution(det)
            return semantics.class_similarity(o.class_probs, q) >= self.cfg.semantics.min_similarity
        if o.class_id == det.class_id:
            return True  # dynamic and static of one base class are compatible (flag is separate)
        # A motion-only box may be any moving object, and a classified detection may be what an
        # unclassified moving object turns out to be (the paper would make a second object).
        if det.class_id == MOVING_OBJECT:
            return o.dynamic
        if o.class_id == MOVING_OBJECT:
            return det.dynamic
        return False


def same_kind(o: MapObject, p: MapObject, cfg: PipelineConfig) -> bool:
    """Two objects may be one: of one class, or with the semantic rule of class distributions as
    similar as association asks (a chair's segments taken by a bench's box start a "bench" on it)."""
    if o.class_id == p.class_id:
        return True
    if cfg.association.class_rule != "semantic":
        return False
    return semantics.class_similarity(o.class_probs, p.class_probs) >= cfg.semantics.min_similarity
