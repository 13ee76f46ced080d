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
    """Renders frame ``i`` of a named scene; the same (scene, seed, frames, options) give the same frames.

    ``layout``: the scene's layout (office: "varied" by default, "fixed" the original object set).
    ``drift`` > 0: frames report an odometry-like pose (``drifted_poses``, strength ``drift``);
    rendering and truth use the true pose (``pose``)."""

    def __init__(self, scene: str = "office", seed: int = 0, frames: int = 900, parts: bool = False,
                 width: int = WIDTH, height: int = HEIGHT, persons: int | None = None, noise: bool = True,
                 layout: str | None = None, drift: float = 0.0):
        if scene not in SCENES:
            raise ValueError(f"unknown scene {scene!r}; scenes are {', '.join(SCENES)}")
        self.name, self.seed, self.frames = scene, seed, frames
        self.duration = frames / FPS
        self.drift = float(drift)
        kw = {} if layout is None else {"layout": layout}
        self.scene: Scene = SCENES[scene](seed=seed, duration=self.duration, parts=parts, persons=persons, **kw)
        self._reported: np.ndarray | None = None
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
        """The true camera pose of frame ``index`` (the renderer's and the truth's)."""
        return self.scene.camera(index / FPS)

    def reported_pose(self, index: int) -> np.ndarray:
        """The pose the frame reports: the true one, or with ``drift`` > 0 an odometry-like estimate."""
        if self.drift <= 0:
            return self.pose(index)
        if self._reported is None:
            self._reported = drifted_poses([self.pose(i) for i in range(self.frames)], self.seed, self.drift)
        return self._reported[index].copy()

    def render(self, index: int) -> Frame:
        if not 0 <= index < self.frames:
            raise IndexError(f"frame {index} outside 0..{self.frames - 1}")
        t = index / FPS
        T = self.scene.camera(t)
        rng = np.random.default_rng([self.seed, index, 17])
        rgb, depth, inst, part = self.renderer.render(T, t, rng)
        reported = T if self.drift <= 0 else self.reported_pose(index)
        return Frame(index, t, rgb, depth, self.intrinsics, reported, self.truth(index, T, inst, part))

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


# Odometry drift at strength 1 (visual-inertial odometry keeps gravity, so only yaw and position
# drift): per run a scale error and a yaw-rate bias, per frame noise on the step and the turn.
DRIFT_SCALE_SD = 0.01  # relative error of every step's length, fixed per run
DRIFT_STEP_SD = 0.02  # per-frame noise per axis, as a fraction of the step's length
DRIFT_YAW_BIAS_SD = np.radians(1.0) / 30.0  # rad/s, fixed per run (about 1 degree per 30 s)
DRIFT_YAW_SD = np.radians(0.03)  # rad per frame (random walk: about 1 degree per 30 s)
DRIFT_TURN_SD = 0.01  # per-frame yaw noise as a fraction of the frame's turn


def drifted_poses(poses: list[np.ndarray], seed: int, strength: float) -> np.ndarray:
    """Poses as an odometry reports them: each frame's true motion from the previous frame, with
    errors, chained on the previous reported pose (a random walk; the first pose is exact)."""
    rng = np.random.default_rng([seed, 31])
    k = float(strength)
    scale = 1.0 + k * DRIFT_SCALE_SD * rng.standard_normal()
    yaw_bias = k * DRIFT_YAW_BIAS_SD * rng.standard_normal() / FPS
    out = np.empty((len(poses), 4, 4))
    out[0] = poses[0]
    for i in range(1, len(poses)):
        rel = np.linalg.solve(poses[i - 1], poses[i])
        step = np.linalg.norm(rel[:3, 3])
        turn = np.arccos(np.clip((np.trace(rel[:3, :3]) - 1) / 2, -1, 1))
        noisy = rel.copy()
        noisy[:3, 3] = scale * rel[:3, 3] + k * DRIFT_STEP_SD * step * rng.standard_normal(3)
        P = out[i - 1] @ noisy
        dpsi = yaw_bias + k * (DRIFT_YAW_SD + DRIFT_TURN_SD * turn) * rng.standard_normal()
        c, s = np.cos(dpsi), np.sin(dpsi)
        Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        P[:3, :3] = Rz @ P[:3, :3]  # the heading error turns every later step with it
        out[i] = P
    return out
