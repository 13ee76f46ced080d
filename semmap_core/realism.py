"""How a detector behaves against truth, measured the same way on real and simulated recordings.

Pure functions: per frame, truth objects (world centres, sizes, classes), the raw boxes of each
detector, the depth image, the pose and the intrinsics go in (``observe_frame``); a stats dict
comes out (``summarize``). The simulator is fitted against these figures (issue 30), so the
definitions below are the contract; both sides use exactly them.

Definitions (camera frame OpenCV, poses ``world_from_camera``):

- **projected box** of a truth object: the image box of the 8 corners of its world box (centre ±
  size / 2); its **pixel size** is the area of that box clipped to the image (px²), its
  **truncation** 1 - clipped area / full area.
- **visible**: its centre is in front of the camera (z > ``min_z``), projects into the image, lies
  within ``max_range`` of the camera (the segmentation's range), and is not occluded by the depth:
  the median valid depth in a (2·``window``+1)² window around the projected centre is not nearer
  than the centre's depth by more than ``occlusion_margin`` + half the object's smallest size (the
  surface that shows the object lies up to that far in front of its centre). No valid depth there:
  not occluded (the depth cannot tell).
- a box **gates** an object (the box is "on" it) when the object is in front of the camera, the
  box's side (√area) is within a factor ``size_ratio`` of the projected box's (clipped), and either
  the projected centre lies inside the box grown by ``box_margin`` of its size on each side, or the
  box's IoU with the clipped projected box is at least ``min_iou`` (an object truncated by the
  border, whose centre is outside the image), or at least ``min_inside`` of the box lies inside the
  projected box (a box on the visible part of a partly hidden object); for an object whose centre
  projects outside the image (not visible, but maybe boxed on its sliver at the border), a box
  within 2 px of its projected box. Cost of a pair: the distance of the projected centre
  from the box centre over the box's half diagonal.
- **detection**: the boxes of an object's own class are assigned to the objects they gate, one to
  one, cheapest pairs first. A visible object with a box is a hit, without one a miss.
- **false box**: a box of an evaluated class that gates no truth object of its class (a second
  box on an already assigned object is a duplicate, not false). A false box that gates an object of
  another class is also a **confusion** ``"true->pred"`` (the object of those it gates whose
  projected box has the highest IoU with the box); so is a box of a class not evaluated (a
  "bench" on a chair) that gates an object. ``false_boxes_not_confusion_per_frame`` leaves the
  confusions out. Boxes of a class not evaluated that gate no object are **other-class boxes**
  (on things the truth does not list, a sink or a book, or on nothing): per frame and persistence,
  chained as false boxes are.
- **persistence** of false boxes: each false box is placed in the world at the median valid depth
  of the central half of the box, along the ray through the box centre; boxes of one class closer
  than ``chain_distance`` in frames at most ``chain_gap`` + 1 apart form a chain; its persistence
  is its span in frames (last - first + 1). Boxes without valid depth are left out.
- **runs**: per object, maximal runs of consecutive visible frames (by frame index: a frame where
  it is not visible, or a frame not observed, ends the run) with (hit run) or without (miss run) a
  detection of it.
- **motion false alarms**: motion-detector boxes that gate no moving truth object (class not
  checked; in a static scene every motion box); per frame, fraction of frames with any, and the
  median depth of the boxes (median valid depth in the box).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

from .frame import Intrinsics

PIXEL_BINS = (0.0, 1_000.0, 3_000.0, 10_000.0, 30_000.0, 100_000.0, float("inf"))  # projected area, px²
TRUNCATION_BINS = (0.0, 0.01, 0.25, 0.5, 1.0001)  # fraction of the projected box outside the image


@dataclass(frozen=True)
class RealismConfig:
    max_range: float = 5.0  # m, the segmentation's max_range
    occlusion_margin: float = 0.3  # m
    window: int = 5  # px, half side of the depth window at the projected centre
    min_z: float = 0.1  # m
    box_margin: float = 0.1  # fraction of the box's width/height added on each side for the centre test
    min_iou: float = 0.3
    min_inside: float = 0.6  # fraction of the box inside the projected box (a box on a visible part)
    size_ratio: float = 3.0  # box side vs projected side, either way
    chain_distance: float = 0.3  # m
    chain_gap: int = 2  # frames without the false box that still continue its chain


@dataclass(frozen=True)
class TruthFrame:
    """The truth objects of one frame: world centres and sizes (full extents), class names."""

    ids: Sequence
    class_names: Sequence[str]
    centers: np.ndarray  # (N, 3) world
    sizes: np.ndarray  # (N, 3) world, full extents
    moving: np.ndarray | None = None  # (N,) bool; None = nothing moves

    def __post_init__(self) -> None:
        n = len(self.ids)
        object.__setattr__(self, "centers", np.asarray(self.centers, dtype=float).reshape(n, 3))
        object.__setattr__(self, "sizes", np.asarray(self.sizes, dtype=float).reshape(n, 3))
        mv = np.zeros(n, bool) if self.moving is None else np.asarray(self.moving, dtype=bool).reshape(n)
        object.__setattr__(self, "moving", mv)
        if len(self.class_names) != n:
            raise ValueError(f"{n} ids but {len(self.class_names)} class names")


@dataclass
class ObjectViews:
    """Per truth object in one frame (arrays indexed like ``TruthFrame.ids``)."""

    uv: np.ndarray  # (N, 2) projected centre
    z: np.ndarray  # (N,) camera-frame depth of the centre
    in_front: np.ndarray
    in_image: np.ndarray
    in_range: np.ndarray
    occluded: np.ndarray
    visible: np.ndarray
    boxes: np.ndarray  # (N, 4) projected box clipped to the image
    pixels: np.ndarray  # (N,) clipped projected area, px²
    truncation: np.ndarray  # (N,)


@dataclass
class FrameObservation:
    """What ``summarize`` needs from one frame (small: no images)."""

    index: int
    ids: list
    class_names: list[str]
    visible: np.ndarray
    pixels: np.ndarray
    truncation: np.ndarray
    # per source: per object of the frame, detected by a box of its class
    detected: dict[str, np.ndarray] = field(default_factory=dict)
    # per source: (class, world position or None) of each false box
    false_boxes: dict[str, list[tuple[str, np.ndarray | None]]] = field(default_factory=dict)
    confusions: dict[str, list[str]] = field(default_factory=dict)  # per source: "true->pred"
    # per source: (class, world position or None) of each box of a class not evaluated on no object
    other_boxes: dict[str, list[tuple[str, np.ndarray | None]]] = field(default_factory=dict)
    # per motion source: depth (m, nan = none) of each false alarm
    motion_alarms: dict[str, list[float]] = field(default_factory=dict)
    # per source: class -> how many of its false boxes are confusions
    n_false_confusion: dict[str, dict[str, int]] = field(default_factory=dict)


def _median_depth(depth: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> float:
    sub = depth[max(y0, 0):max(y1, 0), max(x0, 0):max(x1, 0)]
    v = sub[sub > 0]
    return float(np.median(v)) if v.size else float("nan")


def object_views(truth: TruthFrame, depth: np.ndarray, world_from_camera: np.ndarray, intr: Intrinsics,
                 cfg: RealismConfig = RealismConfig()) -> ObjectViews:
    """Projection, pixel size, truncation and visibility (module docstring) of every truth object."""
    n = len(truth.ids)
    cam_from_world = np.linalg.inv(np.asarray(world_from_camera, dtype=float))
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    pc = truth.centers @ R.T + t
    z = pc[:, 2]
    in_front = z > cfg.min_z
    zs = np.where(in_front, z, np.inf)
    uv = np.stack([intr.fx * pc[:, 0] / zs + intr.cx, intr.fy * pc[:, 1] / zs + intr.cy], axis=1)
    w, h = intr.width, intr.height
    in_image = in_front & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h)
    in_range = np.linalg.norm(pc, axis=1) <= cfg.max_range
    # Projected box of the 8 corners; corners behind the camera are pulled to min_z (an
    # approximation only for objects the camera stands inside of).
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
    corners = truth.centers[:, None, :] + signs[None] * truth.sizes[:, None, :] / 2  # (N, 8, 3)
    cc = corners @ R.T + t
    cz = np.maximum(cc[..., 2], cfg.min_z)
    cu, cv = intr.fx * cc[..., 0] / cz + intr.cx, intr.fy * cc[..., 1] / cz + intr.cy
    full = np.stack([cu.min(1), cv.min(1), cu.max(1), cv.max(1)], axis=1) if n else np.zeros((0, 4))
    clipped = np.stack([np.clip(full[:, 0], 0, w), np.clip(full[:, 1], 0, h),
                        np.clip(full[:, 2], 0, w), np.clip(full[:, 3], 0, h)], axis=1) if n else full
    area_full = (full[:, 2] - full[:, 0]) * (full[:, 3] - full[:, 1])
    area = (clipped[:, 2] - clipped[:, 0]) * (clipped[:, 3] - clipped[:, 1])
    area = np.where(in_front, area, 0.0)
    trunc = np.where(in_front & (area_full > 0), 1.0 - area / np.maximum(area_full, 1e-9), 1.0)
    occluded = np.zeros(n, bool)
    for k in np.flatnonzero(in_image):
        u, v = int(uv[k, 0]), int(uv[k, 1])
        d = _median_depth(depth, u - cfg.window, v - cfg.window, u + cfg.window + 1, v + cfg.window + 1)
        if np.isfinite(d):
            occluded[k] = d < z[k] - (cfg.occlusion_margin + 0.5 * float(np.min(truth.sizes[k])))
    visible = in_image & in_range & ~occluded
    return ObjectViews(uv, z, in_front, in_image, in_range, occluded, visible, clipped, area, trunc)


def gate_costs(box: np.ndarray, views: ObjectViews, cfg: RealismConfig = RealismConfig(), with_iou: bool = False):
    """Cost of the box on each object (module docstring: "gates"); inf where it does not gate.
    ``with_iou``: also the IoU of the box with each clipped projected box."""
    x0, y0, x1, y1 = (float(c) for c in box[:4])
    bw, bh = max(x1 - x0, 1e-6), max(y1 - y0, 1e-6)
    u, v = views.uv[:, 0], views.uv[:, 1]
    inside = ((u >= x0 - cfg.box_margin * bw) & (u <= x1 + cfg.box_margin * bw)
              & (v >= y0 - cfg.box_margin * bh) & (v <= y1 + cfg.box_margin * bh))
    pb = views.boxes
    iw = np.clip(np.minimum(x1, pb[:, 2]) - np.maximum(x0, pb[:, 0]), 0, None)
    ih = np.clip(np.minimum(y1, pb[:, 3]) - np.maximum(y0, pb[:, 1]), 0, None)
    inter = iw * ih
    iou = inter / np.maximum(bw * bh + views.pixels - inter, 1e-9)
    side_ratio = np.sqrt(bw * bh) / np.sqrt(np.maximum(views.pixels, 1e-9))
    ok = views.in_front & (inside | (iou >= cfg.min_iou) | (inter >= cfg.min_inside * bw * bh)) \
        & (side_ratio <= cfg.size_ratio) & (side_ratio >= 1.0 / cfg.size_ratio)
    cost = np.hypot(u - (x0 + x1) / 2, v - (y0 + y1) / 2) / (0.5 * np.hypot(bw, bh))
    cost = np.where(ok, np.nan_to_num(cost, nan=1e6, posinf=1e6), np.inf)
    # An object whose centre is outside the image: its projected box is too rough near the border
    # to judge a box on its sliver, so any overlap will do (at a cost above any in-image match).
    touch = ((np.minimum(x1, pb[:, 2] + 2) > np.maximum(x0, pb[:, 0] - 2))
             & (np.minimum(y1, pb[:, 3] + 2) > np.maximum(y0, pb[:, 1] - 2)))  # within 2 px
    border = views.in_front & ~views.in_image & touch & ~ok
    cost = np.where(border, 1e3, cost)
    return (cost, iou) if with_iou else cost


def _box_world(box: np.ndarray, depth: np.ndarray, pose: np.ndarray, intr: Intrinsics) -> np.ndarray | None:
    """World point at the median valid depth of the box's central half, on the box centre's ray."""
    x0, y0, x1, y1 = (float(c) for c in box[:4])
    cx, cy, qw, qh = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 4, (y1 - y0) / 4
    d = _median_depth(depth, int(np.floor(cx - qw)), int(np.floor(cy - qh)), int(np.ceil(cx + qw)),
                      int(np.ceil(cy + qh)))
    if not np.isfinite(d):
        return None
    p = np.array([(cx - intr.cx) / intr.fx * d, (cy - intr.cy) / intr.fy * d, d])
    return pose[:3, :3] @ p + pose[:3, 3]


def observe_frame(index: int, truth: TruthFrame, boxes_by_source: dict[str, Sequence[tuple[np.ndarray, str]]],
                  depth: np.ndarray, world_from_camera: np.ndarray, intr: Intrinsics,
                  evaluated: Sequence[str], motion_sources: Sequence[str] = (),
                  cfg: RealismConfig = RealismConfig()) -> FrameObservation:
    """One frame's hits, false boxes, confusions and motion false alarms per source.

    ``boxes_by_source``: per detector, its raw boxes as (xyxy, class name). Sources named in
    ``motion_sources`` are scored as motion detectors (false alarms only, class not checked).
    """
    views = object_views(truth, depth, world_from_camera, intr, cfg)
    names = list(truth.class_names)
    n = len(names)
    obs = FrameObservation(index, list(truth.ids), names, views.visible, views.pixels, views.truncation)
    evaluated = set(evaluated)
    for src, boxes in boxes_by_source.items():
        gated = [gate_costs(np.asarray(b, float), views, cfg, with_iou=True) for b, _ in boxes]
        costs = np.array([g[0] for g in gated]).reshape(len(boxes), n)
        ious = np.array([g[1] for g in gated]).reshape(len(boxes), n)
        if src in motion_sources:
            alarms = [_median_depth(depth, *(int(c) for c in np.round(np.asarray(b, float)[:4])))
                      for k, (b, _) in enumerate(boxes) if not np.isfinite(costs[k][truth.moving]).any()]
            obs.motion_alarms[src] = alarms
            continue
        own = np.array([[names[j] == c for j in range(n)] for _, c in boxes], dtype=bool).reshape(len(boxes), n)
        own_cost = np.where(own, costs, np.inf)
        detected = np.zeros(n, bool)
        taken_box = np.zeros(len(boxes), bool)
        pairs = sorted((own_cost[i, j], i, j) for i, j in zip(*np.nonzero(np.isfinite(own_cost))))
        for _, i, j in pairs:  # one to one, cheapest first
            if not taken_box[i] and not detected[j]:
                taken_box[i], detected[j] = True, True
        obs.detected[src] = detected
        false, conf, n_conf, other_boxes = [], [], {}, []
        for i, (b, c) in enumerate(boxes):
            if np.isfinite(own_cost[i]).any():
                continue  # assigned, or a duplicate on an assigned object
            # The confused object: of the gated ones, the one whose projected box the box fits best
            # (the nearest centre would pick a small object in front of the one boxed).
            other = np.where(~own[i] & np.isfinite(costs[i]), ious[i], -1.0)
            j = int(np.argmax(other)) if n else -1
            is_conf = n > 0 and other[j] >= 0 and names[j] in evaluated
            if is_conf:
                conf.append(f"{names[j]}->{c}")
            if c in evaluated:
                false.append((c, _box_world(np.asarray(b, float), depth, world_from_camera, intr)))
                if is_conf:
                    n_conf[c] = n_conf.get(c, 0) + 1
            elif not is_conf:
                other_boxes.append((c, _box_world(np.asarray(b, float), depth, world_from_camera, intr)))
        obs.false_boxes[src] = false
        obs.confusions[src] = conf
        obs.n_false_confusion[src] = n_conf
        obs.other_boxes[src] = other_boxes
    return obs


def visible_parts(offsets: dict, lo: float = 10.0, hi: float = 90.0, min_points: int = 20) -> dict:
    """Per object, (centre, span) of its visible part from points seen over many frames: per axis the
    middle and the width of the ``lo``-``hi`` percentile range, as the real truth files are made
    ("centre of the 10-90 % span of the depth points"). ``offsets``: id -> list of (N, 3) arrays
    (points relative to the object's own centre, so an object that moves keeps its part)."""
    out = {}
    for oid, chunks in offsets.items():
        pts = np.concatenate([np.asarray(c, float).reshape(-1, 3) for c in chunks]) if chunks else np.zeros((0, 3))
        if len(pts) < min_points:
            continue
        a, b = np.percentile(pts, lo, axis=0), np.percentile(pts, hi, axis=0)
        out[oid] = ((a + b) / 2, b - a)
    return out


# ---- summaries ------------------------------------------------------------------------------

def runs(flags: Sequence[bool], frames: Sequence[int], visible: Sequence[bool]) -> tuple[list[int], list[int]]:
    """(hit runs, miss runs) of one object: lengths of maximal runs of equal ``flags`` over
    consecutive frame indices where it is visible."""
    hits, misses = [], []
    cur, length, last = None, 0, None
    for f, vis, d in zip(frames, visible, flags):
        if not vis or (last is not None and f != last + 1) or (cur is not None and bool(d) != cur):
            if cur is not None and length:
                (hits if cur else misses).append(length)
            cur, length = None, 0
        if vis:
            cur, length = bool(d), length + 1
        last = f
    if cur is not None and length:
        (hits if cur else misses).append(length)
    return hits, misses


def _dist(values: Sequence[float]) -> dict:
    a = np.asarray(values, dtype=float)
    if not a.size:
        return {"n": 0, "mean": None, "median": None, "p90": None, "max": None}
    return {"n": int(a.size), "mean": float(a.mean()), "median": float(np.median(a)),
            "p90": float(np.percentile(a, 90)), "max": float(a.max())}


def _rate_bins(values: np.ndarray, hit: np.ndarray, edges: Sequence[float]) -> list[list]:
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (values >= lo) & (values < hi)
        k = int(m.sum())
        out.append([float(lo), float(hi), float(hit[m].mean()) if k else None, k])
    return out


def chain_spans(points: Sequence[tuple[int, str, np.ndarray]], distance: float, gap: int) -> list[int]:
    """Spans in frames of chains of (frame, class, world point): a point continues the chain of its
    class whose last point is nearest within ``distance`` and at most ``gap`` + 1 frames back
    (one point per chain per frame)."""
    chains: list[list] = []  # [class, first frame, last frame, last point]
    for f, c, p in sorted(points, key=lambda x: x[0]):
        best, best_d = None, distance
        for ch in chains:
            if ch[0] == c and 0 < f - ch[2] <= gap + 1:
                d = float(np.linalg.norm(ch[3] - p))
                if d < best_d:
                    best, best_d = ch, d
        if best is None:
            chains.append([c, f, f, p])
        else:
            best[2], best[3] = f, p
    return [ch[2] - ch[1] + 1 for ch in chains]


def summarize(observations: Sequence[FrameObservation], source: str, classes: Sequence[str],
              motion_source: str | None = None, cfg: RealismConfig = RealismConfig()) -> dict:
    """The stats dict of one CNN-like ``source`` (and optionally a motion source) over the frames."""
    frames = len(observations)
    per_obj: dict = {}  # id -> (class, [frame], [visible], [detected], [pixels], [truncation])
    false_by_class = {c: 0 for c in classes}
    points, confusions, n_conf = [], {}, {}
    other_by_class, other_points = {}, []
    for o in observations:
        det = o.detected.get(source)
        for j, oid in enumerate(o.ids):
            rec = per_obj.setdefault(oid, (o.class_names[j], [], [], [], [], []))
            rec[1].append(o.index)
            rec[2].append(bool(o.visible[j]))
            rec[3].append(bool(det[j]) if det is not None else False)
            rec[4].append(float(o.pixels[j]))
            rec[5].append(float(o.truncation[j]))
        for c, p in o.false_boxes.get(source, []):
            false_by_class[c] = false_by_class.get(c, 0) + 1
            if p is not None:
                points.append((o.index, c, p))
        for c, p in o.other_boxes.get(source, []):
            other_by_class[c] = other_by_class.get(c, 0) + 1
            if p is not None:
                other_points.append((o.index, c, p))
        for pair in o.confusions.get(source, []):
            confusions[pair] = confusions.get(pair, 0) + 1
        for c, k in o.n_false_confusion.get(source, {}).items():
            n_conf[c] = n_conf.get(c, 0) + k
    per_class = {}
    for c in classes:
        recs = [r for r in per_obj.values() if r[0] == c]
        hit_runs, miss_runs, vis_hit, vis_px, vis_tr = [], [], [], [], []
        for _, fr, vis, det, px, tr in recs:
            h, m = runs(det, fr, vis)
            hit_runs += h
            miss_runs += m
            v = np.asarray(vis)
            vis_hit += list(np.asarray(det)[v])
            vis_px += list(np.asarray(px)[v])
            vis_tr += list(np.asarray(tr)[v])
        hit = np.asarray(vis_hit, dtype=float)
        md, hd = _dist(miss_runs), _dist(hit_runs)
        per_class[c] = {
            "objects": len(recs), "visible_frames": int(hit.size),
            "detection_rate": float(hit.mean()) if hit.size else None,
            "miss_run_mean": md["mean"], "miss_run_median": md["median"], "miss_run_p90": md["p90"],
            "miss_run_max": md["max"], "miss_runs": md["n"],
            "hit_run_mean": hd["mean"], "hit_run_median": hd["median"], "hit_run_max": hd["max"],
            "rate_by_pixels": _rate_bins(np.asarray(vis_px), hit, PIXEL_BINS),
            "rate_by_truncation": _rate_bins(np.asarray(vis_tr), hit, TRUNCATION_BINS),
        }
    per_object = {}
    for oid, (c, fr, vis, det, _, _) in per_obj.items():
        v = np.asarray(vis, bool)
        if c in classes and v.any():
            h, m = runs(det, fr, vis)
            per_object[str(oid)] = {"class": c, "visible_frames": int(v.sum()),
                                    "detection_rate": float(np.asarray(det)[v].mean()),
                                    "miss_run_max": max(m, default=0), "hit_run_max": max(h, default=0)}
    spans = chain_spans(points, cfg.chain_distance, cfg.chain_gap)
    sd = _dist(spans)
    od = _dist(chain_spans(other_points, cfg.chain_distance, cfg.chain_gap))
    out = {
        "source": source, "frames": frames, "per_class": per_class, "per_object": per_object,
        "false_boxes_per_frame": {c: (false_by_class[c] / frames if frames else None) for c in false_by_class},
        "false_boxes_not_confusion_by_class": {c: ((false_by_class[c] - n_conf.get(c, 0)) / frames if frames else None)
                                               for c in false_by_class},
        "false_boxes_not_confusion_per_frame": ((sum(false_by_class.values()) - sum(n_conf.values())) / frames
                                                if frames else None),
        "false_box_persistence_frames": {"mean": sd["mean"], "median": sd["median"], "p90": sd["p90"],
                                         "max": sd["max"], "chains": sd["n"]},
        "confusions": dict(sorted(confusions.items(), key=lambda kv: -kv[1])),
        "other_class_boxes_per_frame": {c: k / frames for c, k in sorted(other_by_class.items(), key=lambda kv: -kv[1])}
        if frames else {},
        "other_class_box_persistence_frames": {"mean": od["mean"], "median": od["median"], "p90": od["p90"],
                                               "max": od["max"], "chains": od["n"]},
    }
    if motion_source is not None:
        per_frame = [o.motion_alarms.get(motion_source, []) for o in observations]
        counts = np.array([len(a) for a in per_frame], dtype=float)
        depths = np.array([d for a in per_frame for d in a], dtype=float)
        depths = depths[np.isfinite(depths)]
        out["motion_false_alarms"] = {
            "source": motion_source,
            "per_frame": float(counts.mean()) if frames else None,
            "frames_with_any": float((counts > 0).mean()) if frames else None,
            "median_depth_m": float(np.median(depths)) if depths.size else None,
            "depth_p10_m": float(np.percentile(depths, 10)) if depths.size else None,
            "depth_p90_m": float(np.percentile(depths, 90)) if depths.size else None,
        }
    return out
