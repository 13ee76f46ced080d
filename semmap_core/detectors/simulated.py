"""``sim``: a CNN-like box detector simulated from the simulator's truth.

Reads only ``frame.truth`` (and the image size and depth). Two models (``detectors.sim.model``):

**calibrated** (default), fitted to YOLOX-Nano on real frames (docs/decisions.md). Per visible
object (at least ``min_area`` of the image, centre within ``max_range``):

- detection probability ``p = rate(class, object) x size(s) x occlusion(v) x inside^g``: ``rate``
  the class's large-object rate with a per-object log-odds offset (some chairs are hard to see
  from everywhere), ``size(s) = s^k / (s^k + size_half^k)`` for ``s`` = the square root of the
  object's full projected area, ``occlusion`` linear from 0 at ``visible_min`` to 1 at
  ``visible_full`` in ``v`` = visible pixels / the part of its silhouette inside the image, and
  ``inside`` that part's fraction of the whole silhouette, ``g`` = ``truncation_power`` (a
  detector finds a table from a corner of it, a chair hidden behind the table's top not). The
  silhouette is the union of the object's boxes' projections rasterised at a coarse step;
- misses correlated in time: each object carries a uniform draw ``u`` renewed at each frame with
  probability ``1 / hold`` (and at frame 0); it is detected while ``u < p``. For a constant ``p``
  this is a two-state (hit/miss) Markov chain with stay probabilities ``1 - (1 - p) / hold``
  (hit) and ``1 - p / hold`` (miss): mean miss run ``hold / p``, mean hit run ``hold / (1 - p)``,
  and the hit rate is ``p`` whatever ``hold`` is. The renewals are a per-object sequence seeded by
  (seed, object, block of frames), so any frame is computed alone: replays and seeks agree;
- the box: the visible pixels' box, reaching a uniform fraction up to ``amodal`` of the way to the
  full projection (a partial box on an occluded or truncated object), corner noise ``jitter``;
- class confusion with the measured pairs (``confusions``, "true->reported": probability);
- false boxes at clutter places: per seed, Poisson(``false_places[class]``) fixed world points on
  the scene's walls and furniture, each reported while in view and not hidden by the depth, with
  its own on/off draw as above (on with ``false_on``, kept ``false_hold`` frames on average).

**independent** (the old model): each object missed with ``miss_rate`` independently each frame;
its instance-pixel box with corner noise; ``confusion`` with a confusable partner; false boxes
from a stratified process (event k at frame (k + u_k) / rate): N frames hold N x rate of them
give or take one, anywhere in the image.

``class_scores`` is a YOLOX-like vector: the reported class carries the score, the partner class
some mass (much when the report is a confusion, so fusing views can recover the true class).
Everything is seeded by (config seed, frame index) or by (config seed, object or place, block of
frames): replays give the same detections.
"""
from __future__ import annotations

from functools import lru_cache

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

RENEW_BLOCK = 64  # frames per seeded block of an object's renewal sequence
# Typical (width, height) in metres of what a false box of a class frames (the clutter a detector
# takes for one: a stool for a chair, a jar for a cup, a dark window for a screen).
CLUTTER_SIZE = {"chair": (0.5, 0.8), "cup": (0.09, 0.11), "dining table": (1.2, 0.6), "tv": (0.8, 0.5),
                "bench": (1.0, 0.5), "bottle": (0.08, 0.25), "book": (0.17, 0.24), "couch": (1.6, 0.8),
                "laptop": (0.34, 0.24), "potted plant": (0.4, 0.6), "sink": (0.6, 0.25), "microwave": (0.5, 0.3),
                "oven": (0.6, 0.6)}
DEFAULT_CLUTTER_SIZE = (0.4, 0.4)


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


# ---- the correlated hit/miss draw ------------------------------------------------------------
@lru_cache(maxsize=8192)
def _renewal_block(seed: int, kind: int, key: int, block: int, hold: float) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng([seed, kind, key, block, 404])
    r, u = rng.random(RENEW_BLOCK), rng.random(RENEW_BLOCK)
    renew = r < 1.0 / max(hold, 1.0)
    if block == 0:
        renew[0] = True
    return np.flatnonzero(renew), u


def held_draw(seed: int, kind: int, key: int, frame: int, hold: float) -> float:
    """The uniform draw of object (or place) ``key`` at ``frame``: the one made at its last renewal.

    Renewals happen at each frame with probability 1 / hold; the sequence is seeded per block of
    ``RENEW_BLOCK`` frames, so the draw depends on (seed, kind, key, frame, hold) only.
    """
    block = frame // RENEW_BLOCK
    last = frame - block * RENEW_BLOCK
    while True:
        idx, u = _renewal_block(seed, kind, key, block, float(hold))
        k = np.searchsorted(idx, last, side="right")
        if k:
            return float(u[idx[k - 1]])
        block, last = block - 1, RENEW_BLOCK - 1


@lru_cache(maxsize=8192)
def _object_normal(seed: int, scene_seed: int, oid: int) -> float:
    """The standard normal draw of an object's log-odds offset (fixed per seed, scene and object:
    drawn once, not every frame)."""
    return float(np.random.default_rng([seed, scene_seed, oid, 505]).standard_normal())


def size_factor(size_px: np.ndarray | float, half: float, slope: float) -> np.ndarray:
    s = np.maximum(np.asarray(size_px, dtype=float), 1e-9)
    return 1.0 / (1.0 + (half / s) ** slope)


def visibility_factor(visible: np.ndarray | float, lo: float, full: float) -> np.ndarray:
    return np.clip((np.asarray(visible, dtype=float) - lo) / max(full - lo, 1e-9), 0.0, 1.0)


def _logit(p: float) -> float:
    p = min(max(p, 1e-6), 1 - 1e-6)
    return float(np.log(p / (1 - p)))


# ---- silhouettes ------------------------------------------------------------------------------
_UNIT = np.array([[x, y, z] for x in (-0.5, 0.5) for y in (-0.5, 0.5) for z in (-0.5, 0.5)])
_EDGES = [(i, i | b) for i in range(8) for b in (1, 2, 4) if not i & b]
NEAR = 0.05  # m: boxes are clipped to z >= NEAR before projection


def _hull(pts: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise in image coordinates, i.e. y down) of a few 2D points."""
    p = sorted(set(map(tuple, np.round(pts, 6))))
    if len(p) < 3:
        return np.array(p)

    def half(seq):
        out: list = []
        for q in seq:
            while len(out) >= 2 and ((out[-1][0] - out[-2][0]) * (q[1] - out[-2][1])
                                     - (out[-1][1] - out[-2][1]) * (q[0] - out[-2][0])) <= 0:
                out.pop()
            out.append(q)
        return out

    lower, upper = half(p), half(p[::-1])
    return np.array(lower[:-1] + upper[:-1])


def _box_camera_points(corners: np.ndarray) -> np.ndarray:
    """Camera-frame corners of a box clipped to z >= NEAR (corners in ``_UNIT`` order)."""
    z = corners[:, 2]
    if (z >= NEAR).all():
        return corners
    pts = [corners[z >= NEAR]]
    for i, j in _EDGES:
        if (z[i] < NEAR) != (z[j] < NEAR):
            s = (NEAR - z[i]) / (z[j] - z[i])
            pts.append((corners[i] + s * (corners[j] - corners[i]))[None])
    return np.concatenate(pts)


def silhouette(obj, t: float, cam_from_world: np.ndarray, intr, w: int, h: int,
               cells: int = 40) -> tuple[float, float, np.ndarray] | None:
    """Full projected area (px², unclipped), its part inside the image and its box (xyxy,
    unclipped) of a simulator object at time t: the union of its boxes' projections, rasterised
    on a grid of about ``cells`` x ``cells`` over its bounds. None when it is behind the camera."""
    pos = obj.position_at(t)
    R, tr = cam_from_world[:3, :3], cam_from_world[:3, 3]
    hulls = []
    for b in obj.boxes:
        v = b[:3] + _UNIT * b[3:] + pos
        v = obj.turn_vertices(v, t)
        pc = _box_camera_points(v @ R.T + tr)
        if not len(pc):
            continue
        uv = np.stack([intr.fx * pc[:, 0] / pc[:, 2] + intr.cx, intr.fy * pc[:, 1] / pc[:, 2] + intr.cy], 1)
        hulls.append(_hull(uv))
    hulls = [hh for hh in hulls if len(hh) >= 3]
    if not hulls:
        return None
    allp = np.concatenate(hulls)
    x0, y0 = allp.min(0)
    x1, y1 = allp.max(0)
    # Far outside the image nothing is seen; bound the raster so a box reaching behind the camera
    # (huge projection) keeps the grid fine where the image is.
    bx0, by0, bx1, by1 = max(x0, -2.0 * w), max(y0, -2.0 * h), min(x1, 3.0 * w), min(y1, 3.0 * h)
    if bx1 <= bx0 or by1 <= by0:
        return None
    step = max((bx1 - bx0) / cells, (by1 - by0) / cells, 0.5)
    gx = np.arange(bx0 + step / 2, bx1, step)
    gy = np.arange(by0 + step / 2, by1, step)
    X, Y = np.meshgrid(gx, gy)
    inside = np.zeros(X.shape, bool)
    for hh in hulls:
        m = np.ones(X.shape, bool)
        for k in range(len(hh)):
            a, c = hh[k], hh[(k + 1) % len(hh)]
            m &= (c[0] - a[0]) * (Y - a[1]) - (c[1] - a[1]) * (X - a[0]) >= 0
        inside |= m
    in_img = inside & (X >= 0) & (X < w) & (Y >= 0) & (Y < h)
    cell = step * step
    return float(inside.sum() * cell), float(in_img.sum() * cell), np.array([x0, y0, x1, y1])


class SimDetector(Detector):
    name = "sim"

    def __init__(self, cfg: SimDetectorConfig):
        self.cfg = cfg
        self._places: dict[tuple, list] = {}  # clutter places per (scene identity, seed)

    def detect(self, frame: Frame) -> list[Detection]:
        truth = need_truth(frame, self.name)
        if self.cfg.model == "independent":
            return self._independent(frame, truth)
        return self._calibrated(frame, truth)

    # ---- the old model ------------------------------------------------------------------------
    def _independent(self, frame: Frame, truth) -> list[Detection]:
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

    # ---- the calibrated model ------------------------------------------------------------------
    def _class_value(self, table: dict[str, float], cls: int, fallback: float) -> float:
        from ..classes import class_name

        name = class_name(cls)
        return float(table.get(name, table.get("default", fallback)))

    def detection_probability(self, truth, r: int, visible: float, size_px: float, inside: float = 1.0) -> float:
        """p of object row ``r`` with unoccluded fraction ``visible``, size ``size_px`` and fraction
        ``inside`` of its silhouette inside the image (module doc)."""
        cfg = self.cfg
        oid = int(truth.ids[r])
        base = self._class_value(cfg.class_rates, int(truth.class_ids[r]), 0.6)
        scene_seed = truth.scene.seed if truth.scene is not None else 0
        offset = cfg.object_spread * _object_normal(cfg.seed, scene_seed, oid)
        rate = 1.0 / (1.0 + np.exp(-(_logit(base) + offset)))
        return float(rate * size_factor(size_px, cfg.size_half, cfg.size_slope)
                     * visibility_factor(visible, cfg.visible_min, cfg.visible_full)
                     * min(max(inside, 0.0), 1.0) ** cfg.truncation_power)

    def _calibrated(self, frame: Frame, truth) -> list[Detection]:
        cfg = self.cfg
        h, w = frame.depth.shape
        intr = frame.intrinsics
        rng = np.random.default_rng([cfg.seed, frame.index, 111])
        cam_from_world = np.linalg.inv(truth.world_from_camera)
        out: list[Detection] = []
        boxes = truth.boxes
        scene = truth.scene
        # Object ids repeat between scenes: the scene's seed keeps their draws apart.
        scene_key = (scene.seed if scene is not None else 0) << 20
        for r in eligible(truth, cfg.min_area, cfg.max_range, h * w):
            oid = int(truth.ids[r])
            # Every number drawn for every eligible object, detected or not (stable streams).
            u_box, noise, conf_u, score_u = rng.random(), rng.normal(0.0, 1.0, 4), rng.random(), rng.beta(5, 2)
            sil = silhouette(scene.object(oid), truth.time, cam_from_world, intr, w, h) if scene is not None else None
            pix = float(truth.pixels[r])
            if sil is None:
                visible, size_px, inside, full = 1.0, np.sqrt(pix), 1.0, boxes[oid]
            else:
                area, in_img, full = sil
                visible = min(1.0, pix / max(in_img, 1.0))
                size_px, inside = np.sqrt(max(area, pix)), in_img / max(area, 1.0)
            p = self.detection_probability(truth, r, visible, size_px, inside)
            hold = self._class_value(cfg.hold_frames, int(truth.class_ids[r]), 4.0)
            if held_draw(cfg.seed, 1, oid + scene_key, frame.index, hold) >= p:
                continue
            vis_box = boxes[oid]
            box = vis_box + cfg.amodal * u_box * (np.clip(full, 0, [w, h, w, h]) - vis_box)
            bw, bh = box[2] - box[0], box[3] - box[1]
            box = box + noise * cfg.jitter * np.array([bw, bh, bw, bh])
            box = _valid_box(box, w, h)
            true_cls = int(truth.class_ids[r])
            cls = self._confuse(true_cls, conf_u)
            score = cfg.score_low + (1 - cfg.score_low) * float(score_u)
            partners = CONFUSABLE.get(true_cls, [])
            out.append(Detection(box, score, cls, self.name, False,
                                 class_scores(cls, true_cls, partners, score, rng.random(6), rng)))
        out.extend(self._clutter_boxes(frame, truth, cam_from_world, w, h))
        return out

    def _confuse(self, true_cls: int, u: float) -> int:
        from ..classes import class_name

        name = class_name(true_cls)
        acc = 0.0
        for pair, prob in self.cfg.confusions.items():
            a, b = pair.split("->")
            if a == name:
                acc += prob
                if u < acc:
                    return class_id(b)
        return true_cls

    def clutter_places(self, truth) -> list[tuple[int, np.ndarray, tuple[float, float]]]:
        """(class id, world point, (width, height) m) of this scene's clutter places, fixed per seed."""
        scene = truth.scene
        key = (id(scene), scene.seed if scene is not None else 0, self.cfg.seed)
        if key not in self._places:
            self._places = {key: _draw_places(scene, self.cfg)}
        return self._places[key]

    def _clutter_boxes(self, frame: Frame, truth, cam_from_world: np.ndarray, w: int, h: int) -> list[Detection]:
        cfg = self.cfg
        if truth.scene is None or cfg.false_on <= 0:
            return []
        intr = frame.intrinsics
        out = []
        R, tr = cam_from_world[:3, :3], cam_from_world[:3, 3]
        for k, (cls, p, (sw, sh)) in enumerate(self.clutter_places(truth)):
            pc = R @ p + tr
            z = pc[2]
            if not 0.3 < z < cfg.max_range:
                continue
            u, v = intr.fx * pc[0] / z + intr.cx, intr.fy * pc[1] / z + intr.cy
            if not (0 <= u < w and 0 <= v < h):
                continue
            d = frame.depth[int(v), int(u)]
            if 0 < d < z - 0.15:  # hidden behind something nearer
                continue
            key = k + (truth.scene.seed << 20)
            if held_draw(cfg.seed, 2, key, frame.index, cfg.false_hold) >= cfg.false_on:
                continue
            rng = np.random.default_rng([cfg.seed, frame.index, k, 212])
            hw, hh = 0.5 * sw * intr.fx / z, 0.5 * sh * intr.fy / z
            box = np.array([u - hw, v - hh, u + hw, v + hh]) + rng.normal(0, cfg.jitter, 4) * np.array([hw, hh, hw, hh]) * 2
            box = _valid_box(box, w, h)
            score = cfg.score_low + (1 - cfg.score_low) * float(rng.beta(2, 4))
            out.append(Detection(box, score, cls, self.name, False,
                                 class_scores(cls, cls, CONFUSABLE.get(cls, []), score, rng.random(6), rng)))
        return out


def _valid_box(box: np.ndarray, w: int, h: int) -> np.ndarray:
    out = np.clip(np.asarray(box, dtype=float), 0, [w, h, w, h])
    out[0], out[2] = min(out[0], out[2]), max(out[0], out[2])
    out[1], out[3] = min(out[1], out[3]), max(out[1], out[3])
    out[2] = max(out[2], min(out[0] + 2.0, w))
    out[3] = max(out[3], min(out[1] + 2.0, h))
    return out


def _draw_places(scene, cfg: SimDetectorConfig) -> list[tuple[int, np.ndarray, tuple[float, float]]]:
    """Clutter places: points on the inner faces of walls and on the vertical faces and tops of
    furniture (background boxes and objects), at heights a detector's false box can sit."""
    if scene is None:
        return []
    rng = np.random.default_rng([cfg.seed, scene.seed, 606])
    from ..classes import SUPPORT_CLASSES, class_name

    boxes = [b for b, kind in zip(scene.background, scene.background_kind) if kind == 0]
    # Tops of support furniture too (a "cup" on an empty table), but no other object's faces: a
    # place on an object would be that object's detection or confusion, not clutter.
    boxes += [b for o in scene.objects if class_name(o.class_id) in SUPPORT_CLASSES and not o.changes
              for b in o.world_boxes(0.0)[:1]]
    boxes = np.array(boxes, dtype=float).reshape(-1, 6)
    floor = scene.background[scene.background_kind == 1]
    centre = floor[0, :3] if len(floor) else np.zeros(3)
    places = []
    if not len(boxes):
        return places
    # Faces seen from the room: the vertical faces towards the room centre and the tops below 2 m.
    faces = []  # (box row, axis, sign, area)
    for i, b in enumerate(boxes):
        c, s = b[:3], b[3:]
        for axis in (0, 1):
            sign = 1.0 if centre[axis] > c[axis] else -1.0
            faces.append((i, axis, sign, s[1 - axis] * min(s[2], 2.0)))
        if c[2] + s[2] / 2 < 2.0:
            faces.append((i, 2, 1.0, s[0] * s[1]))
    area = np.array([f[3] for f in faces])
    prob = area / area.sum()
    from ..classes import class_id as cid

    for name, mean in sorted(cfg.false_places.items()):
        if name == "default":
            continue
        for _ in range(int(rng.poisson(mean))):
            i, axis, sign, _ = faces[int(rng.choice(len(faces), p=prob))]
            b = boxes[i]
            p = b[:3] + (rng.random(3) - 0.5) * b[3:]
            p[axis] = b[axis] + sign * (b[3 + axis] / 2 + 0.02)
            p[2] = np.clip(p[2], 0.1, 2.0)
            places.append((cid(name), p, CLUTTER_SIZE.get(name, DEFAULT_CLUTTER_SIZE)))
    return places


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


# The simulated detectors as they were before the calibrated models (what older figures measured):
# the old models with the old defaults of the fields the calibration changed.
OLD_MODELS = {"detectors.sim.model": "independent", "detectors.sim_motion.model": "turns",
              "detectors.sim.min_area": 0.0015, "detectors.sim_motion.turn_threshold": 0.6}


def with_old_models(config: PipelineConfig) -> PipelineConfig:
    """``config`` with the old independent-miss ``sim`` and turns-only ``sim-motion``."""
    for path, value in OLD_MODELS.items():
        config = config.with_value(path, value)
    return config


def create(config: PipelineConfig) -> Detector:
    return SimDetector(config.detectors.sim)
