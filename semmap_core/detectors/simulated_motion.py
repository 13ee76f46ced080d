"""``sim-motion``: a moving-object detector simulated from the simulator's truth.

Boxes of class "moving object" on the visible objects that move faster than ``min_speed``
(missed with ``miss_rate``, corners jittered), and false alarms when the camera turns faster than
``turn_threshold`` — the failure of real motion detectors whose ego-motion compensation breaks
down on fast rotations: Poisson with mean ``false_alarms`` x (turn rate - threshold), large
boxes. Seeded by (config seed, frame index).
"""
from __future__ import annotations

import numpy as np

from ..classes import MOVING_OBJECT
from ..config import PipelineConfig, SimMotionConfig
from ..frame import Detection, Frame
from .base import Detector
from .simulated import eligible, jitter_box, need_truth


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
        return out


def create(config: PipelineConfig) -> Detector:
    return SimMotionDetector(config.detectors.sim_motion)
