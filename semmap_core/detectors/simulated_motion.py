"""``sim-motion``: a moving-object detector simulated from the simulator's truth.

Boxes of class "moving object" on the visible objects that move faster than ``min_speed``
(missed with ``miss_rate``, corners jittered), and two kinds of false alarm:

- fast turns (both models): when the camera turns faster than ``turn_threshold`` — a real
  detector's ego-motion compensation breaks down on fast rotations: Poisson with mean
  ``false_alarms`` x (turn rate - threshold), large boxes;
- parallax (model ``parallax``, the default): a homography compensates a rotation exactly but a
  translation only for one plane. With the camera's translation t (camera frame) since the last
  frame, a pixel at normalised coordinates (x, y) and depth d moves by
  f |(t_x - x t_z, t_y - y t_z)| |1/d - 1/d_ref| pixels more than the homography of the plane at
  d_ref (the median depth: the plane most tracked points lie on) predicts. Connected regions where
  this residual exceeds ``parallax_px`` (near geometry while the camera walks) each fire with
  probability 1 - exp(-``parallax_rate`` x their image fraction), boxed, as real static-scene
  false alarms are. Computed on the depth image at 1/8 resolution.

Seeded by (config seed, frame index).
"""
from __future__ import annotations

import numpy as np

from ..classes import MOVING_OBJECT
from ..config import PipelineConfig, SimMotionConfig
from ..frame import Detection, Frame
from .base import Detector
from .simulated import eligible, jitter_box, need_truth

PARALLAX_STEP = 8  # px: the residual-motion grid's spacing


def parallax_residual(depth: np.ndarray, intr, t_cam: np.ndarray, step: int = PARALLAX_STEP) -> np.ndarray:
    """Residual image motion (px) on a grid of every ``step``-th pixel after the homography of the
    plane at the median depth (module docstring); 0 where the depth is invalid."""
    d = depth[step // 2::step, step // 2::step].astype(float)
    valid = d > 0
    if not valid.any():
        return np.zeros(d.shape)
    d_ref = float(np.median(d[valid]))
    ys, xs = np.mgrid[0:d.shape[0], 0:d.shape[1]]
    x = (xs * step + step // 2 - intr.cx) / intr.fx
    y = (ys * step + step // 2 - intr.cy) / intr.fy
    flow = intr.fx * np.hypot(t_cam[0] - x * t_cam[2], t_cam[1] - y * t_cam[2])
    inv = np.where(valid, 1.0 / np.where(valid, d, 1.0), 1.0 / d_ref)
    return flow * np.abs(inv - 1.0 / d_ref)


class SimMotionDetector(Detector):
    name = "sim-motion"

    def __init__(self, cfg: SimMotionConfig):
        self.cfg = cfg

    def detect(self, frame: Frame) -> list[Detection]:
        truth = need_truth(frame, self.name)
        cfg = self.cfg
        h, w = frame.depth.shape
        rng = np.random.default_rng([cfg.seed, frame.index, 303])
        out: list[Detection] = []
        speed = np.linalg.norm(truth.velocities, axis=1)
        for r in eligible(truth, cfg.min_area, np.inf, h * w):
            miss = rng.random()
            box = jitter_box(truth.boxes[int(truth.ids[r])], cfg.jitter, rng, w, h)
            score = float(rng.uniform(0.6, 0.95))
            if speed[r] < cfg.min_speed or miss < cfg.miss_rate:
                continue
            out.append(Detection(box, score, MOVING_OBJECT, self.name, True))
        excess = truth.camera_angular_speed - cfg.turn_threshold
        if excess > 0 and cfg.false_alarms > 0:
            for _ in range(int(rng.poisson(cfg.false_alarms * excess))):
                bw, bh = rng.uniform(0.1, 0.4) * w, rng.uniform(0.15, 0.6) * h
                x0, y0 = rng.uniform(0, w - bw), rng.uniform(0, h - bh)
                out.append(Detection(np.array([x0, y0, x0 + bw, y0 + bh]), float(rng.uniform(0.5, 0.8)),
                                     MOVING_OBJECT, self.name, True))
        if cfg.model == "parallax" and cfg.parallax_rate > 0 and frame.index > 0 and truth.scene is not None:
            out.extend(self._parallax(frame, truth, w, h))
        return out

    def _parallax(self, frame: Frame, truth, w: int, h: int) -> list[Detection]:
        from scipy import ndimage

        from ..sim.simulator import FPS

        cfg = self.cfg
        prev = truth.scene.camera(truth.time - 1.0 / FPS)
        T = truth.world_from_camera
        t_cam = T[:3, :3].T @ (T[:3, 3] - prev[:3, 3])
        res = parallax_residual(frame.depth, frame.intrinsics, t_cam)
        labels, n = ndimage.label(res > cfg.parallax_px)
        if not n:
            return []
        rng = np.random.default_rng([cfg.seed, frame.index, 313])
        u = rng.random(n)
        cells = labels.size
        out = []
        for k, sl in enumerate(ndimage.find_objects(labels)):
            frac = float((labels[sl] == k + 1).sum()) / cells
            if frac < cfg.parallax_min_area or u[k] >= 1.0 - np.exp(-cfg.parallax_rate * frac):
                continue
            s = PARALLAX_STEP
            box = np.array([sl[1].start * s, sl[0].start * s, sl[1].stop * s, sl[0].stop * s], float)
            box = jitter_box(np.clip(box, 0, [w, h, w, h]), cfg.jitter, rng, w, h)
            out.append(Detection(box, float(rng.uniform(0.5, 0.8)), MOVING_OBJECT, self.name, True))
        return out


def create(config: PipelineConfig) -> Detector:
    return SimMotionDetector(config.detectors.sim_motion)
