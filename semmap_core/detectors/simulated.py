"""``sim``: a CNN-like box detector simulated from the simulator's instance image.

Reads only ``frame.truth`` (and the image size). Per visible object (at least ``min_area`` of
the image, centre within ``max_range``): missed with ``miss_rate``; otherwise its instance-pixel
box with corner noise of ``jitter`` x box size, a score skewed towards 1, and with probability
``confusion`` the class of a confusable partner (chair <-> bench, tv <-> laptop, ...).
``class_scores`` is a YOLOX-like vector: the reported class carries the score, the partner class
some mass (much when the report is a confusion, so fusing views can recover the true class).
False positives follow a stratified process: event k falls at frame (k + u_k) / rate with
u_k uniform, so N frames hold N x rate of them give or take one, at random frames. Everything
is seeded by (config seed, frame index): replays give the same detections.
"""
from __future__ import annotations

import numpy as np

from ..classes import NUM_CLASSES, class_id
from ..config import PipelineConfig, SimDetectorConfig
from ..errors import SemmapError
from ..frame import Detection, Frame
from .base import Detector

_PAIRS = [("chair", "bench"), ("tv", "laptop"), ("couch", "bench"), ("couch", "chair"), ("bottle", "vase"),
          ("cup", "vase"), ("dining table", "bench"), ("book", "laptop"), ("potted plant", "vase"),
          ("refrigerator", "oven"), ("microwave", "oven"), ("clock", "tv"), ("pallet", "cardboard box"),
          ("rack", "gate"), ("forklift", "truck"), ("cardboard box", "suitcase")]
CONFUSABLE: dict[int, list[int]] = {}
for _a, _b in _PAIRS:
    CONFUSABLE.setdefault(class_id(_a), []).append(class_id(_b))
    CONFUSABLE.setdefault(class_id(_b), []).append(class_id(_a))


def jitter_box(box: np.ndarray, frac: float, rng: np.random.Generator, w: int, h: int) -> np.ndarray:
    bw, bh = box[2] - box[0], box[3] - box[1]
    out = box + rng.normal(0.0, 1.0, 4) * frac * np.array([bw, bh, bw, bh])
    out = np.clip(out, 0, [w, h, w, h])
    out[2] = max(out[2], min(out[0] + 2.0, w))
    out[3] = max(out[3], min(out[1] + 2.0, h))
    return out.astype(float)


def need_truth(frame: Frame, name: str):
    if frame.truth is None:
        raise SemmapError(f"frame {frame.index}: detector {name!r} needs a simulated recording (sim://...); "
                          "this frame has no ground truth")
    return frame.truth


def eligible(truth, cfg_min_area: float, max_range: float, image_area: int) -> np.ndarray:
    """Rows of the objects a detector can see in this frame."""
    return np.flatnonzero(truth.alive & (truth.pixels > 0) & (truth.pixels >= cfg_min_area * image_area)
                          & (truth.distances <= max_range))


class SimDetector(Detector):
    name = "sim"

    def __init__(self, cfg: SimDetectorConfig):
        self.cfg = cfg

    def detect(self, frame: Frame) -> list[Detection]:
        truth = need_truth(frame, self.name)
        cfg = self.cfg
        h, w = frame.depth.shape
        rng = np.random.default_rng([cfg.seed, frame.index, 101])
        out: list[Detection] = []
        boxes = truth.boxes
        for r in eligible(truth, cfg.min_area, cfg.max_range, h * w):
            # Draw every number for every object, missed or not, so one setting does not shift
            # the others' random streams.
            miss, conf_u, noise = rng.random(), rng.random(), rng.random(6)
            box = jitter_box(boxes[int(truth.ids[r])], cfg.jitter, rng, w, h)
            if miss < cfg.miss_rate:
                continue
            true_cls = int(truth.class_ids[r])
            partners = CONFUSABLE.get(true_cls, [])
            cls = true_cls
            if partners and conf_u < cfg.confusion:
                cls = partners[int(noise[0] * len(partners)) % len(partners)]
            score = cfg.score_low + (1 - cfg.score_low) * float(rng.beta(5, 2))
            out.append(Detection(box, score, cls, self.name, False,
                                 class_scores(cls, true_cls, partners, score, noise, rng)))
        out.extend(self._false_positives(frame, truth, w, h))
        return out

    def _false_positives(self, frame: Frame, truth, w: int, h: int) -> list[Detection]:
        rate, cfg = self.cfg.false_positives, self.cfg
        if rate <= 0:
            return []
        out = []
        classes = np.unique(truth.class_ids) if len(truth.class_ids) else np.array([class_id("chair")])
        f = frame.index
        for k in range(int(np.floor(f * rate)) - 1, int(np.floor((f + 1) * rate)) + 1):
            if k < 0:
                continue
            rng = np.random.default_rng([cfg.seed, k, 202])
            if not f <= (k + rng.random()) / rate < f + 1:
                continue
            bw, bh = rng.uniform(0.05, 0.3) * w, rng.uniform(0.05, 0.35) * h
            x0, y0 = rng.uniform(0, w - bw), rng.uniform(0, h - bh)
            cls = int(classes[rng.integers(len(classes))])
            score = cfg.score_low + (1 - cfg.score_low) * float(rng.beta(2, 4))
            partners = CONFUSABLE.get(cls, [])
            out.append(Detection(np.array([x0, y0, x0 + bw, y0 + bh]), score, cls, self.name, False,
                                 class_scores(cls, cls, partners, score, rng.random(6), rng)))
        return out


def class_scores(cls: int, true_cls: int, partners: list[int], score: float, u: np.ndarray,
                 rng: np.random.Generator) -> np.ndarray:
    """A YOLOX-like per-class score vector peaking at ``cls``."""
    s = np.zeros(NUM_CLASSES, dtype=np.float32)
    others = rng.integers(0, 80, 3)
    s[others] = 0.03 * u[3:6]
    if cls != true_cls:  # a confusion: the true class is nearly as strong
        s[true_cls] = score * (0.5 + 0.45 * u[1])
    else:
        for p in partners:
            s[p] = score * (0.05 + 0.35 * u[2])
    s[cls] = score
    return s


def create(config: PipelineConfig) -> Detector:
    return SimDetector(config.detectors.sim)
