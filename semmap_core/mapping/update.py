"""Transform and update (paper section 4): segments into the map frame, associated objects updated,
new objects made.

A static object's position and size are the update-weighted means of its detections' (the paper)
or, with ``box_rule`` 'evidence', the box of its voxels seen in enough of its detections (for all
but support furniture only the most-seen footprint group, ``evidence_link``). A dynamic object
takes the detection's position. The class is the arg-max of the fused class distribution
(Nakajima & Saito eq. 4), so one confused frame does not relabel an object.
"""
from __future__ import annotations

import math

import numpy as np

from .. import semantics
from ..classes import MOVING_OBJECT
from ..config import PipelineConfig
from ..frame import NO_TRACK, Detection, Segment
from ..geometry import transform_points, voxel_centroids
from ..kernels import common as kc
from . import filters, gates
from .merger import OverSegmentationMerger
from .projection import CORNERS
from .store import Det, Evidence, MapObject, MapStore


def to_map(seg: Segment, T: np.ndarray, leaf: float) -> Det | None:
    """The segment in the map frame: its points moved, its box re-fitted there (the camera box's
    corners moved would inflate it under rotation), its centre moved (paper); None if not finite."""
    pts = np.asarray(seg.points, dtype=np.float64).reshape(-1, 3)
    finite = np.isfinite(pts)
    if not finite.all():
        pts = pts[finite.all(axis=1)]
    if len(pts):
        pm = transform_points(T, pts)
        lo, hi = kc.aabb(pm)
    else:
        corners = np.asarray(seg.box_min) + (np.asarray(seg.box_max) - np.asarray(seg.box_min)) * (CORNERS + 0.5)
        pm = np.empty((0, 3))
        cw = transform_points(T, corners)
        lo, hi = cw.min(axis=0), cw.max(axis=0)
    pos = transform_points(T, np.asarray(seg.center, dtype=np.float64).reshape(1, 3))[0]
    if not (math.isfinite(pos[0]) and math.isfinite(pos[1]) and math.isfinite(pos[2])):
        return None
    size = np.maximum(hi - lo, leaf)  # a single voxel still has its extent: IoU needs a size
    return Det(seg.detection, pos, size, pm.astype(np.float32), float(seg.box_fit), float(seg.center[2]))


def apply(store: MapStore, cfg: PipelineConfig, merger: OverSegmentationMerger, o: MapObject, d: Det,
          t: float) -> None:
    """Update an associated object with its detection."""
    det = d.detection
    o.associated = True
    o.class_probs, o.gamma = semantics.fuse_class_probs(o.class_probs, o.gamma, det, cfg.semantics)
    o.class_id = class_of(o, det)
    if det.dynamic != o.dynamic:
        if not det.dynamic and not gates.back_in_place(o, d, cfg):
            o.evidence = Evidence()  # a mover's old voxels say nothing about where it stops
        # The survival prior is per type (paper: 0.001 /s static, 1.5 /s dynamic): a fresh filter.
        o.dynamic = det.dynamic
        o.filter = filters.fresh_filter(cfg, o.dynamic, t)  # this detection is folded in below
        (store.dynamic.add if o.dynamic else store.dynamic.discard)(o.id)
    if det.track_id != NO_TRACK:
        if o.track_id != NO_TRACK and store.by_track.get(o.track_id) == o.id:
            del store.by_track[o.track_id]
        o.track_id = det.track_id
        store.by_track[det.track_id] = o.id
    n, before = o.updates, o.position.copy()
    o.position = d.position.copy() if o.dynamic else (n * o.position + d.position) / (n + 1)
    o.size = (n * o.size + d.size) / (n + 1)
    o.updates = n + 1
    if not o.dynamic:
        evidence_update(store, cfg, o, d)
        if o.apart_anchor is None:
            o.apart_anchor = before
        if np.linalg.norm(o.position - o.apart_anchor) > cfg.semantics.apart_jump:
            # it stands on something else now: the frames it was seen apart were about what it was before
            merger.forget_apart({o.id})
            o.apart_anchor = o.position.copy()
    o.last_seen = t
    o.misses = 0
    filters.detected(o, cfg, t)
    if o.dynamic:
        o.trajectory.append(t, o.position)
        o.points = cap_points(d.points, cfg)  # a mover's old points are stale
    elif cfg.association.box_rule != "evidence":
        o.points = cap_points(np.concatenate([o.points, d.points]), cfg, merge=True)
    store.grid.move(o.id, o.position)


def create(store: MapStore, cfg: PipelineConfig, d: Det, t: float) -> MapObject:
    """A new object from an unassociated detection."""
    det = d.detection
    oid = store.next_id
    store.next_id += 1
    probs, gamma = semantics.fuse_class_probs(None, 0.0, det, cfg.semantics)
    f = filters.new_filter(cfg, det.dynamic, t)
    o = MapObject(id=oid, class_id=det.class_id, dynamic=det.dynamic, track_id=det.track_id,
                  position=d.position.copy(), size=d.size.copy(), updates=1, filter=f,
                  persistence=f.predict(t), first_seen=t, last_seen=t,
                  points=cap_points(d.points, cfg), class_probs=probs, gamma=gamma)
    o.associated = True
    if o.dynamic:
        o.trajectory.append(t, o.position)
    else:
        evidence_update(store, cfg, o, d)
    store.add(o)
    return o


def evidence_update(store: MapStore, cfg: PipelineConfig, o: MapObject, d: Det) -> None:
    """Static object, box_rule 'evidence': count the detection's voxels; the box (and position, its
    centre) is the box of the well-supported voxels, the points their centres."""
    a = cfg.association
    if a.box_rule != "evidence":
        return
    o.evidence.add(d.points, cfg.segmentation.voxel_size, a.max_voxels)
    centres = fit_evidence_box(store, cfg, o)
    if centres is not None:
        o.points = cap_points(centres, cfg)


def fit_evidence_box(store: MapStore, cfg: PipelineConfig, o: MapObject) -> np.ndarray | None:
    """Position and size from the box of the object's well-supported voxels; those voxels' centres
    (None: none yet). Support furniture keeps all groups: its legs and its top's ends are far
    apart and seen unequally, and the groups would cut it."""
    a = cfg.association
    link = 0.0 if o.class_id in store.supports else a.evidence_link
    lo, hi, centres = o.evidence.supported(a.evidence_fraction, cfg.segmentation.voxel_size, link,
                                           None if store.floor_w is None else store.floor_w[0])
    if not len(centres):
        return None
    o.position, o.size = (lo + hi) / 2, hi - lo
    return centres


def class_of(o: MapObject, det: Detection) -> int:
    """The object's class after an association: the arg-max of its fused distribution (the paper
    sets the detection's, but the tracking-id step ignores class and a detector confuses chair and
    bench in single frames). A motion-only box carries no class: the object keeps its own, and an
    unclassified moving object takes the first real class it is detected as."""
    if o.class_probs is None:
        return o.class_id if det.class_id == MOVING_OBJECT else det.class_id
    p = np.asarray(o.class_probs, dtype=float)
    if det.class_id != MOVING_OBJECT or o.class_id != MOVING_OBJECT:
        p = p.copy()
        p[MOVING_OBJECT] = -1.0
    best = int(np.argmax(p))
    if o.class_id == MOVING_OBJECT and det.class_id != MOVING_OBJECT and p[best] <= 0:
        return det.class_id
    return best


def cap_points(pts: np.ndarray, cfg: PipelineConfig, merge: bool = False) -> np.ndarray:
    """Map-frame points, voxel-downsampled (when merging views) and capped by an even stride
    (deterministic and spatially spread: the points are voxel-sorted)."""
    pts = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
    if merge and len(pts):
        pts = voxel_centroids(pts, cfg.segmentation.voxel_size)
    cap = cfg.association.max_points
    if len(pts) > cap:
        pts = pts[np.linspace(0, len(pts) - 1, cap).astype(int)]
    return pts
