"""The simulator's world model: objects made of axis-aligned boxes, their motion and events.

Everything is a function of time so that any frame can be rendered on its own (random access,
deterministic). World frame: z up, floor at z = 0, metres.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

PARTS_PER_OBJECT = 16  # part ids are object_id * 16 + part index + 1


def part_id(obj_id: int, k: int) -> int:
    return obj_id * PARTS_PER_OBJECT + k + 1


@dataclass
class SmoothPath:
    """A walk along smoothed waypoints at constant speed, from ``t_start`` until the end."""

    points: np.ndarray  # (K, 2) xy after smoothing
    t_start: float
    speed: float
    cum: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.cum = np.concatenate([[0.0], np.cumsum(seg)])

    @property
    def t_end(self) -> float:
        return self.t_start + self.cum[-1] / self.speed

    def at(self, t: float) -> np.ndarray:
        s = np.clip((t - self.t_start) * self.speed, 0.0, self.cum[-1])
        x = np.interp(s, self.cum, self.points[:, 0])
        y = np.interp(s, self.cum, self.points[:, 1])
        return np.array([x, y])


def chaikin(points: np.ndarray, iterations: int = 4) -> np.ndarray:
    """Corner-cutting smoothing of an open polyline (keeps both end points)."""
    p = np.asarray(points, dtype=float)
    for _ in range(iterations):
        q = 0.75 * p[:-1] + 0.25 * p[1:]
        r = 0.25 * p[:-1] + 0.75 * p[1:]
        mid = np.empty((2 * len(q), p.shape[1]))
        mid[0::2], mid[1::2] = q, r
        p = np.vstack([p[:1], mid, p[-1:]])
    return p


@dataclass
class SimObject:
    """An object: boxes in its own frame (origin on the floor under it), placed at ``position``.

    ``boxes`` rows are cx, cy, cz, sx, sy, sz relative to the origin; ``box_part`` gives the
    part index of each box (objects "made of parts" have several; the truth lists the parts
    separately only when ``has_parts``). Persons follow ``trips``; semi-static objects have
    ``removed_at`` or ``moved_at``/``moved_to``.
    """

    id: int
    class_id: int
    boxes: np.ndarray
    albedo: np.ndarray  # (3,) 0..1
    position: np.ndarray  # (3,)
    box_part: np.ndarray | None = None
    has_parts: bool = False
    dynamic: bool = False
    trips: list[SmoothPath] = field(default_factory=list)
    removed_at: float | None = None
    moved_at: float | None = None
    moved_to: np.ndarray | None = None
    yaw: float = 0.0

    def __post_init__(self) -> None:
        self.boxes = np.asarray(self.boxes, dtype=float).reshape(-1, 6)
        if self.box_part is None:
            self.box_part = np.zeros(len(self.boxes), dtype=int)
        bounds = self._bounds()
        lo, hi = bounds[:, :3].min(0), bounds[:, 3:].max(0)
        self.local_center = (lo + hi) / 2
        self.local_size = hi - lo

    @property
    def changes(self) -> bool:
        """Moves, appears or disappears during the recording (rendered per frame)."""
        return self.dynamic or self.removed_at is not None or self.moved_at is not None

    def trip_at(self, t: float) -> SmoothPath | None:
        for trip in self.trips:
            if trip.t_start <= t <= trip.t_end:
                return trip
        return None

    def alive(self, t: float) -> bool:
        if self.removed_at is not None and t >= self.removed_at:
            return False
        if self.trips:
            return self.trip_at(t) is not None
        return True

    def position_at(self, t: float) -> np.ndarray:
        if self.trips:
            trip = self.trip_at(t)
            if trip is None:  # outside the room: park at the nearest trip end (not alive anyway)
                trip = min(self.trips, key=lambda tr: min(abs(t - tr.t_start), abs(t - tr.t_end)))
            xy = trip.at(t)
            return np.array([xy[0], xy[1], self.position[2]])
        if self.moved_at is not None and t >= self.moved_at:
            return np.asarray(self.moved_to, dtype=float)
        return self.position

    def _bounds(self) -> np.ndarray:
        """(K, 6) min and max corner of each box in the object's frame, after the yaw."""
        b = self.boxes
        if not self.yaw:
            return np.hstack([b[:, :3] - b[:, 3:] / 2, b[:, :3] + b[:, 3:] / 2])
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        # Half extents of a turned box along x and y: |c| hx + |s| hy and |s| hx + |c| hy.
        hx = (abs(c) * b[:, 3] + abs(s) * b[:, 4]) / 2
        hy = (abs(s) * b[:, 3] + abs(c) * b[:, 4]) / 2
        cx, cy = c * b[:, 0] - s * b[:, 1], s * b[:, 0] + c * b[:, 1]
        return np.stack([cx - hx, cy - hy, b[:, 2] - b[:, 5] / 2, cx + hx, cy + hy, b[:, 2] + b[:, 5] / 2], 1)

    def world_boxes(self, t: float) -> np.ndarray:
        """Boxes at time t in the world (axis-aligned bounds of each box when turned by ``yaw``)."""
        if self.yaw:
            bd = self._bounds()
            b = np.hstack([(bd[:, :3] + bd[:, 3:]) / 2, bd[:, 3:] - bd[:, :3]])
        else:
            b = self.boxes.copy()
        b[:, :3] += self.position_at(t)
        return b

    def turn_vertices(self, v: np.ndarray, t: float) -> np.ndarray:
        """Vertices of the unturned boxes placed at ``position_at(t)``, turned by ``yaw`` about it."""
        if not self.yaw:
            return v
        p = self.position_at(t)
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        x, y = v[:, 0] - p[0], v[:, 1] - p[1]
        out = v.copy()
        out[:, 0], out[:, 1] = p[0] + c * x - s * y, p[1] + s * x + c * y
        return out


@dataclass
class Scene:
    """A whole simulated recording: objects, background boxes, camera path, timing."""

    name: str
    objects: list[SimObject]
    background: np.ndarray  # (M, 6) boxes of floor, walls, ceiling, unlabelled furniture
    background_albedo: np.ndarray  # (M, 3)
    background_kind: np.ndarray  # (M,) 0 furniture/wall, 1 floor (checker texture)
    camera: Callable[[float], np.ndarray]  # t -> 4x4 world_from_camera
    duration: float
    max_range: float = 8.0
    seed: int = 0

    def __post_init__(self) -> None:
        self._by_id = {o.id: o for o in self.objects}

    def __deepcopy__(self, memo: dict) -> "Scene":
        # A scene never changes after it is built; frames (and pipeline snapshots holding them)
        # share it instead of copying thousands of objects.
        return self

    def object(self, obj_id: int) -> SimObject:
        return self._by_id[obj_id]

    def part_boxes(self, obj_id: int, t: float) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """(part id, centre, size) of each part of an object at time t."""
        o = self._by_id[obj_id]
        wb = o.world_boxes(t)
        out = []
        for k in np.unique(o.box_part):
            sel = wb[o.box_part == k]
            lo = (sel[:, :3] - sel[:, 3:] / 2).min(0)
            hi = (sel[:, :3] + sel[:, 3:] / 2).max(0)
            out.append((part_id(o.id, int(k)), (lo + hi) / 2, hi - lo))
        return out

    def grid_labels(self, t: float, resolution: float, include_dynamic: bool = False) -> dict[tuple[int, int], int]:
        """See ``FrameTruth.grid_labels``."""
        if resolution <= 0:
            raise ValueError(f"grid resolution must be > 0, got {resolution}")
        top: dict[tuple[int, int], float] = {}
        label: dict[tuple[int, int], int] = {}
        eps = 1e-9
        for o in self.objects:
            if not o.alive(t) or (o.dynamic and not include_dynamic):
                continue
            for b in o.world_boxes(t):
                lo, hi = b[:3] - b[3:] / 2, b[:3] + b[3:] / 2
                i0, i1 = int(np.floor(lo[0] / resolution)), int(np.floor((hi[0] - eps) / resolution))
                j0, j1 = int(np.floor(lo[1] / resolution)), int(np.floor((hi[1] - eps) / resolution))
                for i in range(i0, i1 + 1):
                    for j in range(j0, j1 + 1):
                        if hi[2] > top.get((i, j), -np.inf):
                            top[(i, j)] = hi[2]
                            label[(i, j)] = o.class_id
        return label


def box_triangles(boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (8B, 3) and outward-wound triangles (12B, 3) of B axis-aligned boxes."""
    boxes = np.asarray(boxes, dtype=float).reshape(-1, 6)
    corners = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    v = boxes[:, None, :3] + corners[None] * boxes[:, None, 3:]
    f = faces[None] + 8 * np.arange(len(boxes))[:, None, None]
    return v.reshape(-1, 3), f.reshape(-1, 3)
