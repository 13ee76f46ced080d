"""Association (paper section 4): detections to map objects.

Step 1 (paper): a detection whose tracking id is an object's, within ``max_distance`` (and, with
``track_class_check``, of a compatible class). Step 2 (paper): among the objects not yet
associated, class-compatible ones within ``max_distance`` whose IoU of sizes (the detection's box
moved to the object's centre) exceeds ``min_iou``. The paper takes each detection's best-IoU
candidate; here the assignment is one-to-one, greedy over all candidate pairs by best score
(IoU - ``distance_weight`` x distance / max_distance), each detection and object used once.
"""
from __future__ import annotations

import numpy as np

from ..config import PipelineConfig
from ..frame import NO_TRACK
from ..kernels import mapping as mk
from . import gates
from .compat import Compat
from .store import Det, MapStore, centres_sizes


def associate(store: MapStore, cfg: PipelineConfig, compat: Compat, dets: list[Det]) -> dict[int, int]:
    """Detection index -> object id."""
    a = cfg.association
    md = a.max_distance
    pairs: dict[int, int] = {}
    used: set[int] = set()
    for i, d in enumerate(dets):  # step 1: tracking ids
        tid = d.detection.track_id
        if tid == NO_TRACK:
            continue
        oid = store.by_track.get(tid)
        if oid is None or oid in used:
            continue
        o = store.objects.get(oid)
        if o is None or o.track_id != tid or not gates.track_class_ok(cfg, compat, o, d.detection):
            continue
        if np.linalg.norm(o.position - d.position) < md:
            pairs[i] = oid
            used.add(oid)
    cands: list[tuple[float, int, int]] = []
    for i, d in enumerate(dets):  # step 2: class, distance, IoU of sizes
        if i in pairs:
            continue
        objs = [o for o in store.near(d.position - md, d.position + md) if o.id not in used]
        if not objs:
            continue
        P, S = centres_sizes(objs)
        dist = np.linalg.norm(P - d.position, axis=1)
        iou = iou_sizes(S, d.size)
        good = (dist < md) & (iou > a.min_iou) & ~gates.apart(cfg, objs, P, S, d)
        for k in np.nonzero(good)[0]:
            o = objs[k]
            if compat.ok(o, d.detection):
                cands.append((float(iou[k]) - a.distance_weight * float(dist[k]) / max(md, 1e-9), i, o.id))
    cands.sort(key=lambda c: (-c[0], c[1], c[2]))
    for _, i, oid in cands:
        if i in pairs or oid in used:
            continue
        pairs[i] = oid
        used.add(oid)
    return pairs


def iou_sizes(sizes: np.ndarray, size: np.ndarray) -> np.ndarray:
    """IoU of sizes of each row of ``sizes`` with ``size`` (geometry.iou_of_sizes, compiled)."""
    return mk.iou_sizes(np.ascontiguousarray(sizes, dtype=np.float64), np.asarray(size, dtype=np.float64))
