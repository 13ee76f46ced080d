"""Saved maps (``map_io``): what a later run needs to continue a map, and putting it back."""
from __future__ import annotations

import numpy as np

from ..config import PipelineConfig
from ..frame import NO_TRACK
from ..geometry import transform_points
from ..persistence import PersistenceFilter
from ..results import ObjectView
from . import filters
from .store import MapObject, MapStore, view_of
from .update import fit_evidence_box


def saved_state(store: MapStore, last_time: float | None) -> dict:
    """Per reported object its filter's state, voxel evidence, stored points and whole class state;
    the next id, the last frame's time and the floor. Tentative objects are left out."""
    objects = {}
    for oid in store.views:
        o = store.objects[oid]
        objects[oid] = {"filter": o.filter.state(), "points": np.asarray(o.points, np.float32).reshape(-1, 3),
                        "evidence_keys": o.evidence.keys.copy(), "evidence_counts": o.evidence.counts.copy(),
                        "class_probs": None if o.class_probs is None else np.asarray(o.class_probs, float).copy(),
                        "gamma": float(o.gamma), "misses": int(o.misses), "missed_views": int(o.missed_views)}
    floor = None
    if store.floor_w is not None:
        floor = [float(x) for x in store.floor_w[0]] + [float(store.floor_w[1])]
    return {"objects": objects, "next_id": int(store.next_id), "end_time": last_time, "floor": floor}


def _restored(cfg: PipelineConfig, v: ObjectView, st: dict | None, time_shift: float,
              T: np.ndarray | None) -> MapObject:
    """One saved object in this run's frame and clock (evidence not yet set)."""
    R, tr = (np.eye(3), np.zeros(3)) if T is None else (T[:3, :3], T[:3, 3])
    pos = np.asarray(v.position, float) if T is None else R @ np.asarray(v.position, float) + tr
    # An axis-aligned box rotated: the axis-aligned box around it.
    size = np.asarray(v.size, float) if T is None else np.abs(R) @ np.asarray(v.size, float)
    traj = np.asarray(v.trajectory, float).reshape(-1, 4).copy()
    traj[:, 0] += time_shift
    if T is not None and len(traj):
        traj[:, 1:] = traj[:, 1:] @ R.T + tr
    first, last = float(v.first_seen) + time_shift, float(v.last_seen) + time_shift
    if st is not None:
        f = PersistenceFilter.from_state(st["filter"], time_shift)
        probs, gamma = st.get("class_probs"), float(st.get("gamma", 0.0))
        misses, missed_views = int(st.get("misses", 0)), int(st.get("missed_views", 0))
        points = np.asarray(st.get("points", np.empty((0, 3))), np.float32).reshape(-1, 3)
        if T is not None and len(points):
            points = transform_points(T, points).astype(np.float32)
    else:
        f = filters.new_filter(cfg, bool(v.dynamic), last)
        probs, gamma, misses, missed_views = v.class_probs, float(v.updates), 0, 0
        points = np.empty((0, 3), np.float32)
    o = MapObject(id=int(v.id), class_id=int(v.class_id), dynamic=bool(v.dynamic), track_id=NO_TRACK,
                  position=pos, size=size, updates=int(v.updates), filter=f,
                  persistence=f.predict(last) if st is None else float(v.persistence),
                  first_seen=first, last_seen=last, points=points,
                  class_probs=None if probs is None else np.asarray(probs, float).copy(), gamma=gamma,
                  misses=misses, missed_views=missed_views)
    o.trajectory.extend(traj)
    return o


def load_saved(store: MapStore, cfg: PipelineConfig, views: list[ObjectView], states: dict[int, dict] | None,
               time_shift: float, world_from_map: np.ndarray | None, voxel_size: float | None,
               floor: list[float] | None) -> int:
    """Put a saved map's objects into ``store`` (see ``ObjectMap.load_saved``); returns how many
    objects had their voxel evidence rebuilt (another voxel size or a transform)."""
    T = None if world_from_map is None else np.asarray(world_from_map, dtype=float)
    if T is not None and np.allclose(T, np.eye(4), rtol=0.0, atol=0.0):
        T = None
    leaf = float(cfg.segmentation.voxel_size)
    old_leaf = leaf if voxel_size is None else float(voxel_size)
    states = states or {}
    rebuilt: list[MapObject] = []
    for v in views:
        if v.id in store.objects:
            raise ValueError(f"object id {v.id} is already in the map")
        st = states.get(v.id)
        o = _restored(cfg, v, st, time_shift, T)
        keys = np.asarray(st.get("evidence_keys", ()) if st else (), np.int64)
        if len(keys):
            o.evidence.keys, o.evidence.counts = keys.copy(), np.asarray(st["evidence_counts"], np.int64).copy()
            if T is not None or old_leaf != leaf:
                o.evidence.rekeyed(old_leaf, leaf, T)
                rebuilt.append(o)
        store.add(o)
        store.views[o.id] = view_of(o)
    if floor is not None:
        R, tr = (np.eye(3), np.zeros(3)) if T is None else (T[:3, :3], T[:3, 3])
        n, c = R @ np.asarray(floor[:3], float), float(floor[3])
        store.floor_w = (n, c + float(n @ tr))
    if cfg.association.box_rule == "evidence":
        # The box from the rebuilt evidence, as after a detection; the points stay the saved ones
        # moved (exact, where the new grid's voxel centres would be off by up to a voxel).
        for o in rebuilt:
            if not o.dynamic:
                fit_evidence_box(store, cfg, o)
                store.grid.move(o.id, o.position)
                store.views[o.id] = view_of(o)
    store.next_id = max([store.next_id] + [i + 1 for i in store.objects])
    return len(rebuilt)
