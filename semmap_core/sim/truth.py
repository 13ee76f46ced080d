"""Ground truth the simulator attaches to each frame (``Frame.truth``).

Only the simulated detectors and the evaluation read it. Per-object data is kept as arrays (the
stress scene has thousands of objects); ``objects`` builds the ``TrueObject`` list lazily.
The world is z-up with the floor at z = 0 (``FrameTruth.up``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

from ..classes import class_name

if TYPE_CHECKING:  # pragma: no cover
    from .scene import Scene

NO_PARENT = 0  # parent id of a whole object (object ids start at 1)


@dataclass
class TrueObject:
    """One true object (or, with ``parent`` set, one disjoint part of an object) at one frame.

    ``center``/``size`` are the axis-aligned world box of its geometry at this frame. ``visible``
    means at least one pixel of the instance image shows it; ``pixels`` counts them and
    ``distance`` is the distance of the centre from the camera.
    """

    id: int
    class_id: int
    center: np.ndarray
    size: np.ndarray
    dynamic: bool
    alive: bool
    visible: bool
    parent: int = NO_PARENT
    pixels: int = 0
    distance: float = float("inf")
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    has_parts: bool = False  # made of disjoint parts (listed in FrameTruth.parts)

    @property
    def class_name(self) -> str:
        return class_name(self.class_id)

    @property
    def box_min(self) -> np.ndarray:
        return self.center - self.size / 2

    @property
    def box_max(self) -> np.ndarray:
        return self.center + self.size / 2


@dataclass
class FrameTruth:
    """Truth of one simulated frame. Arrays are indexed like ``ids`` (one row per object)."""

    index: int
    time: float
    scene_name: str
    world_from_camera: np.ndarray
    instance: np.ndarray  # (H, W) int32 object id, 0 = background (floor, walls, unlabelled furniture)
    part_instance: np.ndarray  # (H, W) int32 part id (see Scene.part_id), 0 = background
    ids: np.ndarray  # (N,) int
    class_ids: np.ndarray
    centers: np.ndarray  # (N, 3)
    sizes: np.ndarray  # (N, 3)
    dynamic: np.ndarray  # (N,) bool
    alive: np.ndarray
    pixels: np.ndarray  # (N,) int visible pixel count
    distances: np.ndarray  # (N,) m, centre to camera
    velocities: np.ndarray  # (N, 3) m/s
    has_parts: np.ndarray  # (N,) bool
    camera_speed: float  # m/s
    camera_angular_speed: float  # rad/s
    scene: "Scene" = field(repr=False, default=None)
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)

    # ---- per object ----------------------------------------------------------------------
    @property
    def visible(self) -> np.ndarray:
        return self.pixels > 0

    @cached_property
    def _row_of(self) -> dict[int, int]:
        return {int(i): r for r, i in enumerate(self.ids)}

    def row(self, obj_id: int) -> int:
        return self._row_of[int(obj_id)]

    def _make(self, r: int) -> TrueObject:
        return TrueObject(int(self.ids[r]), int(self.class_ids[r]), self.centers[r].copy(), self.sizes[r].copy(),
                          bool(self.dynamic[r]), bool(self.alive[r]), bool(self.pixels[r] > 0), NO_PARENT,
                          int(self.pixels[r]), float(self.distances[r]), self.velocities[r].copy(),
                          bool(self.has_parts[r]))

    @cached_property
    def objects(self) -> list[TrueObject]:
        """Every object of the scene (alive or not) at this frame."""
        return [self._make(r) for r in range(len(self.ids))]

    def object(self, obj_id: int) -> TrueObject:
        return self.objects[self.row(obj_id)]

    @cached_property
    def parts(self) -> list[TrueObject]:
        """The disjoint parts of objects built from parts (``sim://office?parts=1``), ``parent`` set."""
        if self.scene is None:
            return []
        out = []
        counts = np.bincount(self.part_instance.ravel())
        for r in np.flatnonzero(self.has_parts):
            oid = int(self.ids[r])
            for pid, center, size in self.scene.part_boxes(oid, self.time):
                n = int(counts[pid]) if pid < len(counts) else 0
                out.append(TrueObject(pid, int(self.class_ids[r]), center, size, bool(self.dynamic[r]),
                                      bool(self.alive[r]), n > 0, oid, n,
                                      float(np.linalg.norm(center - self.world_from_camera[:3, 3]))))
        return out

    @cached_property
    def boxes(self) -> dict[int, np.ndarray]:
        """xyxy pixel box (no +1: x1 = last column + 1) of every visible object's instance pixels."""
        from scipy import ndimage

        out: dict[int, np.ndarray] = {}
        for k, sl in enumerate(ndimage.find_objects(self.instance), start=1):
            if sl is not None:
                out[k] = np.array([sl[1].start, sl[0].start, sl[1].stop, sl[0].stop], dtype=float)
        return out

    # ---- warehouse semantic grid (issue 9) -------------------------------------------------
    def grid_labels(self, resolution: float, include_dynamic: bool = False) -> dict[tuple[int, int], int]:
        """True class of every occupied 2D cell of the ground-plane grid at this frame.

        Cell ``(i, j)`` covers ``[i*res, (i+1)*res) x [j*res, (j+1)*res)`` in world x, y. A cell is
        occupied when any box of an alive object's geometry overlaps it (the end-point model puts
        a point of that surface there); where objects overlap, the one reaching highest wins.
        """
        if self.scene is None:
            raise ValueError("grid_labels needs the truth's scene")
        return self.scene.grid_labels(self.time, resolution, include_dynamic)
