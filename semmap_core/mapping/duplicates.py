"""Merging map objects: two views of one static object (``merge_duplicates``, not in the paper,
which never joins a duplicate again) and the over-segmentation merge's fold of one object into
another (``merge_objects``).

A detection that does not associate (its segment took in part of a neighbour, or another
detection took the object in this frame) founds a second object on top of the first. Two static
objects of one kind (``compat.same_kind``) are duplicates when each centre lies inside the other's
box (scaled by ``duplicate_shrink``) or the smaller box lies ``duplicate_inside`` in the larger,
unless the over-segmentation merger has seen them apart; two neighbours (chairs around a table)
stand side by side, not inside each other. The one with more updates is kept.
"""
from __future__ import annotations

import numpy as np

from .. import semantics
from ..config import PipelineConfig
from ..frame import NO_TRACK
from ..geometry import overlap_aabb
from .compat import same_kind
from .merger import OverSegmentationMerger
from .store import MapObject, MapStore, Trajectory, view_of
from .update import cap_points, fit_evidence_box


def duplicates(store: MapStore, cfg: PipelineConfig, merger: OverSegmentationMerger,
               touched: set[int]) -> list[tuple[int, int]]:
    """(keep, drop) pairs of static objects of one kind that are one object twice."""
    f = 0.5 * cfg.association.duplicate_shrink
    out: list[tuple[int, int]] = []
    gone: set[int] = set()
    for oid in sorted(touched):
        o = store.objects.get(oid)
        if o is None or o.dynamic or oid in gone:
            continue
        half = o.size / 2
        for j in store.grid.query_box(o.position - half, o.position + half):
            if j == oid or j in gone:
                continue
            p = store.objects[j]
            if p.dynamic or not same_kind(o, p, cfg):
                continue
            dp = np.abs(p.position - o.position)
            if (np.all(dp <= f * o.size) and np.all(dp <= f * p.size)) or inside_other(cfg, merger, o, p):
                keep, drop = (oid, j) if (o.updates, -oid) >= (p.updates, -j) else (j, oid)
                out.append((keep, drop))
                gone.add(drop)
                if drop == oid:
                    break
    return out


def inside_other(cfg: PipelineConfig, merger: OverSegmentationMerger, o: MapObject, p: MapObject) -> bool:
    """The smaller of two objects lies ``duplicate_inside`` (share of its volume) inside the other's
    box and the merger has not seen them apart: a piece of the other mapped again."""
    g = cfg.association.duplicate_inside
    if g <= 0 or merger.seen_apart(o.id, p.id):
        return False
    small, big = (o, p) if np.prod(o.size) <= np.prod(p.size) else (p, o)
    common = overlap_aabb(small.position - small.size / 2, small.position + small.size / 2,
                          big.position - big.size / 2, big.position + big.size / 2)
    return float(common) >= g * float(np.prod(np.maximum(small.size, 1e-12)))


def merge_objects(store: MapStore, cfg: PipelineConfig, keep_id: int, drop_id: int) -> None:
    """Fold ``drop_id`` into ``keep_id`` and remove it: the box enclosing both boxes (two parts of
    one object), points united and downsampled again, evidence summed, class state by
    ``semantics.merge_class_probs``; the kept object's filter stays (the merger keeps the one with
    more updates)."""
    a, b = store.objects[keep_id], store.objects[drop_id]
    lo = np.minimum(a.position - a.size / 2, b.position - b.size / 2)
    hi = np.maximum(a.position + a.size / 2, b.position + b.size / 2)
    a.size = hi - lo
    a.position = (hi + lo) / 2
    a.updates += b.updates
    a.missed_views += b.missed_views
    a.points = cap_points(np.concatenate([a.points, b.points]), cfg, merge=True)
    if len(b.evidence):
        a.evidence.merge(b.evidence.keys, b.evidence.counts, cfg.association.max_voxels)
    a.class_probs, a.gamma = semantics.merge_class_probs(a.class_probs, a.gamma, b.class_probs, b.gamma)
    if a.class_probs is not None and cfg.association.class_rule == "semantic":
        a.class_id = int(np.argmax(a.class_probs))
    a.first_seen = min(a.first_seen, b.first_seen)
    a.last_seen = max(a.last_seen, b.last_seen)
    if len(b.trajectory):
        rows = np.concatenate([a.trajectory.array(), b.trajectory.array()])
        rows = rows[np.argsort(rows[:, 0], kind="stable")]
        a.trajectory = Trajectory()
        a.trajectory.extend(rows)
    if a.track_id == NO_TRACK and b.track_id != NO_TRACK:
        a.track_id = b.track_id
    store.remove(drop_id)
    if a.track_id != NO_TRACK:
        store.by_track[a.track_id] = a.id
    store.grid.move(a.id, a.position)
    store.touch_view(a, cfg)


def merge_duplicate(store: MapStore, cfg: PipelineConfig, keep_id: int, drop_id: int) -> None:
    """Two views of one static object: evidence summed (the box then comes from it) or, with
    box_rule 'mean', the update-weighted mean of the two boxes."""
    a, b = store.objects[keep_id], store.objects[drop_id]
    n, m = a.updates, b.updates
    pos = (n * a.position + m * b.position) / (n + m)
    size = (n * a.size + m * b.size) / (n + m)
    had_view = drop_id in store.views
    merge_objects(store, cfg, keep_id, drop_id)
    a.position, a.size = pos, size
    if cfg.association.box_rule == "evidence":
        fit_evidence_box(store, cfg, a)
    if had_view and a.id not in store.views:
        store.views[a.id] = view_of(a)
    store.grid.move(a.id, a.position)
    store.touch_view(a, cfg)
