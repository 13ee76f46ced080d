"""The map's state: its objects (``MapObject``), their voxel evidence, the uniform grid index and
the per-frame view the stages read (``FrameView``).

``MapStore`` holds everything the stages share: objects by id, the tracking-id index, the ids of
dynamic objects, the grid of centres (expectation and association look only at the cells near
the camera and the detections, so 5,000 objects cost about what 100 do), the reported views and
the last floor seen. Stages are functions of (store, config, frame view); none reaches through
``ObjectMap``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..classes import SUPPORT_CLASSES, class_id
from ..config import PipelineConfig
from ..frame import NO_TRACK, Detection, Frame, Intrinsics
from ..geometry import transform_points, voxel_indices, voxel_keys
from ..kernels import common as kc
from ..kernels import mapping as mk
from ..persistence import FILTER_TERMS, PersistenceFilter, RowFilter, write_filter
from ..results import ObjectView


@dataclass(frozen=True)
class FrameView:
    """One frame as the map stages see it: the frame, its rigid pose (4x4 world_from_camera) and time."""

    frame: Frame
    T: np.ndarray
    t: float

    @property
    def intr(self) -> Intrinsics:
        return self.frame.intrinsics

    @property
    def depth(self) -> np.ndarray:
        return self.frame.depth

    @property
    def R(self) -> np.ndarray:
        return self.T[:3, :3]

    @property
    def cam(self) -> np.ndarray:
        return self.T[:3, 3]


class Trajectory:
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


class Evidence:
    """Per static object: how many of its detections hit each map voxel (sorted packed keys + counts).

    The box of the voxels hit by at least ``evidence_fraction`` x the best-hit voxel's count keeps
    what is seen again and again from different views (the object) and drops what only some views
    contain (floor around it, a neighbour); the paper's mean of cluster centres sits on the visible
    surface instead."""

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

    def rekeyed(self, old_leaf: float, leaf: float, T: np.ndarray | None = None) -> None:
        """Re-key in place from the ``old_leaf`` grid (optionally in another frame, ``T`` = this frame
        from that one) to the ``leaf`` grid: each old voxel's count goes to the new voxel holding its
        centre, the largest where several meet (one detection hitting two old voxels hit the new one once)."""
        if not len(self.keys):
            return
        centres = (voxel_indices(self.keys) + 0.5) * float(old_leaf)
        if T is not None:
            centres = transform_points(T, centres)
        new, inv = np.unique(voxel_keys(centres, float(leaf)), return_inverse=True)
        merged = np.zeros(len(new), np.int64)
        np.maximum.at(merged, inv.reshape(-1), self.counts)
        self.keys, self.counts = new, merged

    def supported(self, frac: float, leaf: float, link: float = 0.0,
                  up: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The voxels hit at least max(1, ``frac`` x the best-hit voxel's count) times: their bounds
        (lo, hi) and centres (float32; none without evidence). With ``link`` > 0 and the vertical
        ``up`` known, only those whose footprint lies in the most-hit single-linkage group of
        footprints (distance <= ``link``): a neighbour that came along stands on a footprint of its own."""
        if link <= 0 or up is None:
            return mk.supported_voxels(self.keys, self.counts, float(frac), float(leaf))
        return mk.supported_footprint(self.keys, self.counts, float(frac), float(leaf),
                                      np.ascontiguousarray(up, dtype=np.float64), float(link))

    def seen_fraction(self, keys: np.ndarray) -> float:
        """The share of ``keys`` (sorted unique voxel keys) that some detection of this object hit."""
        if not len(keys) or not len(self.keys):
            return 0.0
        return float((mk.counts_at(self.keys, self.counts, np.asarray(keys, np.int64)) > 0).mean())

    def __len__(self) -> int:
        return len(self.keys)


class Columns:
    """The objects' centres, sizes, class ids, dynamic flags, last-seen times and persistence
    filters' terms (``filt``, columns ``persistence.F_*``, read through ``RowFilter``) as arrays,
    one row (slot) per object: the stages read them for many objects at once."""

    _names = ("pos", "size", "cls", "dyn", "last", "filt")

    def __init__(self, capacity: int = 64) -> None:
        self.pos = np.zeros((capacity, 3))
        self.size = np.zeros((capacity, 3))
        self.cls = np.zeros(capacity, np.int64)
        self.dyn = np.zeros(capacity, bool)
        self.last = np.zeros(capacity)
        self.filt = np.zeros((capacity, FILTER_TERMS))
        self._free = list(range(capacity - 1, -1, -1))

    def alloc(self) -> int:
        if not self._free:  # double the capacity; rows keep their slots
            n = len(self.cls)
            for name in self._names:
                old = getattr(self, name)
                grown = np.zeros((2 * n,) + old.shape[1:], old.dtype)
                grown[:n] = old
                setattr(self, name, grown)
            self._free = list(range(2 * n - 1, n - 1, -1))
        return self._free.pop()

    def release(self, slot: int) -> None:
        self._free.append(slot)


def _column(name: str, doc: str, kind: type | None = None):
    # kind None: the row itself (a view into the column); else the element as a Python value
    def row(self):
        return getattr(self._cols, name)[self._slot]

    def get(self):
        return kind(getattr(self._cols, name)[self._slot])

    def set_(self, value):
        getattr(self._cols, name)[self._slot] = value

    return property(row if kind is None else get, set_, doc=doc)


class MapObject:
    """One object of the map (the paper's o_n plus what Nakajima & Saito's semantics need). Its
    centre, size, class, dynamic flag, last-seen time and persistence filter live in a ``Columns``
    row: the store's while it is in the map, a private one before and after."""

    # position and size are views of the row: copy one to keep it across an update
    position = _column("pos", "(3,) centre, map frame")
    size = _column("size", "(3,) axis-aligned extent")
    class_id = _column("cls", "class id", int)
    dynamic = _column("dyn", "dynamic flag", bool)
    last_seen = _column("last", "time of the last association (s)", float)

    @property
    def filter(self) -> RowFilter:
        """The persistence filter, a view of the row (a new view each time: views do not follow a
        move to another row); setting one copies its state into the row."""
        return RowFilter(self._cols, self._slot)

    @filter.setter
    def filter(self, f: PersistenceFilter) -> None:
        write_filter(self._cols, self._slot, f)

    def __init__(self, id: int, class_id: int, dynamic: bool, track_id: int, position: np.ndarray,
                 size: np.ndarray, updates: int, filter: PersistenceFilter, persistence: float, first_seen: float,
                 last_seen: float, points: np.ndarray | None = None, class_probs: np.ndarray | None = None,
                 gamma: float = 0.0, misses: int = 0, missed_views: int = 0) -> None:
        self._cols, self._slot = Columns(1), 0
        self.id, self.track_id, self.updates = id, track_id, updates
        self.position, self.size, self.class_id, self.dynamic, self.last_seen = position, size, class_id, dynamic, last_seen
        self.filter = filter  # persistence.PersistenceFilter, copied into the row
        self.persistence, self.first_seen = persistence, first_seen
        self.trajectory = Trajectory()
        self.points = np.empty((0, 3), np.float32) if points is None else points  # map frame
        self.class_probs, self.gamma = class_probs, gamma
        self.evidence = Evidence()  # static objects' voxel hit counts
        self.misses = misses  # expected-but-missed frames since the last association
        self.missed_views = missed_views  # expected-but-missed frames in all (presence-evidence ones included)
        self.apart_anchor: np.ndarray | None = None  # static: its position when its apart counts began
        self.expected = False
        self.associated = False

    def move_to(self, cols: Columns, slot: int) -> None:
        """Move this object's row into ``cols`` at ``slot``."""
        row = (self.position.copy(), self.size.copy(), self.class_id, self.dynamic, self.last_seen,
               self._cols.filt[self._slot].copy())
        self._cols, self._slot = cols, slot
        self.position, self.size, self.class_id, self.dynamic, self.last_seen, cols.filt[slot] = row


@dataclass
class Det:
    """A segmented detection in the map frame."""

    detection: Detection
    position: np.ndarray
    size: np.ndarray
    points: np.ndarray
    fit: float = 1.0  # the segment's box_fit
    depth: float = float("nan")  # the segment centre's depth in the camera frame (its z there)


class Grid:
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


def grid_cell(cfg: PipelineConfig) -> float:
    """Cell edge of the grid: association looks +-max_distance around a detection, expectation at
    the frustum's bounding box; max(max_distance, range / 5) keeps both to a few hundred cells."""
    a = cfg.association
    return max(a.max_distance, a.expectation_range / 5.0, 0.05)


class MapStore:
    """The objects and the indexes over them (see the module docstring)."""

    def __init__(self, cfg: PipelineConfig) -> None:
        self.objects: dict[int, MapObject] = {}
        self.next_id = 1
        self.by_track: dict[int, int] = {}  # tracking id -> object id
        self.dynamic: set[int] = set()  # ids of dynamic objects (predicted forward when unseen)
        self.grid = Grid(grid_cell(cfg))
        self.views: dict[int, ObjectView] = {}  # reported (confirmed) objects' current views
        self.floor_w: tuple[np.ndarray, float] | None = None  # the last floor seen (map frame, n down)
        self.flagged: set[int] = set()  # ids whose view shows expected/associated from last frame
        self.supports = {class_id(name) for name in SUPPORT_CLASSES}  # keep all footprint groups
        self.cols = Columns()

    def regrid(self, cfg: PipelineConfig) -> None:
        """A new grid when the config's cell edge changed."""
        if grid_cell(cfg) != self.grid.cell:
            self.grid = Grid(grid_cell(cfg))
            for o in self.objects.values():
                self.grid.insert(o.id, o.position)

    def add(self, o: MapObject) -> None:
        o.move_to(self.cols, self.cols.alloc())
        self.objects[o.id] = o
        self.grid.insert(o.id, o.position)
        if o.dynamic:
            self.dynamic.add(o.id)
        if o.track_id != NO_TRACK:
            self.by_track[o.track_id] = o.id

    def near(self, lo: np.ndarray, hi: np.ndarray) -> list[MapObject]:
        """The objects whose grid cell overlaps [lo, hi]."""
        return [self.objects[i] for i in self.grid.query_box(lo, hi)]

    def confirmed(self, o: MapObject, cfg: PipelineConfig) -> bool:
        """Reported once associated ``confirm_updates`` times (keeps one-off false detections out of
        the map); once confirmed, it stays reported."""
        pc = cfg.persistence
        need = pc.confirm_updates_dynamic if o.dynamic else pc.confirm_updates
        return o.updates >= need or o.id in self.views

    def touch_view(self, o: MapObject, cfg: PipelineConfig) -> None:
        if self.confirmed(o, cfg):
            self.views[o.id] = view_of(o)

    def remove(self, oid: int) -> ObjectView | None:
        """Take an object out; its last view when it was reported."""
        o = self.objects.pop(oid)
        slot = o._slot
        o.move_to(Columns(1), 0)  # a removed object keeps its values
        self.cols.release(slot)
        self.grid.remove(oid)
        self.dynamic.discard(oid)
        if o.track_id != NO_TRACK and self.by_track.get(o.track_id) == oid:
            del self.by_track[o.track_id]
        self.flagged.discard(oid)
        old = self.views.pop(oid, None)
        return view_of(o) if old is not None else None


def view_of(o: MapObject) -> ObjectView:
    """The read-only view of an object that the map reports."""
    return ObjectView(id=o.id, class_id=o.class_id, dynamic=o.dynamic, track_id=o.track_id,
                      position=o.position.copy(), size=o.size.copy(), updates=o.updates,
                      persistence=float(o.persistence), first_seen=o.first_seen, last_seen=o.last_seen,
                      trajectory=o.trajectory.array(),
                      class_probs=None if o.class_probs is None else np.array(o.class_probs, copy=True),
                      expected=o.expected, associated=o.associated, n_points=len(o.points))


def centres_sizes(objs: list[MapObject]) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) centres and sizes of ``objs`` (objects in one store: rows of its columns)."""
    if not objs:
        return np.zeros((0, 3)), np.zeros((0, 3))
    cols = objs[0]._cols
    slots = np.fromiter((o._slot for o in objs), np.int64, len(objs))
    return cols.pos[slots], cols.size[slots]
