"""The object map of the main paper, section 4: transform, expectation, association, update.

``ObjectMap.update(segments, frame)`` runs the paper's steps per frame (also with no detections)
on the state in ``store.MapStore``; the rules beyond the paper are the named gates of ``gates.py``.
"""
from __future__ import annotations

import logging
import math

import numpy as np

from ..config import PipelineConfig
from ..frame import NO_TRACK, Detection, Frame, Segment, SkipRecord
from ..geometry import is_rigid
from ..results import DeletedObject, ObjectView
from . import duplicates, filters, gates, saved, update
from .association import associate
from .compat import Compat
from .expectation import Expectation, FrustumRays, expect
from .merger import OverSegmentationMerger
from .store import Det, Evidence, FrameView, MapObject, MapStore

log = logging.getLogger("semmap.map")


class ObjectMap:
    """The sparse object-oriented semantic map."""

    def __init__(self, cfg: PipelineConfig):
        self.cfg = cfg
        self.store = MapStore(cfg)
        self.skipped: list[SkipRecord] = []  # frames whose map update was skipped (no/bad pose)
        self.frames = 0  # frames whose map update ran
        self.last_time: float | None = None
        self.merger = OverSegmentationMerger(cfg.semantics, cfg.segmentation.voxel_size)
        self._frustum = FrustumRays()

    # ------------------------------------------------------------------ public
    def set_config(self, cfg: PipelineConfig) -> None:
        """Use a new config from the next update on; objects and filters are kept (filters read
        P_M and P_F from the config at each update). A new voxel size re-keys every object's
        evidence and reaches the merger."""
        old_leaf, leaf = float(self.cfg.segmentation.voxel_size), float(cfg.segmentation.voxel_size)
        self.cfg = cfg
        self.store.regrid(cfg)
        self.merger.set_config(cfg.semantics, leaf)
        if leaf != old_leaf:
            for o in self.store.objects.values():
                o.evidence.rekeyed(old_leaf, leaf)

    def forget_tracks(self) -> None:
        """Tracking ids restart when the tracker is rebuilt: drop the id index (objects keep theirs)."""
        self.store.by_track.clear()
        for o in self.store.objects.values():
            o.track_id = NO_TRACK
            self.store.touch_view(o, self.cfg)

    def get(self, oid: int) -> MapObject:
        return self.store.objects[oid]

    def __len__(self) -> int:
        return len(self.store.objects)

    def objects(self) -> list[ObjectView]:
        """The reported map: confirmed objects."""
        return list(self.store.views.values())

    def update(self, segments: list[Segment], frame: Frame, unsegmented: list[Detection] = (),
               floor: tuple[np.ndarray, float] | None = None) -> tuple[list[ObjectView], list[DeletedObject]]:
        """One frame. ``unsegmented``: this frame's detections that segmentation dropped (an
        expected object inside a compatible one's box is not missed). ``floor``: the frame's floor
        plane (camera frame ``(n, c)``, n down, as ``Segmenter.ground``) or None."""
        fv = self._frame_view(frame, floor)
        if fv is None:
            return self.objects(), []
        st, cfg, compat = self.store, self.cfg, Compat(self.cfg)
        dirty = set(st.flagged)  # their views must show expected/associated False again
        for oid in st.flagged:
            if (o := st.objects.get(oid)) is not None:
                o.expected = o.associated = False
        leaf = float(cfg.segmentation.voxel_size)
        dets = [d for d in (update.to_map(s, fv.T, leaf) for s in segments) if d is not None]  # (1)
        exp = expect(st, cfg, fv, self._frustum)  # (2)
        pairs = associate(st, cfg, compat, dets)  # (3) detection index -> object id
        for oid in exp.expected:  # (4) update
            st.objects[oid].expected = True
        for i, oid in pairs.items():
            update.apply(st, cfg, self.merger, st.objects[oid], dets[i], fv.t)
        if cfg.semantics.merge_enabled:
            self.merger.count_apart([(oid, dets[i].detection) for i, oid in pairs.items()
                                     if not st.objects[oid].dynamic])
        touched = set(pairs.values()) | self._misses(exp, fv, compat, unsegmented)
        for i, d in enumerate(dets):
            if (i not in pairs and gates.explained_by_map(st, cfg, compat, d) is None
                    and not gates.behind_occluder(st, cfg, compat, d, fv)):
                touched.add(update.create(st, cfg, d, fv.t).id)
        deleted = self._delete(touched, dirty, frame.index, fv.t)
        self._merge(touched, dirty, exp, dets, frame)
        dirty |= touched
        st.flagged = {oid for oid in touched if oid in st.objects
                      and (st.objects[oid].expected or st.objects[oid].associated)}
        for oid in dirty:
            if (o := st.objects.get(oid)) is not None:
                st.touch_view(o, cfg)
        return self.objects(), deleted

    def merge(self, keep_id: int, drop_id: int) -> None:
        """Fold object ``drop_id`` into ``keep_id`` (over-segmentation merge) and remove it."""
        duplicates.merge_objects(self.store, self.cfg, keep_id, drop_id)

    # ------------------------------------------------------------------ saved maps (map_io)
    def saved_state(self) -> dict:
        """What a saved map needs, beyond the reported views, for a later run to continue it."""
        return saved.saved_state(self.store, self.last_time)

    def load_saved(self, views: list[ObjectView], states: dict[int, dict] | None = None, *, next_id: int = 0,
                   time_shift: float = 0.0, world_from_map: np.ndarray | None = None,
                   voxel_size: float | None = None, floor: list[float] | None = None,
                   end_time: float | None = None) -> int:
        """Put a saved map's objects into this (empty of them) map; returns how many objects had
        their voxel evidence rebuilt.

        ``states`` (per id, ``saved_state``'s entries; None or a missing id: a version-1 file):
        filters, evidence, points and class state come back as saved; an object without one gets
        a fresh filter seeded at its ``last_seen``, no evidence or points, Gamma = its updates.
        ``time_shift`` (s) is added to every time; ``world_from_map`` (4x4 rigid) moves every
        object into this run's world frame; evidence saved under another ``voxel_size`` or moved
        is re-keyed to this map's grid. Tracking ids are not kept (the tracker starts again)."""
        n = saved.load_saved(self.store, self.cfg, views, states, time_shift, world_from_map, voxel_size, floor)
        self.store.next_id = max(self.store.next_id, int(next_id))
        if end_time is not None:
            t = float(end_time) + time_shift
            self.last_time = t if self.last_time is None else max(self.last_time, t)
        return n

    # ------------------------------------------------------------------ steps of update
    def _frame_view(self, frame: Frame, floor) -> FrameView | None:
        """The frame's view, or None (recorded in ``skipped``) without a finite rigid pose and time."""
        t, T = float(frame.timestamp), frame.world_from_camera
        reason = None
        if T is None:
            reason = "no camera pose: map not updated"
        elif np.shape(T) != (4, 4) or not np.all(np.isfinite(T)) or not is_rigid(np.asarray(T, float), tol=1e-3):
            reason = "camera pose not finite or not rigid: map not updated"
        elif not math.isfinite(t):
            reason = "timestamp not finite: map not updated"
        if reason is not None:
            self.skipped.append(SkipRecord(frame.index, "", reason))
            log.warning("frame %d: %s", frame.index, reason)
            return None
        T = np.asarray(T, dtype=float)
        if floor is not None:  # kept in the map frame: n_w . p = c_w on the floor
            n_w = T[:3, :3] @ np.asarray(floor[0], dtype=float)
            self.store.floor_w = (n_w, float(floor[1]) + float(n_w @ T[:3, 3]))
        self.frames += 1
        self.last_time = t if self.last_time is None else max(self.last_time, t)
        return FrameView(frame, T, t)

    def _misses(self, exp: Expectation, fv: FrameView, compat: Compat, unsegmented) -> set[int]:
        """Expected objects not associated get a miss, weighed by the depth at their stored points
        (empty place: ``p_miss_empty``; own surface seen, detected often enough: none); cut-off
        objects whose place shows empty too; unseen dynamic objects are predicted forward (a
        mover's object must not freeze where it was). Returns the touched ids."""
        st, cfg, t = self.store, self.cfg, fv.t
        touched: set[int] = set()
        missed = [oid for oid in exp.expected if not st.objects[oid].associated]
        seen_2d = gates.unsegmented_seen(st, cfg, compat, exp.seen, missed, list(unsegmented))
        for oid in missed:
            o = st.objects[oid]
            if oid not in seen_2d:
                place = gates.depth_evidence(o, cfg, fv, st.floor_w) if not o.dynamic else None
                o.missed_views += 1
                if not (place == "present" and gates.detected_enough(st, cfg, o)):
                    filters.missed(o, cfg, t, empty=place == "empty")
                touched.add(oid)
        for oid in exp.cut_off:
            o = st.objects[oid]
            if not o.dynamic and not o.associated and gates.depth_evidence(o, cfg, fv, st.floor_w) == "empty":
                filters.missed(o, cfg, t, empty=True)
                touched.add(oid)
        for oid in st.dynamic:
            o = st.objects[oid]
            if not o.associated and (not o.expected or oid in seen_2d):
                filters.predicted(o, t)
                touched.add(oid)
        return touched

    def _delete(self, touched: set[int], dirty: set[int], index: int, t: float) -> list[DeletedObject]:
        """Objects below ``delete_below``, and tentative ones after ``tentative_misses`` misses in a
        row (a false detection is not repeated; the filter's prior assumes the object existed).
        Tentative objects were never reported, so their deletion is not reported either."""
        st, pc = self.store, self.cfg.persistence
        deleted = []
        for oid in list(touched):
            o = st.objects[oid]
            confirmed = st.confirmed(o, self.cfg)
            if o.persistence < pc.delete_below or (not confirmed and o.misses >= pc.tentative_misses):
                view = st.remove(oid)
                if confirmed and view is not None:
                    deleted.append(DeletedObject(view, index, t))
                touched.discard(oid)
                dirty.discard(oid)
        return deleted

    def _merge(self, touched: set[int], dirty: set[int], exp: Expectation, dets: list[Det], frame: Frame) -> None:
        """Duplicates merged, then the over-segmentation merge on the objects in front within range
        (its cost independent of the map's size)."""
        st, cfg = self.store, self.cfg
        if cfg.association.merge_duplicates:
            for keep, drop in duplicates.duplicates(st, cfg, self.merger, touched):
                if keep in st.objects and drop in st.objects:
                    duplicates.merge_duplicate(st, cfg, keep, drop)
                    touched.add(keep)
                    touched.discard(drop)
                    dirty.discard(drop)
        if cfg.semantics.merge_enabled:
            near = [st.objects[i] for i in exp.in_front if i in st.objects]
            for keep, drop in self.merger.step(near, [d.detection for d in dets], frame):
                if keep in st.objects and drop in st.objects:
                    self.merge(keep, drop)
                    touched.add(keep)
                    dirty.discard(drop)


__all__ = ["ObjectMap", "MapObject", "Det", "Evidence"]
