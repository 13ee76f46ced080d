"""The object map of the main paper, section 4: transform, expectation, association, update.

Per frame (also with no detections) ``ObjectMap.update(segments, frame)``:

1. transform each segment (camera frame) to the map frame with ``frame.world_from_camera``;
2. expectation: mark the objects that should be seen in this image;
3. association: by tracking id + distance, else by class + distance + IoU of sizes;
4. update positions, sizes, persistence filters; new objects; deletions.

Readings of the paper and improvements on it are commented where they are made; in short:
expectation also skips occluded objects, objects mostly outside the image and objects too small
to be detected; association is one-to-one (greedy by best score = IoU - distance_weight x
distance / max_distance); the class is the arg-max of the fused class distribution; a static
object's box (and position, its centre) comes from voxel evidence (``_Evidence``,
``association.box_rule``, 'mean' = the paper); new static objects are reported after
``confirm_updates`` associations and dropped silently after ``tentative_misses`` misses before.
Objects live in
a uniform grid (``_Grid``) so that expectation and association look only at the cells near the
camera and the detections: the cost of a frame depends on the objects nearby, not on the map's
size (5,000 objects cost about what 100 do).
"""
from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass, field

import numpy as np

from . import semantics
from .kernels import common as kc
from .kernels import mapping as mk
from .classes import MOVING_OBJECT, SUPPORT_CLASSES, class_id
from .config import PipelineConfig
from .frame import NO_TRACK, Detection, Frame, Segment, SkipRecord
from .geometry import invert_pose, iou_pair, is_rigid, overlap_aabb, transform_points, voxel_indices, voxel_keys
from .persistence import PersistenceFilter, make_filter
from .results import DeletedObject, ObjectView
from .segmentation import max_extent_by_id, voxel_downsample

log = logging.getLogger("semmap.map")

# Box corner signs, for the projected 2D box of an object's 3D box.
_CORNERS = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)])
# Half-width in pixels of the depth window read at an object's projected centre (a 5x5 median
# is robust to single invalid or edge pixels, which a one-pixel read is not).
_DEPTH_WINDOW = 2
# An expected object's place is empty when this fraction of its points (at least _EMPTY_MIN of
# them in view and not hidden, those within _EMPTY_FLOOR of the floor left out: where a removed
# chair stood the floor still shows its footprint) see depth more than _EMPTY_MARGIN behind them
# (``_depth_evidence``).
_EMPTY_FRACTION, _EMPTY_MIN, _EMPTY_MARGIN, _EMPTY_FLOOR = 0.8, 10, 0.15, 0.1


class _Trajectory:
    """Growing (K, 4) array of t, x, y, z rows; capacity doubles so appends are amortised O(1)."""

    def __init__(self) -> None:
        self._buf = np.empty((8, 4))
        self._n = 0

    def append(self, t: float, p: np.ndarray) -> None:
        if self._n == len(self._buf):
            self._buf = np.concatenate([self._buf, np.empty_like(self._buf)])
        self._buf[self._n, 0] = t
        self._buf[self._n, 1:] = p
        self._n += 1

    def extend(self, rows: np.ndarray) -> None:
        for r in rows:
            self.append(float(r[0]), r[1:])

    def array(self) -> np.ndarray:
        return self._buf[: self._n].copy()

    def __len__(self) -> int:
        return self._n


class _Evidence:
    """Per static object: how many of its detections hit each map voxel (sorted packed keys + counts).

    Why (not in the paper): the paper's position is the weighted mean of the detections' cluster
    centres and its size the mean of their boxes. A cluster centre is the centroid of the
    *visible surface* (the top of a table, the front of a fridge) and a cluster often carries some
    floor or a neighbour, so that mean sits 0.15-0.35 m from the object's box centre in the
    simulator. Counting, per voxel, the detections that saw it and taking the box of the voxels
    hit by at least ``evidence_fraction`` x the best-hit voxel's count keeps what is seen again
    and again from different views (the object) and drops what only some views contain (floor
    around it, a neighbour). The paper says the object's box is centred on its position; we keep
    that, with both taken from this box."""

    def __init__(self) -> None:
        self.keys = np.zeros(0, np.int64)
        self.counts = np.zeros(0, np.int64)

    def add(self, pts: np.ndarray, leaf: float, cap: int) -> None:
        if not len(pts):
            return
        new = kc.unique_voxel_keys(np.ascontiguousarray(pts), float(leaf))  # np.unique(geometry.voxel_keys(pts, leaf))
        self.merge(new, np.ones(len(new), np.int64), cap)

    def merge(self, keys: np.ndarray, counts: np.ndarray, cap: int) -> None:
        """Add ``counts`` at sorted unique ``keys`` (a merge of two sorted lists, no re-sort)."""
        self.keys, self.counts = mk.merge_counts(self.keys, self.counts, np.asarray(keys, np.int64),
                                                      np.asarray(counts, np.int64))
        if cap and len(self.keys) > cap:
            keep = np.sort(np.argsort(-self.counts, kind="stable")[:cap])
            self.keys, self.counts = self.keys[keep], self.counts[keep]

    def supported(self, frac: float, leaf: float, link: float = 0.0, up: np.ndarray | None = None,
                  keep: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The voxels hit at least max(1, ``frac`` x the best-hit voxel's count) times: their
        bounds (lo, hi) and their centres (float32; none when there is no evidence yet).

        With ``link`` > 0 and the vertical ``up`` (unit, map frame) known, only the voxels whose
        footprint (the ``leaf`` cell its centre projects into along ``up``) lies in the most-hit
        single-linkage group of footprints (distance <= ``link``) are kept. Why: a chair's clusters
        often hold some of the chair beside it (both touch the table) often enough for those voxels
        to pass ``frac``, but that chair stands on a footprint of its own. Footprints, not 3D groups: a chair's seat and
        its back, or its legs, stand over one another even where few of their voxels are supported.
        ``keep``: a mask of the voxels to consider (``ObjectMap._owned``), all when None."""
        keys, counts = (self.keys, self.counts) if keep is None else (self.keys[keep], self.counts[keep])
        if link <= 0 or up is None:
            return mk.supported_voxels(keys, counts, float(frac), float(leaf))
        return mk.supported_footprint(keys, counts, float(frac), float(leaf),
                                           np.ascontiguousarray(up, dtype=np.float64), float(link))

    def shares(self, keys: np.ndarray, updates: int) -> np.ndarray:
        """Per key of ``keys`` (sorted): the share of this object's ``updates`` detections that hit
        it (0 where none did)."""
        if not len(self.keys) or not len(keys):
            return np.zeros(len(keys))
        return mk.counts_at(self.keys, self.counts, np.asarray(keys, np.int64)) / max(1, updates)

    def seen_fraction(self, keys: np.ndarray) -> float:
        """The share of ``keys`` (sorted unique voxel keys) that some detection of this object hit."""
        return float((self.shares(keys, 1) > 0).mean()) if len(keys) else 0.0

    def __len__(self) -> int:
        return len(self.keys)


@dataclass
class MapObject:
    """One object of the map (the paper's o_n plus what H7's semantics need)."""

    id: int
    class_id: int
    dynamic: bool
    track_id: int
    position: np.ndarray  # (3,) map frame
    size: np.ndarray  # (3,) axis-aligned extent
    updates: int
    filter: object  # persistence.PersistenceFilter
    persistence: float
    first_seen: float
    last_seen: float
    trajectory: _Trajectory = field(default_factory=_Trajectory)
    points: np.ndarray = field(default_factory=lambda: np.empty((0, 3), np.float32))  # map frame
    class_probs: np.ndarray | None = None
    gamma: float = 0.0
    evidence: _Evidence = field(default_factory=_Evidence)  # static objects' voxel hit counts
    misses: int = 0  # expected-but-missed frames since the last association
    missed_views: int = 0  # expected-but-missed frames in all (presence-evidence ones included)
    apart_anchor: np.ndarray | None = None  # static: its position when its apart counts began (``_JUMP``)
    expected: bool = False
    associated: bool = False


@dataclass
class _Det:
    """A segmented detection in the map frame."""

    detection: Detection
    position: np.ndarray
    size: np.ndarray
    points: np.ndarray
    fit: float = 1.0  # the segment's box_fit
    depth: float = float("nan")  # the segment centre's depth in the camera frame (its z there)


class _Grid:
    """Uniform voxel hash of object centres: cell -> set of object ids."""

    def __init__(self, cell: float) -> None:
        self.cell = float(cell)
        self.cells: dict[tuple[int, int, int], set[int]] = {}
        self.where: dict[int, tuple[int, int, int]] = {}
        # the occupied cells' keys (C, 3) and id sets for query_box's scan; None after a cell is
        # added or removed (the sets themselves are shared, so ids moving within cells need nothing)
        self._occupied: tuple[np.ndarray, list[set[int]]] | None = None

    def _cell(self, k: tuple[int, int, int]) -> set[int]:
        s = self.cells.get(k)
        if s is None:
            s = self.cells[k] = set()
            self._occupied = None
        return s

    def key(self, p: np.ndarray) -> tuple[int, int, int]:
        c = self.cell
        return (math.floor(p[0] / c), math.floor(p[1] / c), math.floor(p[2] / c))

    def insert(self, oid: int, p: np.ndarray) -> None:
        k = self.key(p)
        self._cell(k).add(oid)
        self.where[oid] = k

    def move(self, oid: int, p: np.ndarray) -> None:
        k = self.key(p)
        old = self.where.get(oid)
        if old == k:
            return
        if old is not None:
            self._discard(oid, old)
        self._cell(k).add(oid)
        self.where[oid] = k

    def remove(self, oid: int) -> None:
        old = self.where.pop(oid, None)
        if old is not None:
            self._discard(oid, old)

    def _discard(self, oid: int, k: tuple[int, int, int]) -> None:
        s = self.cells.get(k)
        if s is not None:
            s.discard(oid)
            if not s:
                del self.cells[k]
                self._occupied = None

    def query_box(self, lo: np.ndarray, hi: np.ndarray) -> list[int]:
        """Ids of objects whose cell overlaps the axis-aligned box [lo, hi]."""
        k0, k1 = self.key(lo), self.key(hi)
        n = (k1[0] - k0[0] + 1) * (k1[1] - k0[1] + 1) * (k1[2] - k0[2] + 1)
        out: list[int] = []
        if n > len(self.cells):
            # A huge query box over a sparse map: cheaper to test the occupied cells, all at once
            # (in the dict's order, as a scan of it would give them).
            if self._occupied is None:
                self._occupied = (np.array(list(self.cells), dtype=np.int64).reshape(-1, 3), list(self.cells.values()))
            keys, sets = self._occupied
            hit = ((keys >= k0) & (keys <= k1)).all(axis=1)
            for i in np.flatnonzero(hit).tolist():
                out.extend(sets[i])
            return out
        cells = self.cells
        for x in range(k0[0], k1[0] + 1):
            for y in range(k0[1], k1[1] + 1):
                for z in range(k0[2], k1[2] + 1):
                    ids = cells.get((x, y, z))
                    if ids:
                        out.extend(ids)
        return out


def _grid_cell(cfg: PipelineConfig) -> float:
    # Association looks +-max_distance around a detection (3 cells per axis at most); expectation
    # looks at the frustum's bounding box (about 2 * range / cell cells per axis). A cell of
    # max(max_distance, range / 5) keeps both queries to a few hundred cells at most.
    a = cfg.association
    return max(a.max_distance, a.expectation_range / 5.0, 0.05)


# ``_owned``: neighbours are looked for this far (m) beyond a box (a couch's centre lies ~1 m
# from its arm), and take a voxel when their share of detections hitting it is this many times
# the object's own (at 1, issue-8 seed 4 got a second chair object beside a table).
_OWNER_REACH = 1.0
_OWNER_MARGIN = 2.0
# A segment that fills its detection's box this well (IoU with its projection) is the detected
# object even inside another object's box: a plant beside a fridge whose box took it in (0.7-0.97,
# issue-8 seed 1); the chair-back pieces in a plant's box behind them fit it 0.15-0.57.
_EXPLAINED_FIT = 0.6
# ``_in_front_of``: a segment filling less of its box than this (box_fit) that lies well in front
# of a compatible object is the thing in front of it (the laptop's case: fit 0.13). At 0.6
# (``_EXPLAINED_FIT``) the seats of chairs in front of mapped chairs (fit 0.2-0.47) were kept from
# their own objects and issue-8 seed 10 got a second chair object; asking also that the box match
# the far object's projected box (``_HIDDEN_IOU``) lost the laptop's case.
_FRONT_FIT = 0.2
# ``_behind_occluder``: smallest IoU of a detection's box with a hidden object's projected box,
# and how far (times the expectation range) hidden objects are looked for.
_HIDDEN_IOU, _HIDDEN_RANGE = 0.3, 2.0
# A static object whose box has moved this far (m) from where it was when the merger last started
# counting its apart frames stands on something else now (its track id moved to the neighbour,
# issue-8 seed 9; or it crept there over a few updates): the merger forgets that it saw it apart
# from others (``MapObject.apart_anchor``).
_JUMP = 0.5


class ObjectMap:
    """The sparse object-oriented semantic map."""

    def __init__(self, cfg: PipelineConfig):
        self.cfg = cfg
        self._objects: dict[int, MapObject] = {}
        self._next_id = 1
        self._by_track: dict[int, int] = {}  # tracking id -> object id
        self._dynamic: set[int] = set()  # ids of dynamic objects (predicted forward when unseen)
        self._grid = _Grid(_grid_cell(cfg))
        self._views: dict[int, ObjectView] = {}  # reported (confirmed) objects' current views
        self._floor_w: tuple[np.ndarray, float] | None = None  # the last floor seen (map frame, n down)
        self._supports = {class_id(name) for name in SUPPORT_CLASSES}  # no footprint groups (evidence_link)
        self._max_extent = max_extent_by_id()  # see _implausible
        self._flagged: set[int] = set()  # ids whose view shows expected/associated from last frame
        # this frame's expected objects: (u, v, centre depth z, depth seen there), from _expectation
        self._seen: dict[int, tuple[float, float, float, float]] = {}
        self._cut_off: list[int] = []  # this frame's objects in view but cut off by the border (_expectation)
        self.skipped: list[SkipRecord] = []  # frames whose map update was skipped (no/bad pose)
        self.frames = 0  # frames whose map update ran
        self.last_time: float | None = None
        self.merger = semantics.OverSegmentationMerger(cfg.semantics, cfg.segmentation.voxel_size)
        self._distributions: dict[int, np.ndarray] = {}
        self._rays: tuple | None = None  # (camera key, the view frustum's 9 corner rays), see _expectation

    # ------------------------------------------------------------------ public
    def set_config(self, cfg: PipelineConfig) -> None:
        """Use a new config from the next update on (objects and filters are kept; filters keep
        the P_M / P_F / prior they were made with, new objects get the new ones)."""
        self.cfg = cfg
        if _grid_cell(cfg) != self._grid.cell:
            self._grid = _Grid(_grid_cell(cfg))
            for o in self._objects.values():
                self._grid.insert(o.id, o.position)
        self.merger.cfg = cfg.semantics

    def forget_tracks(self) -> None:
        """Tracking ids restart when the tracker is rebuilt: drop the id index (objects keep theirs)."""
        self._by_track.clear()
        for o in self._objects.values():
            o.track_id = NO_TRACK
            self._touch_view(o)

    @property
    def _objects_list(self) -> list[MapObject]:
        return list(self._objects.values())

    def get(self, oid: int) -> MapObject:
        return self._objects[oid]

    def __len__(self) -> int:
        return len(self._objects)

    def objects(self) -> list[ObjectView]:
        """The reported map: confirmed objects (see ``_confirmed``)."""
        return list(self._views.values())

    def update(self, segments: list[Segment], frame: Frame, unsegmented: list[Detection] = (),
               floor: tuple[np.ndarray, float] | None = None) -> tuple[list[ObjectView], list[DeletedObject]]:
        """One frame. ``unsegmented``: this frame's detections that segmentation dropped; an
        expected object inside the box of a compatible one is not counted as missed (not in the
        paper: the detector saw it, only its 3D segment failed or went to an object in front).
        ``floor``: the frame's floor plane (camera frame ``(n, c)``, n pointing down, as
        ``Segmenter.ground``) or None; the map keeps the last one in the map frame."""
        t = float(frame.timestamp)
        T = frame.world_from_camera
        reason = None
        if T is None:
            reason = "no camera pose: map not updated"
        elif np.shape(T) != (4, 4) or not np.all(np.isfinite(T)) or not is_rigid(np.asarray(T, float), tol=1e-3):
            reason = "camera pose not finite or not rigid: map not updated"
        elif not math.isfinite(t):
            reason = "timestamp not finite: map not updated"
        if reason is not None:
            rec = SkipRecord(frame.index, "", reason)
            self.skipped.append(rec)
            log.warning("frame %d: %s", frame.index, reason)
            return self.objects(), []
        T = np.asarray(T, dtype=float)
        if floor is not None:
            n_w = T[:3, :3] @ np.asarray(floor[0], dtype=float)
            self._floor_w = (n_w, float(floor[1]) + float(n_w @ T[:3, 3]))  # n_w . p = c_w on the floor
        self.frames += 1
        self.last_time = t if self.last_time is None else max(self.last_time, t)

        # Views to refresh: every object touched now, and those whose expected/associated flags
        # were set last frame (they must show False again).
        dirty: set[int] = set(self._flagged)
        for oid in self._flagged:
            o = self._objects.get(oid)
            if o is not None:
                o.expected = o.associated = False

        self._distributions = {}  # id(detection) -> its class distribution, this frame's
        dets = [d for d in (self._to_map(s, T) for s in segments) if d is not None]  # (1)
        expected, in_front = self._expectation(frame, T)  # (2)
        pairs, behind = self._associate(dets, T)  # (3) det index -> object id
        deleted: list[DeletedObject] = []
        touched: set[int] = set()

        # (4) update
        for oid in expected:
            self._objects[oid].expected = True
        for i, oid in pairs.items():
            self._apply(self._objects[oid], dets[i], t)
            touched.add(oid)
        if self.cfg.semantics.merge_enabled:
            self.merger.count_apart([(oid, dets[i].detection) for i, oid in pairs.items()
                                     if not self._objects[oid].dynamic])
        seen_2d = (self._inside_boxes([oid for oid in expected if not self._objects[oid].associated], unsegmented)
                   if self.cfg.association.unsegmented_seen else set())
        for oid in expected:
            o = self._objects[oid]
            if not o.associated and oid not in seen_2d:
                # Not in the paper: the depth image at the object's stored points weighs the
                # detector's miss. Its space seen behind them: the place is empty (p_miss_empty);
                # its own surface seen in place: the detector failed, not the object (no update).
                place = self._depth_evidence(o, frame, T) if not o.dynamic else None
                o.missed_views += 1
                if not (place == "present" and self._detected_enough(o)):
                    self._miss(o, t, empty=place == "empty")
                touched.add(oid)
        # Not in the paper: an object cut off by the image border is not expected (no detector
        # reports it), but where the depth shows the space behind its points in view the place is
        # empty all the same (a removed chair seen from close by, its box mostly below the image,
        # lived on for 6 s through its neighbours' detections on office seed 20).
        for oid in self._cut_off:
            o = self._objects[oid]
            if not o.dynamic and not o.associated and self._depth_evidence(o, frame, T) == "empty":
                self._miss(o, t, empty=True)
                touched.add(oid)
        # Unexpected dynamic objects: predict the filter forward (the paper's "it should also
        # disappear in the map"); unexpected static objects are left untouched. So are dynamic
        # objects spared a miss by an unsegmented box: a mover's map object must not freeze
        # there (office seed 4 had a person's for 9 s). Sparing them 1 s longer, so that a
        # person unsegmented for a moment keeps its id, made that person a ghost for over 2 s.
        for oid in self._dynamic:
            o = self._objects[oid]
            if not o.associated and (not o.expected or oid in seen_2d):
                o.persistence = o.filter.predict(t)
                touched.add(oid)
        for i, d in enumerate(dets):
            if (i not in pairs and i not in behind and self._explained_by(d) is None
                    and not (self.cfg.association.behind_occluder and self._behind_occluder(d, frame, T))):
                touched.add(self._create(d, t).id)

        # Delete below the threshold. A tentative object (never confirmed, see _confirmed) is
        # also dropped after ``tentative_misses`` expected misses in a row: a false detection is
        # not repeated, and the persistence filter alone, whose prior assumes the object existed,
        # would keep it for seconds. Tentative objects were never reported, so their deletion is
        # not reported either.
        pc = self.cfg.persistence
        for oid in list(touched):
            o = self._objects[oid]
            confirmed = self._confirmed(o)
            implausible = self._implausible(o)
            if implausible and confirmed and not self._stand_in(o):
                # the only object there: rebuilt from the next detections rather than lost
                o.evidence, implausible = _Evidence(), False
            if (o.persistence < pc.delete_below or (not confirmed and o.misses >= pc.tentative_misses)
                    or implausible):
                view = self._remove(oid)
                if confirmed and view is not None:
                    deleted.append(DeletedObject(view, frame.index, t))
                touched.discard(oid)
                dirty.discard(oid)

        if self.cfg.association.merge_duplicates:
            for keep, drop in self._duplicates(touched):
                if keep in self._objects and drop in self._objects:
                    self._merge_duplicate(keep, drop)
                    touched.add(keep)
                    touched.discard(drop)
                    dirty.discard(drop)

        sc = self.cfg.semantics
        if sc.merge_enabled:
            # The merger only needs the objects that can show up in this image: those in front of
            # the camera within range (keeps the update's cost independent of the map's size).
            near = [self._objects[i] for i in in_front if i in self._objects]
            raw = [d.detection for d in dets]
            for keep, drop in self.merger.step(near, raw, frame):
                if keep in self._objects and drop in self._objects:
                    self.merge(keep, drop)
                    touched.add(keep)
                    dirty.discard(drop)

        dirty |= touched
        self._flagged = {oid for oid in touched if oid in self._objects
                         and (self._objects[oid].expected or self._objects[oid].associated)}
        for oid in dirty:
            o = self._objects.get(oid)
            if o is not None:
                self._touch_view(o)
        return self.objects(), deleted

    def merge(self, keep_id: int, drop_id: int) -> None:
        """Fold object ``drop_id`` into ``keep_id`` (over-segmentation merge) and remove it.

        Position and size: the box enclosing both boxes (two parts of one object); the
        points are united and downsampled again; class state via ``semantics.merge_class_probs``;
        the kept object's persistence filter is kept (it is the one with more evidence when the
        merger keeps the object with more updates)."""
        a, b = self._objects[keep_id], self._objects[drop_id]
        lo = np.minimum(a.position - a.size / 2, b.position - b.size / 2)
        hi = np.maximum(a.position + a.size / 2, b.position + b.size / 2)
        # Two parts of one object: the merged box encloses both parts' boxes.
        a.size = hi - lo
        a.position = (hi + lo) / 2
        a.updates += b.updates
        a.missed_views += b.missed_views
        a.points = self._cap_points(np.concatenate([a.points, b.points]), merge=True)
        if len(b.evidence):
            a.evidence.merge(b.evidence.keys, b.evidence.counts, self.cfg.association.max_voxels)
        a.class_probs, a.gamma = semantics.merge_class_probs(a.class_probs, a.gamma, b.class_probs, b.gamma)
        if a.class_probs is not None:
            a.class_id = int(np.argmax(a.class_probs)) if self.cfg.association.class_rule == "semantic" else a.class_id
        a.first_seen = min(a.first_seen, b.first_seen)
        a.last_seen = max(a.last_seen, b.last_seen)
        if len(b.trajectory):
            rows = np.concatenate([a.trajectory.array(), b.trajectory.array()])
            rows = rows[np.argsort(rows[:, 0], kind="stable")]
            a.trajectory = _Trajectory()
            a.trajectory.extend(rows)
        if a.track_id == NO_TRACK and b.track_id != NO_TRACK:
            a.track_id = b.track_id
        self._remove(drop_id)
        if a.track_id != NO_TRACK:
            self._by_track[a.track_id] = a.id
        self._grid.move(a.id, a.position)
        self._touch_view(a)

    def _duplicates(self, touched: set[int]) -> list[tuple[int, int]]:
        """(keep, drop) pairs of static objects of one class that are one object twice.

        Not in the paper: a detection that does not associate (its segment took in part of a
        neighbour in this view, so the IoU of sizes or the distance failed, or another detection
        took the object in this frame) founds a second object on top of the first, and the
        paper never joins them again. Two static, class-compatible objects are duplicates when
        each one's centre lies inside the other's box (shrunk by ``duplicate_shrink``), or the
        smaller box lies inside the larger (``_inside_other``): two distinct neighbours (chairs
        around a table) are side by side, not inside each other. The one with more updates is
        kept."""
        a = self.cfg.association
        f = 0.5 * a.duplicate_shrink
        out: list[tuple[int, int]] = []
        gone: set[int] = set()
        for oid in sorted(touched):
            o = self._objects.get(oid)
            if o is None or o.dynamic or oid in gone:
                continue
            half = o.size / 2
            for j in self._grid.query_box(o.position - half, o.position + half):
                if j == oid or j in gone:
                    continue
                p = self._objects[j]
                if p.dynamic or not self._same_kind(o, p):
                    continue
                dp = np.abs(p.position - o.position)
                if (np.all(dp <= f * o.size) and np.all(dp <= f * p.size)) or self._inside_other(o, p):
                    keep, drop = (oid, j) if (o.updates, -oid) >= (p.updates, -j) else (j, oid)
                    out.append((keep, drop))
                    gone.add(drop)
                    if drop == oid:
                        break
        return out

    def _same_kind(self, o: MapObject, p: MapObject) -> bool:
        """Two objects may be one (``merge_duplicates``): of one class, or with the semantic rule
        of class distributions as similar as association asks (``semantics.min_similarity``).
        Why: a few segments of a chair taken by a table's, a couch's and a bench's box start a
        "bench" on top of the chair that a classes-equal test never joins to it."""
        if o.class_id == p.class_id:
            return True
        if self.cfg.association.class_rule != "semantic":
            return False
        return semantics.class_similarity(o.class_probs, p.class_probs) >= self.cfg.semantics.min_similarity

    def _inside_other(self, o: MapObject, p: MapObject) -> bool:
        """The smaller of two static objects of one kind (``_same_kind``) lies ``duplicate_inside``
        (share of its box's volume) inside the other's box, and the over-segmentation merge has not
        seen the two apart: a piece of the other mapped again (a chair's back 0.1 m deep, beside
        its chair)."""
        g = self.cfg.association.duplicate_inside
        if g <= 0 or self.merger.seen_apart(o.id, p.id):
            return False
        small, big = (o, p) if np.prod(o.size) <= np.prod(p.size) else (p, o)
        common = overlap_aabb(small.position - small.size / 2, small.position + small.size / 2,
                              big.position - big.size / 2, big.position + big.size / 2)
        return float(common) >= g * float(np.prod(np.maximum(small.size, 1e-12)))

    def _merge_duplicate(self, keep_id: int, drop_id: int) -> None:
        """Merge two views of one static object: voxel evidence summed (the box then comes from
        the evidence as for any static object) or, with box_rule 'mean', the update-weighted mean."""
        a, b = self._objects[keep_id], self._objects[drop_id]
        n, m = a.updates, b.updates
        pos = (n * a.position + m * b.position) / (n + m)
        size = (n * a.size + m * b.size) / (n + m)
        had_view = drop_id in self._views
        self.merge(keep_id, drop_id)  # ids, class state, tracks, trajectories, evidence counts
        a.position, a.size = pos, size
        if self.cfg.association.box_rule == "evidence":
            self._fit_evidence_box(a)
        if had_view and a.id not in self._views:
            self._views[a.id] = self._view(a)
        self._grid.move(a.id, a.position)
        self._touch_view(a)

    def deepcopy_state(self) -> "ObjectMap":
        return copy.deepcopy(self)

    # ------------------------------------------------------------------ saved maps (map_io)
    def saved_state(self) -> dict:
        """What a saved map needs, beyond the reported views, for a later run to continue it
        (``load_saved``): per reported object its persistence filter's state, voxel evidence,
        stored points and whole class state; the next id, the last frame's time and the floor.
        Tentative objects are left out as they are of the reported map."""
        objects = {}
        for oid in self._views:
            o = self._objects[oid]
            objects[oid] = {"filter": o.filter.state(), "points": np.asarray(o.points, np.float32).reshape(-1, 3),
                            "evidence_keys": o.evidence.keys.copy(), "evidence_counts": o.evidence.counts.copy(),
                            "class_probs": None if o.class_probs is None else np.asarray(o.class_probs, float).copy(),
                            "gamma": float(o.gamma), "misses": int(o.misses), "missed_views": int(o.missed_views)}
        floor = None
        if self._floor_w is not None:
            floor = [float(x) for x in self._floor_w[0]] + [float(self._floor_w[1])]
        return {"objects": objects, "next_id": int(self._next_id), "end_time": self.last_time, "floor": floor}

    def load_saved(self, views: list[ObjectView], states: dict[int, dict] | None = None, *, next_id: int = 0,
                   time_shift: float = 0.0, world_from_map: np.ndarray | None = None,
                   voxel_size: float | None = None, floor: list[float] | None = None,
                   end_time: float | None = None) -> int:
        """Put a saved map's objects into this (empty of them) map; returns how many objects had
        their voxel evidence rebuilt.

        ``states`` (per id, ``saved_state``'s entries; None or a missing id: a version-1 file):
        filters, evidence, points and class state come back as saved. An object without one gets
        a fresh filter seeded with one detection at its ``last_seen`` (it was confirmed), no
        evidence or points (its box is rebuilt from its next detection) and Gamma = its updates.
        ``time_shift`` (s) is added to every time (the new recording's clock, see
        ``Pipeline.load_map``); ``world_from_map`` (4x4 rigid) moves every object into this run's
        world frame. The evidence's voxel keys hold the saved ``voxel_size``'s grid in the saved
        frame: under another size or a transform it is rebuilt, each saved voxel's count going to
        the new voxel holding its centre (the largest where several meet: a count is how many
        detections hit the voxel, and one detection hitting two old voxels hit the new one once).
        Tracking ids are not kept (the tracker starts again)."""
        T = None if world_from_map is None else np.asarray(world_from_map, dtype=float)
        if T is not None and np.allclose(T, np.eye(4), rtol=0.0, atol=0.0):
            T = None
        R, tr = (np.eye(3), np.zeros(3)) if T is None else (T[:3, :3], T[:3, 3])
        leaf = float(self.cfg.segmentation.voxel_size)
        old_leaf = leaf if voxel_size is None else float(voxel_size)
        states = states or {}
        rebuilt: list[MapObject] = []
        for v in views:
            if v.id in self._objects:
                raise ValueError(f"object id {v.id} is already in the map")
            st = states.get(v.id)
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
                f = make_filter(self.cfg.persistence, bool(v.dynamic), last)
                f.update(True, last)
                probs, gamma, misses, missed_views = v.class_probs, float(v.updates), 0, 0
                points = np.empty((0, 3), np.float32)
            o = MapObject(id=int(v.id), class_id=int(v.class_id), dynamic=bool(v.dynamic), track_id=NO_TRACK,
                          position=pos, size=size, updates=int(v.updates), filter=f,
                          persistence=f.predict(last) if st is None else float(v.persistence),
                          first_seen=first, last_seen=last, points=points,
                          class_probs=None if probs is None else np.asarray(probs, float).copy(), gamma=gamma,
                          misses=misses, missed_views=missed_views)
            o.trajectory.extend(traj)
            keys = np.asarray(st.get("evidence_keys", ()) if st else (), np.int64)
            if len(keys):
                counts = np.asarray(st["evidence_counts"], np.int64)
                if T is None and old_leaf == leaf:
                    o.evidence.keys, o.evidence.counts = keys.copy(), counts.copy()
                else:
                    centres = (voxel_indices(keys) + 0.5) * old_leaf
                    if T is not None:
                        centres = transform_points(T, centres)
                    new, inv = np.unique(voxel_keys(centres, leaf), return_inverse=True)
                    merged = np.zeros(len(new), np.int64)
                    np.maximum.at(merged, inv.reshape(-1), counts)
                    o.evidence.keys, o.evidence.counts = new, merged
                    rebuilt.append(o)
            self._objects[o.id] = o
            self._grid.insert(o.id, o.position)
            if o.dynamic:
                self._dynamic.add(o.id)
            self._views[o.id] = self._view(o)
        if floor is not None:
            n, c = R @ np.asarray(floor[:3], float), float(floor[3])
            self._floor_w = (n, c + float(n @ tr))
        if self.cfg.association.box_rule == "evidence":
            # The box from the rebuilt evidence, as after a detection; the points stay the saved
            # ones moved (exact, where the new grid's voxel centres would be off by up to a voxel).
            for o in rebuilt:
                if not o.dynamic:
                    self._fit_evidence_box(o)
                    self._grid.move(o.id, o.position)
                    self._views[o.id] = self._view(o)
        ids = [o.id for o in self._objects.values()]
        self._next_id = max([self._next_id, int(next_id)] + [i + 1 for i in ids])
        if end_time is not None:
            t = float(end_time) + time_shift
            self.last_time = t if self.last_time is None else max(self.last_time, t)
        return len(rebuilt)

    # ------------------------------------------------------------------ (1) transform
    def _to_map(self, seg: Segment, T: np.ndarray) -> _Det | None:
        pts = np.asarray(seg.points, dtype=np.float64).reshape(-1, 3)
        finite = np.isfinite(pts)
        if not finite.all():
            pts = pts[finite.all(axis=1)]
        if len(pts):
            pm = transform_points(T, pts)
            lo, hi = kc.aabb(pm)
        else:
            corners = np.asarray(seg.box_min) + (np.asarray(seg.box_max) - np.asarray(seg.box_min)) * (_CORNERS + 0.5)
            pm = np.empty((0, 3))
            cw = transform_points(T, corners)
            lo, hi = cw.min(axis=0), cw.max(axis=0)
        # The box is re-fitted in the map frame (the AABB of the map-frame points) rather than the
        # camera-frame box's corners transformed, which would inflate it under rotation. The
        # position is the segment's centre transformed (paper: x_i^camera -> x_i^map).
        pos = transform_points(T, np.asarray(seg.center, dtype=np.float64).reshape(1, 3))[0]
        if not (math.isfinite(pos[0]) and math.isfinite(pos[1]) and math.isfinite(pos[2])):
            return None
        # A single voxel still has the voxel's extent: never a zero-size box (IoU would be 0).
        size = np.maximum(hi - lo, self.cfg.segmentation.voxel_size)
        return _Det(seg.detection, pos, size, pm.astype(np.float32), float(seg.box_fit), float(seg.center[2]))

    # ------------------------------------------------------------------ (2) expectation
    def _expectation(self, frame: Frame, T: np.ndarray) -> tuple[list[int], list[int]]:
        """(expected ids, ids in front of the camera within range).

        Paper: objects within a radius in front of the camera whose centre projects into the
        image. We read "radius" as the Euclidean distance from the camera centre and "in front"
        as z > 0 in the camera frame. Improvements (not in the paper): an object is not expected
        when (a) the depth image shows something nearer than its near side by more than
        ``occlusion_margin`` at its projected centre (occluded), or shows no valid depth there
        (segmentation could not produce a detection, so a miss would be no evidence), or (b) less
        than ``min_visible_fraction`` of its projected 3D box lies inside the image (a detector
        does not report an object cut off at the border), or (c) the projected box inside the
        image covers less than ``min_expected_area`` of it (too small for a detector to report).
        Objects failing only (b) (or whose centre lies outside the image) are left in
        ``self._cut_off``: the update's empty-place test still applies to them."""
        self._seen, self._cut_off = {}, []
        if not self._objects:
            return [], []
        a = self.cfg.association
        r = a.expectation_range
        intr = frame.intrinsics
        R, cam = T[:3, :3], T[:3, 3]
        # Bounding box of the range-limited view frustum: the camera and rays through the image
        # corners, edge midpoints and centre at length r (padded for the spherical far cap).
        w, h = intr.width, intr.height
        key = (w, h, intr.fx, intr.fy, intr.cx, intr.cy, r)
        if self._rays is None or self._rays[0] != key:  # the same for every frame of a camera
            us = np.array([0, w / 2, w, 0, w / 2, w, 0, w / 2, w], float)
            vs = np.array([0, 0, 0, h / 2, h / 2, h / 2, h, h, h], float)
            rays = np.stack([(us - intr.cx) / intr.fx, (vs - intr.cy) / intr.fy, np.ones(9)], axis=1)
            self._rays = (key, rays / np.linalg.norm(rays, axis=1, keepdims=True) * r)
        rays = self._rays[1]
        pts = np.vstack([cam, rays @ R.T + cam])
        pad = 0.1 * r
        ids = self._grid.query_box(pts.min(axis=0) - pad, pts.max(axis=0) + pad)
        if not ids:
            return [], []
        objs = [self._objects[i] for i in ids]
        P = np.array([o.position for o in objs])
        S = np.array([o.size for o in objs])
        pc = (P - cam) @ R  # camera frame: R^T (p - t)
        dist = np.linalg.norm(pc, axis=1)
        front = (pc[:, 2] > 1e-6) & (dist <= r)
        in_front = [ids[k] for k in np.nonzero(front)[0]]
        if not front.any():
            return [], in_front
        idx = np.nonzero(front)[0]
        pc, P, S, dist = pc[idx], P[idx], S[idx], dist[idx]
        u = pc[:, 0] / pc[:, 2] * intr.fx + intr.cx
        v = pc[:, 1] / pc[:, 2] * intr.fy + intr.cy
        ok = (u >= 0) & (u < w) & (v >= 0) & (v < h)
        # (b) the projected 3D box, clipped to the image
        x0, y0, x1, y1 = _projected_boxes(P, S, R, cam, intr).T
        area = np.maximum(x1 - x0, 1e-9) * np.maximum(y1 - y0, 1e-9)
        inside = ((np.minimum(np.maximum(x1, 0), w) - np.minimum(np.maximum(x0, 0), w))  # np.clip, ~3x faster
                  * (np.minimum(np.maximum(y1, 0), h) - np.minimum(np.maximum(y0, 0), h)))
        framed = ok & (inside / area >= a.min_visible_fraction)
        # (c) too small to be detected: every detector has a smallest box it reports
        big = inside >= a.min_expected_area * w * h
        ok = framed & big
        # partly in the image, too cut off for a detector: only the depth can say it is gone
        self._cut_off = [ids[idx[j]] for j in np.flatnonzero(big & ~framed)]
        # (a) occlusion by the depth image
        if ok.any():
            k = np.nonzero(ok)[0]
            med, has = _depth_at(frame.depth, u[k], v[k])
            near = _near_side(pc[k], dist[k], S[k], R)
            visible = has & (med >= near - a.occlusion_margin)
            ok[k] = visible
            # what _inside_boxes needs of each expected object: its pixel, centre depth, seen depth
            self._seen = {ids[idx[j]]: (u[j], v[j], pc[j, 2], m) for j, m, vis in zip(k, med, visible) if vis}
        expected = [ids[idx[j]] for j in np.nonzero(ok)[0]]
        return expected, in_front

    def _miss(self, o: MapObject, t: float, empty: bool) -> None:
        """A false update of o's persistence filter: with ``p_miss_empty`` when the depth showed its
        place empty, else the paper's ``p_miss``."""
        o.filter.update(False, t, p_miss=self.cfg.persistence.p_miss_empty if empty else None)
        o.persistence = o.filter.predict(t)
        o.misses += 1

    def _detected_enough(self, o: MapObject) -> bool:
        """Presence evidence is for a real object the detector misses: one confirmed whose
        detections make up at least ``persistence.presence_min_rate`` of its expected views. A
        false detection's surface is in place too, but the detector stops reporting it, so its
        rate falls and its misses count again."""
        rate = o.updates / max(o.updates + o.missed_views, 1)
        return self._confirmed(o) and rate >= self.cfg.persistence.presence_min_rate

    def _depth_evidence(self, o: MapObject, frame: Frame, T: np.ndarray) -> str | None:
        """What the depth image says of a static object's place: "empty" when at least
        ``_EMPTY_FRACTION`` of its stored points off the floor that project into the image with
        valid depth not hidden by something in front of it (and at least ``_EMPTY_MIN`` of them) see
        depth more than ``_EMPTY_MARGIN`` behind them; "present" when at least
        ``persistence.presence_fraction`` of those that see either their own surface (depth within
        the margin) or the space behind them see their surface (and at least ``_EMPTY_MIN``); else
        None. A present object, also one missed by the detector or partly hidden, shows its
        own surface there."""
        if not len(o.points):
            return None
        intr = frame.intrinsics
        pw = np.asarray(o.points, dtype=np.float64)
        if self._floor_w is not None:
            n_w, c_w = self._floor_w
            pw = pw[c_w - pw @ n_w > _EMPTY_FLOOR]  # off the floor
        cam_from_world = invert_pose(T)
        pc = transform_points(cam_from_world, pw)
        # Points hidden by something in front of the whole object (the table in front of a chair
        # seen across it: depth nearer than the object's box) say nothing either way, so they are
        # left out of the count. Points hidden by the object's own surface (a laptop's keyboard
        # behind its screen) still count.
        corners = transform_points(cam_from_world, o.position + o.size * _CORNERS)
        n, behind, in_place = mk.seen_behind(pc, frame.depth, float(intr.fx), float(intr.fy), float(intr.cx),
                                                  float(intr.cy), int(intr.width), int(intr.height),
                                                  float(corners[:, 2].min()), _EMPTY_MARGIN)
        if n < _EMPTY_MIN:
            return None
        if behind >= _EMPTY_FRACTION * n:
            return "empty"
        # Of the points the depth says something about (their surface seen, or the space behind
        # them), the share on their surface; points behind a nearer surface say nothing.
        frac = self.cfg.persistence.presence_fraction
        if frac > 0 and in_place >= _EMPTY_MIN and in_place >= frac * (in_place + behind):
            return "present"
        return None

    def _inside_boxes(self, ids: list[int], dets: list[Detection]) -> set[int]:
        """The expected objects among ``ids`` whose projected centre lies in the box of a compatible
        detection and whose seen depth (the expectation's, which already puts it at or behind the
        object's near side) is not behind the object's centre: an empty place shows what stands
        behind it (a table behind a removed chair), so a removed object still counts as missed."""
        out = set()
        if not len(dets):
            return out
        for oid in ids:
            u, v, z, seen = self._seen[oid]
            if seen > z + 0.1:
                continue
            o = self._objects[oid]
            if any(d.box[0] <= u <= d.box[2] and d.box[1] <= v <= d.box[3] and self._compatible(o, d)
                   for d in dets):
                out.add(oid)
        return out

    # ------------------------------------------------------------------ (3) association
    def _compatible(self, o: MapObject, det: Detection) -> bool:
        a = self.cfg.association
        # H7 (semantic hook): the semantic rule compares class distributions; a motion-only box or
        # an object known only as "moving object" has no class evidence, so those fall through to
        # the class-id rules below (else the semantic rule would split a person off its motion box).
        if (a.class_rule == "semantic" and o.class_probs is not None
                and det.class_id != MOVING_OBJECT and o.class_id != MOVING_OBJECT):
            q = self._distributions.get(id(det))
            if q is None:  # once per detection and frame, not per candidate object
                q = self._distributions[id(det)] = semantics.detection_distribution(det)
            return semantics.class_similarity(o.class_probs, q) >= self.cfg.semantics.min_similarity
        if o.class_id == det.class_id:
            return True  # dynamic and static of one base class are compatible (flag is separate)
        # A motion-only box carries no class: it may be any moving map object, and a classified
        # detection may be what an unclassified moving object turns out to be (not in the paper,
        # which would create a second object for a person the CNN missed in one frame).
        if det.class_id == MOVING_OBJECT:
            return o.dynamic
        if o.class_id == MOVING_OBJECT:
            return det.dynamic
        return False

    def _associate(self, dets: list[_Det], T: np.ndarray) -> tuple[dict[int, int], set[int]]:
        """Detection index -> object id; and the indices of the detections of an object seen
        behind what their segment is (below), which start no object either.

        Step 1 (paper): a detection whose tracking id is an object's, within max_distance (and,
        with ``track_class_check``, of a compatible class).
        Step 2 (paper): among the objects not yet associated, class-compatible ones within
        max_distance whose IoU of sizes (detection box moved to the object's centre) exceeds
        min_iou are candidates; the paper associates each detection with its best-IoU candidate.
        We make it one-to-one with a greedy-by-best assignment over all (detection, object)
        candidate pairs: highest IoU first, each detection and object used once. (The paper's
        per-detection rule could give two detections one object.) ``distance_weight`` (0 = the
        paper) subtracts distance / max_distance times the weight from the IoU, which separates
        neighbouring objects of one class and similar size (chairs around a table). A static
        detection whose segment fills its box poorly is no candidate for an object it lies well
        in front of (``_in_front_of``; the pose ``T`` gives the camera's depth axis)."""
        a = self.cfg.association
        md = a.max_distance
        pairs: dict[int, int] = {}
        used: set[int] = set()
        for i, d in enumerate(dets):
            tid = d.detection.track_id
            if tid == NO_TRACK:
                continue
            oid = self._by_track.get(tid)
            if oid is None or oid in used:
                continue
            o = self._objects.get(oid)
            if o is None or o.track_id != tid:
                continue
            # Not in the paper: SORT ignores classes, so its id can jump between overlapping boxes
            # of different objects (a chair in front of a table); the class must fit here too
            # (with ``track_class_check``), else a table absorbs its chairs.
            if a.track_class_check and not self._compatible(o, d.detection):
                continue
            if np.linalg.norm(o.position - d.position) < md:
                pairs[i] = oid
                used.add(oid)
        cands: list[tuple[float, int, int]] = []
        behind: set[int] = set()
        for i, d in enumerate(dets):
            if i in pairs:
                continue
            ids = self._grid.query_box(d.position - md, d.position + md)
            ids = [j for j in ids if j not in used]
            if not ids:
                continue
            objs = [self._objects[j] for j in ids]
            P = np.array([o.position for o in objs])
            S = np.array([o.size for o in objs])
            dist = np.linalg.norm(P - d.position, axis=1)
            iou = _iou_sizes(S, d.size)
            good = (dist < md) & (iou > a.min_iou)
            if not d.detection.dynamic:
                # Not in the paper: within max_distance (1 m) a chair whose detection was missed
                # takes its neighbour's, and its box grows over both; an object and a detection
                # of it overlap in space. ``overlap_margin`` asks that of every static object,
                # ``missed_overlap_margin`` of those missed since their last association (a
                # removed chair otherwise lives on through its neighbour's detections, 0.7 m
                # away). (Not applied to step 1: SORT's id is better evidence than a segment that
                # jumped; gating it too split objects, precision 0.88 -> 0.81 on office seed 3.)
                margin = np.array([self._overlap_margin(o) for o in objs])
                need = margin >= 0
                if need.any():
                    apart = np.any(np.abs(P - d.position) > (S + d.size) / 2 + margin[:, None], axis=1)
                    good &= ~(need & apart)
                if a.in_front_of and d.fit < _FRONT_FIT and good.any():
                    front = good & self._in_front_of(d, P, S, T)
                    if any(self._compatible(objs[k], d.detection) for k in np.flatnonzero(front)):
                        behind.add(i)
                    good &= ~front
            for k in np.nonzero(good)[0]:
                o = objs[k]
                if self._compatible(o, d.detection):
                    cands.append((float(iou[k]) - a.distance_weight * float(dist[k]) / max(md, 1e-9), i, o.id))
        cands.sort(key=lambda c: (-c[0], c[1], c[2]))
        for _, i, oid in cands:
            if i in pairs or oid in used:
                continue
            pairs[i] = oid
            used.add(oid)
        return pairs, behind - set(pairs)

    def _in_front_of(self, d: _Det, P: np.ndarray, S: np.ndarray, T: np.ndarray) -> np.ndarray:
        """Per object (centres ``P``, sizes ``S``): the segment lies in front of its near side by
        more than ``occlusion_margin`` (camera depth).

        Why (not in the paper): a detector's box framing an object behind something nearer, whose
        segment (eq. 1) is the thing in front and fills the box poorly, would move the object's
        box onto the occluder; the laptop on a table behind a chair went onto the chair's seat
        with one tv detection (fit 0.13, issue-8 seed 14). Such a detection is of that object,
        but its segment is not: it neither updates the object nor starts a new one from the
        occluder's points."""
        R, cam = T[:3, :3], T[:3, 3]
        pc = (P - cam) @ R
        dist = np.maximum(np.linalg.norm(pc, axis=1), 1e-9)
        return (pc[:, 2] > 0) & (d.depth < _near_side(pc, dist, S, R) - self.cfg.association.occlusion_margin)

    def _explained_by(self, d: _Det) -> MapObject | None:
        """Not in the paper: a static detection left unassociated whose segment fills its box
        poorly (``_EXPLAINED_FIT``) and lies inside a confirmed static object of another class (a
        share ``explained_by_map`` of its points within that object's box, at least half of its
        voxels seen before by that object) is that object seen through another detector's box: it
        starts no new object (the object is returned). A potted plant's box on the table behind a
        chair holds the top of the chair's back, which wins eq. 1 there when the chair itself is
        not detected (issue-8 seeds 5, 7 and 8 had such objects). The voxels of a thin back each
        get ~0.15 of the chair's detections, so "seen before" is any hit."""
        a = self.cfg.association
        if a.explained_by_map <= 0 or d.detection.dynamic or not len(d.points) or d.fit >= _EXPLAINED_FIT:
            return None
        leaf = float(self.cfg.segmentation.voxel_size)
        pts, half, keys = np.asarray(d.points, dtype=np.float64), leaf / 2, None
        md = a.max_distance
        for j in self._grid.query_box(d.position - md, d.position + md):
            o = self._objects.get(j)
            if (o is None or o.dynamic or not self._confirmed(o) or not len(o.evidence)
                    or self._compatible(o, d.detection)):
                continue
            inside = np.all(np.abs(pts - o.position) <= o.size / 2 + half, axis=1)
            if inside.mean() < a.explained_by_map:
                continue
            if keys is None:  # only for a detection inside some object's box
                keys = kc.unique_voxel_keys(np.ascontiguousarray(d.points), leaf)
            if o.evidence.seen_fraction(keys) >= 0.5:
                return o
        return None

    def _behind_occluder(self, d: _Det, frame: Frame, T: np.ndarray) -> bool:
        """Not in the paper: a detection left unassociated is of a confirmed static object
        hidden behind something nearer when that object is compatible with it, its centre
        projects into the box, the depth image shows something nearer than its near side by more
        than ``occlusion_margin`` there (``_expectation``'s occlusion test), the segment lies that
        much in front of it too, and its projected 3D box matches the box (2D IoU >=
        ``_HIDDEN_IOU``: the box has that object's size at that object's depth). The detector saw
        the object through the gaps of what is in front and eq. 1 took the occluder: the
        detection starts no object (the hidden object is not expected, so it is neither updated
        nor missed). Objects up to ``_HIDDEN_RANGE`` times the expectation range count: a map
        object stays where it was mapped when the camera moves away. In issue-8 seeds 3, 5 and 8,
        potted plants 4-6 m away behind chairs' backs at ~2.3 m got objects on the backs; a second
        chair in front of a mapped one has a larger box than the one behind it and is still
        created. Dynamic detections too: a motion false alarm fused with the box of a chair 3.2 m
        away, whose segment was the back of a chair at 1.8 m, started a second object on that
        chair (issue-8 seed 9, 900 frames); a moving object's box rarely matches a hidden static
        object's of its class."""
        if not self._objects:
            return False
        box = np.asarray(d.detection.box, dtype=float)
        if not np.isfinite(box).all():
            return False
        a, intr = self.cfg.association, frame.intrinsics
        R, cam = T[:3, :3], T[:3, 3]
        # the grid cells around the box's viewing frustum out to the range
        us, vs = box[[0, 2, 0, 2]], box[[1, 1, 3, 3]]
        rays = np.stack([(us - intr.cx) / intr.fx, (vs - intr.cy) / intr.fy, np.ones(4)], axis=1)
        far = _HIDDEN_RANGE * a.expectation_range
        pts = np.vstack([cam, (rays / np.linalg.norm(rays, axis=1, keepdims=True) * far) @ R.T + cam])
        near_objs = (self._objects[i] for i in self._grid.query_box(pts.min(axis=0), pts.max(axis=0)))
        objs = [o for o in near_objs if not o.dynamic and self._confirmed(o) and self._compatible(o, d.detection)]
        if not objs:
            return False
        P = np.array([o.position for o in objs])
        S = np.array([o.size for o in objs])
        pc = (P - cam) @ R
        dist = np.linalg.norm(pc, axis=1)
        zc = np.maximum(pc[:, 2], 1e-6)
        u, v = pc[:, 0] / zc * intr.fx + intr.cx, pc[:, 1] / zc * intr.fy + intr.cy
        k = np.flatnonzero((pc[:, 2] > 1e-6) & (dist <= far) & (u >= box[0]) & (u <= box[2])
                           & (v >= box[1]) & (v <= box[3]))
        if not len(k):
            return False
        near = _near_side(pc[k], dist[k], S[k], R)
        med, has = _depth_at(frame.depth, u[k], v[k])
        hidden = has & (med < near - a.occlusion_margin) & (d.depth < near - a.occlusion_margin)
        if not hidden.any():
            return False
        boxes = _projected_boxes(P[k[hidden]], S[k[hidden]], R, cam, intr)
        return any(iou_pair(b, box) >= _HIDDEN_IOU for b in boxes)

    def _overlap_margin(self, o: MapObject) -> float:
        """How close a static detection's box must come to ``o``'s box to associate by class (-1: no
        such test): the smaller of the margins that apply to it."""
        a = self.cfg.association
        if o.dynamic:
            return -1.0
        apply = [m for m, on in ((a.overlap_margin, True), (a.missed_overlap_margin, o.misses > 0)) if on and m >= 0]
        return min(apply) if apply else -1.0

    # ------------------------------------------------------------------ (4) update
    def _apply(self, o: MapObject, d: _Det, t: float) -> None:
        det = d.detection
        o.associated = True
        o.class_probs, o.gamma = semantics.fuse_class_probs(o.class_probs, o.gamma, det, self.cfg.semantics)
        o.class_id = self._class_of(o, det)
        if det.dynamic != o.dynamic:
            if not det.dynamic and not self._back_in_place(o, d):
                o.evidence = _Evidence()  # a mover's old voxels say nothing about where it stops
            # The survival prior is per object type (paper: 0.001 /s static, 1.5 /s dynamic): a
            # static object that starts moving (or a mover that stops) gets a fresh filter of its
            # new type, seeded with this detection.
            o.dynamic = det.dynamic
            o.filter = make_filter(self.cfg.persistence, o.dynamic, t)
            (self._dynamic.add if o.dynamic else self._dynamic.discard)(o.id)
        if det.track_id != NO_TRACK:
            if o.track_id != NO_TRACK and self._by_track.get(o.track_id) == o.id:
                del self._by_track[o.track_id]
            o.track_id = det.track_id
            self._by_track[det.track_id] = o.id
        n, before = o.updates, o.position.copy()
        if o.dynamic:
            o.position = d.position.copy()
        else:
            o.position = (n * o.position + d.position) / (n + 1)
        o.size = (n * o.size + d.size) / (n + 1)
        o.updates = n + 1
        if not o.dynamic:
            self._evidence_update(o, d)
            if o.apart_anchor is None:
                o.apart_anchor = before
            if np.linalg.norm(o.position - o.apart_anchor) > _JUMP:
                self.merger.forget_apart({o.id})
                o.apart_anchor = o.position.copy()
        o.last_seen = t
        o.misses = 0
        # Expected and associated: "true". Associated but not expected (e.g. our occlusion test
        # was wrong, or the object is partly cut off): also "true" -- a detection is evidence of
        # presence whatever we expected (the paper is silent on this case).
        o.filter.update(True, t)
        o.persistence = o.filter.predict(t)
        if o.dynamic:
            o.trajectory.append(t, o.position)
            o.points = self._cap_points(d.points)  # a mover's old points are stale
        elif self.cfg.association.box_rule != "evidence":
            o.points = self._cap_points(np.concatenate([o.points, d.points]), merge=True)
        self._grid.move(o.id, o.position)

    def _back_in_place(self, o: MapObject, d: _Det) -> bool:
        """A dynamic object seen static again stands where its evidence (kept from before it was
        seen moving) is: at least half of the detection's voxels were seen by it.

        Why (not in the paper): a motion false alarm on a fast camera turn, fused with a chair's
        box, makes the chair dynamic for one frame. Dropping its 600 voxels seen in 55 detections
        then let a single segment of the table beside it carry its box 0.9 m onto the table
        (320x240 issue-8 run, seed 1, frame 113)."""
        if not len(o.evidence) or not len(d.points):
            return False
        keys = kc.unique_voxel_keys(np.ascontiguousarray(d.points), float(self.cfg.segmentation.voxel_size))
        return o.evidence.seen_fraction(keys) >= 0.5

    def _evidence_update(self, o: MapObject, d: _Det) -> None:
        """Static object: count the detection's voxels; with box_rule 'evidence' the object's box
        (and so its position, the box centre) is the box of the well-supported voxels."""
        a = self.cfg.association
        if a.box_rule != "evidence":
            return
        leaf = self.cfg.segmentation.voxel_size
        o.evidence.add(d.points, leaf, a.max_voxels)
        centres = self._fit_evidence_box(o)
        if centres is not None:
            o.points = self._cap_points(centres)

    def _fit_evidence_box(self, o: MapObject) -> np.ndarray | None:
        """Position and size from the box of the object's well-supported voxels; returns those
        voxels' centres (None: none yet)."""
        a = self.cfg.association
        # Not for support furniture (tables, couches...): its legs and its top's ends are far
        # apart and seen unequally, and the groups would cut it (a table against a wall kept
        # 0.55 of its 1.2 m, office seed 5).
        link = 0.0 if o.class_id in self._supports else a.evidence_link
        lo, hi, centres = o.evidence.supported(a.evidence_fraction, self.cfg.segmentation.voxel_size, link,
                                               None if self._floor_w is None else self._floor_w[0],
                                               self._owned(o))
        if not len(centres):
            return None
        o.position, o.size = (lo + hi) / 2, hi - lo
        return centres

    def _owned(self, o: MapObject) -> np.ndarray | None:
        """Mask of ``o``'s evidence voxels that no reported static object overlapping or touching
        its box saw in a larger share (``_OWNER_MARGIN`` x) of its own detections (None: all).

        Not in the paper: where two objects touch (a plant 2.5 cm from a couch's arm), the
        detections of one often segment some of the other, when the other is not detected in
        that frame and so cannot claim its points (``segmentation.split_touching``). Such a voxel
        is hit by many of the other's detections and by fewer of this one's: it belongs to the
        other object, and this one's box leaves it out."""
        ev = o.evidence
        if not self.cfg.association.evidence_owner or not len(ev) or o.updates < 2:
            return None
        # Touching boxes count too: once the voxels are given up, the box may end a voxel short.
        reach = 2.0 * self.cfg.segmentation.voxel_size
        lo, hi = o.position - o.size / 2 - reach, o.position + o.size / 2 + reach
        near = [p for j in self._grid.query_box(lo - _OWNER_REACH, hi + _OWNER_REACH)
                if (p := self._objects.get(j)) is not None and j != o.id and not p.dynamic
                and j in self._views and len(p.evidence)]
        if not near:
            return None
        c = np.array([p.position for p in near])
        h = np.array([p.size for p in near]) / 2
        touching = overlap_aabb(lo, hi, c - h, c + h) > 0  # one test for all of them
        mine: np.ndarray | None = None
        keep: np.ndarray | None = None
        for p in (p for p, t in zip(near, touching) if t):
            theirs = p.evidence.shares(ev.keys, p.updates)
            if mine is None:
                mine = ev.counts / o.updates
            lost = theirs > _OWNER_MARGIN * mine
            if lost.any():
                keep = ~lost if keep is None else keep & ~lost
        if keep is not None and not keep.any():
            return None  # wholly inside a better-seen object: keep the evidence as it is
        return keep

    @staticmethod
    def _class_of(o: MapObject, det: Detection) -> int:
        """The object's class after an association.

        The paper sets it to the detection's class, assuming association made them equal. Here
        they can differ (the tracking-id step ignores class; a detector confuses chair and bench
        in single frames), so the class is the arg-max of the object's fused class distribution
        (Nakajima & Saito eq. 4, semantics.py): one confused frame no longer relabels the object.
        A motion-only box ("moving object") carries no class: the object keeps its own, and an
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

    def _create(self, d: _Det, t: float) -> MapObject:
        det = d.detection
        oid = self._next_id
        self._next_id += 1
        probs, gamma = semantics.fuse_class_probs(None, 0.0, det, self.cfg.semantics)
        f = make_filter(self.cfg.persistence, det.dynamic, t)
        f.update(True, t)
        o = MapObject(id=oid, class_id=det.class_id, dynamic=det.dynamic, track_id=det.track_id,
                      position=d.position.copy(), size=d.size.copy(), updates=1, filter=f,
                      persistence=f.predict(t), first_seen=t, last_seen=t,
                      points=self._cap_points(d.points), class_probs=probs, gamma=gamma, associated=True)
        if o.dynamic:
            o.trajectory.append(t, o.position)
            self._dynamic.add(oid)
        else:
            self._evidence_update(o, d)
        if det.track_id != NO_TRACK:
            self._by_track[det.track_id] = oid
        self._objects[oid] = o
        self._grid.insert(oid, o.position)
        return o

    def _cap_points(self, pts: np.ndarray, merge: bool = False) -> np.ndarray:
        """Map-frame points, voxel-downsampled (when merging views) and capped."""
        pts = np.asarray(pts, dtype=np.float32).reshape(-1, 3)
        if merge and len(pts):
            pts = _voxel_centroids(pts, self.cfg.segmentation.voxel_size)
        cap = self.cfg.association.max_points
        if len(pts) > cap:
            # Even stride: deterministic and spatially spread (the points are voxel-sorted).
            pts = pts[np.linspace(0, len(pts) - 1, cap).astype(int)]
        return pts

    def _implausible(self, o: MapObject) -> bool:
        """A static object longer along the floor than ``max_extent_scale`` x its class's largest
        plausible extent (``segmentation.MAX_EXTENT``; needs the floor): its evidence holds more
        than one object, and the next detections rebuild it."""
        scale = self.cfg.persistence.max_extent_scale
        limit = self._max_extent.get(int(o.class_id))
        if o.dynamic or scale <= 0 or limit is None or self._floor_w is None:
            return False
        along = np.abs(self._floor_w[0]) < 0.5  # the box's axes that lie along the floor
        return bool(along.any() and np.max(np.asarray(o.size)[along]) > scale * limit)

    def _stand_in(self, o: MapObject) -> bool:
        """Another reported static object of a compatible class has its centre in ``o``'s box."""
        lo, hi = o.position - o.size / 2, o.position + o.size / 2
        for j in self._grid.query_box(lo, hi):
            p = self._objects.get(j)
            if (p is None or j == o.id or p.dynamic or j not in self._views
                    or np.any(p.position < lo) or np.any(p.position > hi)):
                continue
            if p.class_id == o.class_id or (o.class_probs is not None and p.class_probs is not None and
                                            semantics.class_similarity(o.class_probs, p.class_probs)
                                            >= self.cfg.semantics.min_similarity):
                return True
        return False

    def _confirmed(self, o: MapObject) -> bool:
        """An object is reported once associated ``confirm_updates`` times (not in the paper: it
        keeps one-off false detections out of the map). Once confirmed, it stays reported."""
        pc = self.cfg.persistence
        need = pc.confirm_updates_dynamic if o.dynamic else pc.confirm_updates
        return o.updates >= need or o.id in self._views

    def _touch_view(self, o: MapObject) -> None:
        if self._confirmed(o):
            self._views[o.id] = self._view(o)

    def _view(self, o: MapObject) -> ObjectView:
        return ObjectView(id=o.id, class_id=o.class_id, dynamic=o.dynamic, track_id=o.track_id,
                          position=o.position.copy(), size=o.size.copy(), updates=o.updates,
                          persistence=float(o.persistence), first_seen=o.first_seen, last_seen=o.last_seen,
                          trajectory=o.trajectory.array(),
                          class_probs=None if o.class_probs is None else np.array(o.class_probs, copy=True),
                          expected=o.expected, associated=o.associated, n_points=len(o.points))

    def _remove(self, oid: int) -> ObjectView | None:
        o = self._objects.pop(oid)
        self._grid.remove(oid)
        self._dynamic.discard(oid)
        if o.track_id != NO_TRACK and self._by_track.get(o.track_id) == oid:
            del self._by_track[o.track_id]
        self._flagged.discard(oid)
        old = self._views.pop(oid, None)
        return self._view(o) if old is not None else None


def _iou_sizes(sizes: np.ndarray, size: np.ndarray) -> np.ndarray:
    """IoU of sizes of each row of ``sizes`` with ``size`` (geometry.iou_of_sizes, compiled)."""
    return mk.iou_sizes(np.ascontiguousarray(sizes, dtype=np.float64), np.asarray(size, dtype=np.float64))


def _voxel_centroids(pts: np.ndarray, leaf: float) -> np.ndarray:
    """Centroid per origin-anchored voxel (PCL VoxelGrid semantics), for merging views' points."""
    return np.asarray(voxel_downsample(pts, leaf), dtype=np.float32)


def _projected_boxes(P: np.ndarray, S: np.ndarray, R: np.ndarray, cam: np.ndarray, intr) -> np.ndarray:
    """(N, 4) image boxes (x0, y0, x1, y1) of the 3D boxes (centres P, sizes S), not clipped; a
    corner behind the camera projects far out (the box counts as cut off)."""
    cc = ((P[:, None, :] + S[:, None, :] * _CORNERS[None]) - cam) @ R
    z = np.maximum(cc[..., 2], 1e-3)
    cu = cc[..., 0] / z * intr.fx + intr.cx
    cv = cc[..., 1] / z * intr.fy + intr.cy
    return np.stack([cu.min(1), cv.min(1), cu.max(1), cv.max(1)], axis=1)


def _depth_at(depth: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Median of the valid depth in the (2 _DEPTH_WINDOW + 1)^2 window at each pixel (u, v), and
    whether the window had any."""
    return mk.window_medians(np.asarray(depth), np.asarray(u).astype(np.int64), np.asarray(v).astype(np.int64),
                                  _DEPTH_WINDOW)


def _near_side(pc: np.ndarray, dist: np.ndarray, S: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Depth of each box's near side along the viewing ray to its centre (camera-frame centres
    ``pc`` at ``dist``, map-frame sizes ``S``): the centre depth minus the box's half-extent in
    the ray direction (its support function), so that a large object seen face-on is not taken
    for an occluded one."""
    ray = pc / dist[:, None]
    half = 0.5 * (np.abs(ray @ R.T) * S).sum(1)
    return pc[:, 2] - half * pc[:, 2] / dist
