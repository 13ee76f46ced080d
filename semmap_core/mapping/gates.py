"""The map's rules beyond the paper, one named gate each, thresholds from the config.

- ``visible_fraction_and_area``: an object mostly outside the image, or too small there, is not
  expected (no detector reports it).
- ``unsegmented_seen``: an expected object inside the box of a compatible detection that
  segmentation dropped is not missed (the detector saw it).
- ``depth_evidence`` / ``detected_enough``: the depth at a static object's stored points says its
  place is empty (a stronger miss) or its surface is there (the detector failed: no miss).
- ``track_class_ok``: association by tracking id needs compatible classes too (SORT's ids jump
  between overlapping boxes of different objects).
- ``apart``: with ``overlap_margin`` >= 0 a static detection associates by class only with an
  object its box overlaps.
- ``explained_by_map``: a poorly fitting segment inside a confirmed object of another class that
  saw its voxels is that object seen through another box: it starts no object.
- ``behind_occluder``: a detection of a confirmed object hidden behind something nearer, whose
  segment is the occluder, starts no object.
- ``back_in_place``: a static object seen moving for a while keeps its voxel evidence when it is
  seen static where it stood.
"""
from __future__ import annotations

import numpy as np

from ..config import PipelineConfig
from ..frame import Detection
from ..geometry import invert_pose, iou_pair, transform_points
from ..kernels import common as kc
from ..kernels import mapping as mk
from .compat import Compat
from .projection import CORNERS, depth_at, near_side, projected_boxes
from .store import Det, FrameView, MapObject, MapStore, centres_sizes


def visible_fraction_and_area(cfg: PipelineConfig, fv: FrameView, P: np.ndarray,
                              S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per object (centres P, sizes S): at least ``min_visible_fraction`` of its projected box lies
    in the image; and that part covers at least ``min_expected_area`` of the image."""
    a, intr = cfg.association, fv.intr
    w, h = intr.width, intr.height
    x0, y0, x1, y1 = projected_boxes(P, S, fv.R, fv.cam, intr).T
    area = np.maximum(x1 - x0, 1e-9) * np.maximum(y1 - y0, 1e-9)
    inside = ((np.minimum(np.maximum(x1, 0), w) - np.minimum(np.maximum(x0, 0), w))  # np.clip, ~3x faster
              * (np.minimum(np.maximum(y1, 0), h) - np.minimum(np.maximum(y0, 0), h)))
    return inside / area >= a.min_visible_fraction, inside >= a.min_expected_area * w * h


def unsegmented_seen(store: MapStore, cfg: PipelineConfig, compat: Compat, seen: dict, ids: list[int],
                     dets: list[Detection]) -> set[int]:
    """The expected objects among ``ids`` whose projected centre lies in the box of a compatible
    unsegmented detection and whose seen depth is not behind the object's centre by more than
    ``unsegmented_depth_margin`` (an empty place shows what stands behind it: still a miss)."""
    out: set[int] = set()
    if not cfg.association.unsegmented_seen or not len(dets):
        return out
    margin = cfg.association.unsegmented_depth_margin
    for oid in ids:
        u, v, z, depth = seen[oid]
        if depth > z + margin:
            continue
        o = store.objects[oid]
        if any(d.box[0] <= u <= d.box[2] and d.box[1] <= v <= d.box[3] and compat.ok(o, d) for d in dets):
            out.add(oid)
    return out


def depth_evidence(o: MapObject, cfg: PipelineConfig, fv: FrameView,
                   floor_w: tuple[np.ndarray, float] | None) -> str | None:
    """What the depth image says of a static object's place: "empty" when at least
    ``empty_fraction`` of its stored points off the floor (``empty_floor``) in view, with valid
    depth and not hidden by something in front of the whole object (at least ``empty_min_points``),
    see depth more than ``empty_margin`` behind them; "present" when at least
    ``presence_fraction`` of those seeing their own surface or the space behind them see their
    surface; else None."""
    pc_ = cfg.persistence
    if not len(o.points):
        return None
    intr = fv.intr
    pw = np.asarray(o.points, dtype=np.float64)
    if floor_w is not None:
        n_w, c_w = floor_w
        pw = pw[c_w - pw @ n_w > pc_.empty_floor]  # where a removed chair stood the floor still shows
    cam_from_world = invert_pose(fv.T)
    pc = transform_points(cam_from_world, pw)
    # Points hidden by something nearer than the whole object's box say nothing either way.
    corners = transform_points(cam_from_world, o.position + o.size * CORNERS)
    n, behind, in_place = mk.seen_behind(pc, fv.depth, float(intr.fx), float(intr.fy), float(intr.cx),
                                         float(intr.cy), int(intr.width), int(intr.height),
                                         float(corners[:, 2].min()), float(pc_.empty_margin))
    if n < pc_.empty_min_points:
        return None
    if behind >= pc_.empty_fraction * n:
        return "empty"
    frac = pc_.presence_fraction
    if frac > 0 and in_place >= pc_.empty_min_points and in_place >= frac * (in_place + behind):
        return "present"
    return None


def detected_enough(store: MapStore, cfg: PipelineConfig, o: MapObject) -> bool:
    """Presence evidence is for a real object the detector misses: confirmed, detected in at least
    ``presence_min_rate`` of its expected views (a false detection's rate falls)."""
    rate = o.updates / max(o.updates + o.missed_views, 1)
    return store.confirmed(o, cfg) and rate >= cfg.persistence.presence_min_rate


def track_class_ok(cfg: PipelineConfig, compat: Compat, o: MapObject, det: Detection) -> bool:
    """Association by tracking id: with ``track_class_check`` the classes must fit too."""
    return not cfg.association.track_class_check or compat.ok(o, det)


def apart(cfg: PipelineConfig, objs: list[MapObject], P: np.ndarray, S: np.ndarray, d: Det) -> np.ndarray:
    """Per candidate object: a static detection's box neither overlaps it nor comes within
    ``overlap_margin`` (all False when the margin is off, < 0, or the detection is dynamic)."""
    m = cfg.association.overlap_margin
    if m < 0 or d.detection.dynamic:
        return np.zeros(len(objs), bool)
    static = ~objs[0]._cols.dyn[[o._slot for o in objs]]
    return static & np.any(np.abs(P - d.position) > (S + d.size) / 2 + m, axis=1)


def explained_by_map(store: MapStore, cfg: PipelineConfig, compat: Compat, d: Det) -> MapObject | None:
    """A static detection left unassociated whose segment fills its box less than ``explained_fit``
    and lies inside a confirmed static object of another class (a share ``explained_by_map`` of its
    points in that box, ``explained_seen`` of its voxels seen by that object): that object, seen
    through another detector's box."""
    a = cfg.association
    if a.explained_by_map <= 0 or d.detection.dynamic or not len(d.points) or d.fit >= a.explained_fit:
        return None
    leaf = float(cfg.segmentation.voxel_size)
    pts, half, keys = np.asarray(d.points, dtype=np.float64), leaf / 2, None
    md = a.max_distance
    for j in store.grid.query_box(d.position - md, d.position + md):
        o = store.objects.get(j)
        if (o is None or o.dynamic or not store.confirmed(o, cfg) or not len(o.evidence)
                or compat.ok(o, d.detection)):
            continue
        inside = np.all(np.abs(pts - o.position) <= o.size / 2 + half, axis=1)
        if inside.mean() < a.explained_by_map:
            continue
        if keys is None:  # only for a detection inside some object's box
            keys = kc.unique_voxel_keys(np.ascontiguousarray(d.points), leaf)
        if o.evidence.seen_fraction(keys) >= a.explained_seen:
            return o
    return None


def behind_occluder(store: MapStore, cfg: PipelineConfig, compat: Compat, d: Det, fv: FrameView) -> bool:
    """A detection left unassociated is of a confirmed compatible static object hidden behind
    something nearer: its centre projects into the box, the depth there and the segment are nearer
    than its near side by ``occlusion_margin``, and its projected box matches the box (2D IoU >=
    ``hidden_iou``). Objects up to ``hidden_range`` x the expectation range count."""
    a = cfg.association
    if not a.behind_occluder or not store.objects:
        return False
    box = np.asarray(d.detection.box, dtype=float)
    if not np.isfinite(box).all():
        return False
    intr, R, cam = fv.intr, fv.R, fv.cam
    us, vs = box[[0, 2, 0, 2]], box[[1, 1, 3, 3]]  # the grid cells around the box's viewing frustum
    rays = np.stack([(us - intr.cx) / intr.fx, (vs - intr.cy) / intr.fy, np.ones(4)], axis=1)
    far = a.hidden_range * a.expectation_range
    pts = np.vstack([cam, (rays / np.linalg.norm(rays, axis=1, keepdims=True) * far) @ R.T + cam])
    objs = [o for o in store.near(pts.min(axis=0), pts.max(axis=0))
            if not o.dynamic and store.confirmed(o, cfg) and compat.ok(o, d.detection)]
    if not objs:
        return False
    P, S = centres_sizes(objs)
    pc = (P - cam) @ R
    dist = np.linalg.norm(pc, axis=1)
    zc = np.maximum(pc[:, 2], 1e-6)
    u, v = pc[:, 0] / zc * intr.fx + intr.cx, pc[:, 1] / zc * intr.fy + intr.cy
    k = np.flatnonzero((pc[:, 2] > 1e-6) & (dist <= far) & (u >= box[0]) & (u <= box[2])
                       & (v >= box[1]) & (v <= box[3]))
    if not len(k):
        return False
    near = near_side(pc[k], dist[k], S[k], R)
    med, has = depth_at(fv.depth, u[k], v[k], a.depth_window)
    hidden = has & (med < near - a.occlusion_margin) & (d.depth < near - a.occlusion_margin)
    if not hidden.any():
        return False
    boxes = projected_boxes(P[k[hidden]], S[k[hidden]], R, cam, intr)
    return any(iou_pair(b, box) >= a.hidden_iou for b in boxes)


def back_in_place(o: MapObject, d: Det, cfg: PipelineConfig) -> bool:
    """A dynamic object seen static again stands where its evidence (kept from before it was seen
    moving) is: at least ``back_in_place`` of the detection's voxels were seen by it."""
    if not len(o.evidence) or not len(d.points):
        return False
    keys = kc.unique_voxel_keys(np.ascontiguousarray(d.points), float(cfg.segmentation.voxel_size))
    return o.evidence.seen_fraction(keys) >= cfg.association.back_in_place
