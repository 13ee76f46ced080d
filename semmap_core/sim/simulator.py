"""``Simulator``: a scene + renderer producing ``Frame``s with ``FrameTruth``, any frame on demand."""
from __future__ import annotations

import numpy as np

from ..frame import Frame, Intrinsics
from .render import Renderer
from .scene import Scene
from .scenes import SCENES
from .truth import FrameTruth

FPS = 30.0
WIDTH, HEIGHT, FOCAL = 640, 480, 525.0  # Kinect-like pinhole (fx = fy = 525 px at 640 x 480)


def intrinsics_for(width: int, height: int) -> Intrinsics:
    k = width / WIDTH
    return Intrinsics(width, height, FOCAL * k, FOCAL * k, width / 2.0, height / 2.0)


class Simulator:
    """Renders frame ``i`` of a named scene; the same (scene, seed, frames, options) give the same frames."""

    def __init__(self, scene: str = "office", seed: int = 0, frames: int = 900, parts: bool = False,
                 width: int = WIDTH, height: int = HEIGHT, persons: int | None = None, noise: bool = True):
        if scene not in SCENES:
            raise ValueError(f"unknown scene {scene!r}; scenes are {', '.join(SCENES)}")
        self.name, self.seed, self.frames = scene, seed, frames
        self.duration = frames / FPS
        self.scene: Scene = SCENES[scene](seed=seed, duration=self.duration, parts=parts, persons=persons)
        self.intrinsics = intrinsics_for(width, height)
        self.renderer = Renderer(self.scene, self.intrinsics, seed, noise)
        objs = self.scene.objects
        self._ids = np.array([o.id for o in objs], dtype=int)
        self._cls = np.array([o.class_id for o in objs], dtype=int)
        self._dyn = np.array([o.dynamic for o in objs], dtype=bool)
        self._parts = np.array([o.has_parts for o in objs], dtype=bool)
        self._centers = np.array([o.position + o.local_center for o in objs], dtype=float).reshape(-1, 3)
        self._sizes = np.array([o.local_size for o in objs], dtype=float).reshape(-1, 3)
        self._changing = [r for r, o in enumerate(objs) if o.changes]

    def __len__(self) -> int:
        return self.frames

    def pose(self, index: int) -> np.ndarray:
        return self.scene.camera(index / FPS)

    def render(self, index: int) -> Frame:
        if not 0 <= index < self.frames:
            raise IndexError(f"frame {index} outside 0..{self.frames - 1}")
        t = index / FPS
        T = self.scene.camera(t)
        rng = np.random.default_rng([self.seed, index, 17])
        rgb, depth, inst, part = self.renderer.render(T, t, rng)
        return Frame(index, t, rgb, depth, self.intrinsics, T, self.truth(index, T, inst, part))

    def truth(self, index: int, T: np.ndarray, instance: np.ndarray, part_instance: np.ndarray) -> FrameTruth:
        t = index / FPS
        objs = self.scene.objects
        centers = self._centers.copy()
        alive = np.ones(len(objs), dtype=bool)
        vel = np.zeros_like(centers)
        for r in self._changing:
            o = objs[r]
            p = o.position_at(t)
            centers[r] = p + o.local_center
            alive[r] = o.alive(t)
            if o.dynamic:
                vel[r] = (o.position_at(t + 0.05) - o.position_at(t - 0.05)) / 0.1
        counts = np.bincount(instance.ravel(), minlength=int(self._ids.max(initial=0)) + 1)
        pixels = counts[self._ids] if len(self._ids) else np.zeros(0, int)
        dist = np.linalg.norm(centers - T[:3, 3], axis=1)
        Tb, Ta = self.scene.camera(t - 1 / (2 * FPS)), self.scene.camera(t + 1 / (2 * FPS))
        speed = float(np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]) * FPS)
        cosang = (np.trace(Tb[:3, :3].T @ Ta[:3, :3]) - 1) / 2
        ang = float(np.arccos(np.clip(cosang, -1, 1)) * FPS)
        return FrameTruth(index, t, self.name, T, instance, part_instance, self._ids, self._cls, centers,
                          self._sizes, self._dyn, alive, pixels, dist, vel, self._parts, speed, ang, self.scene)

    def __iter__(self):
        for i in range(self.frames):
            yield self.render(i)
