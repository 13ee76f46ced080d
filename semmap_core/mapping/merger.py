"""Nakajima & Saito's over-segmentation merge (III-E, eqs. 5-8) on map objects: ``step`` returns
the pairs to merge, the map folds them (``duplicates.merge_objects``)."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..classes import NUM_CLASSES, SUPPORT_CLASSES, class_id
from ..frame import Detection, Frame
from ..geometry import intersection_xyxy, iou_aabb, overlap_aabb
from ..kernels import common as kc
from ..semantics import detection_distribution, is_motion_only, top_score
from . import labels as label_image


# Visible area (image pixels) an object needs to be judged "inside a box": a sliver says nothing.
MIN_AREA_PX = 200
# Pair counts of an object not passed to ``step`` for this many calls are forgotten (30 s at 30 Hz).
FORGET_STEPS = 900
# An object is rendered for a box only when this share of its projected bounds overlaps the box
# (low: the bounds of an object partly hidden are larger than its visible part).
CANDIDATE_OVERLAP = 0.25


def _unit_rows(m: np.ndarray) -> np.ndarray:
    """The rows of ``m`` scaled to unit length (zero rows stay zero): cosine similarities of
    class distributions are then one matrix product."""
    return m / np.maximum(np.linalg.norm(m, axis=1, keepdims=True), 1e-300)


def _class_of(o: Any) -> int:
    """An object's class id: its ``class_id``, else the arg-max of its ``class_probs`` (-1: none)."""
    cid = getattr(o, "class_id", None)
    if cid is not None:
        return int(cid)
    p = getattr(o, "class_probs", None)
    return int(np.argmax(p)) if p is not None else -1


class OverSegmentationMerger:
    """Counts, over frames, how often two map objects both lie inside one confident detection box
    (eqs. 5-7) and returns the pairs to merge once the count exceeds sigma_merge and their
    closest stored points are nearer than sigma_dist (eq. 8).

    How eqs. 5-8 are read on map objects instead of surfels:

    - Eq. 5: B_high = the frame's detections whose top score exceeds sigma_high (motion-only boxes
      carry no object extent and never vote).
    - Eq. 6: Psi(b) = the objects whose visible pixels in the label image L lie inside box b for
      more than sigma_same of their pixels; every pair of Psi(b) is one vote m(a, b) += 1.
    - The label image L is rendered from each object's stored map-frame ``points`` at about 1/8
      resolution (``RENDER_WIDTH``); each point is splatted as a square of its voxel's projected
      size so that a nearer object occludes a farther one (z-buffer), and a rendered pixel
      farther than the measured depth by more than 3 voxels is dropped (hidden behind something
      not in the map, e.g. a wall). Objects without points are rendered as a grid of points
      over their box.
    - Only objects whose projected bounds overlap some box of B_high (``CANDIDATE_OVERLAP``) and
      pass the class check below are rendered, and nothing is rendered when no box has two such
      objects: Psi(b) can only hold objects inside b, and a pair needs two.
    - Eq. 7 prints ``y < b(top)``; we read it as ``top < y < bottom`` (pixel centres strictly
      inside the box), with the box grown by ``box_margin`` of its size on each side: the paper's
      boxes and surfels are pixel-exact, ours are a detector's noisy boxes against a coarse render
      of voxel points.
    - A pair is counted at most once per frame even if several boxes contain it (duplicate boxes
      of two detectors must not count twice).
    - Eq. 8 (merge when m(a, b) > sigma_merge and the closest points are nearer than sigma_dist)
      is checked on every step for the pairs over sigma_merge; sigma_dist is in voxels (see
      ``SemanticsConfig.merge_distance``).
    - Not in the paper, with ``merge_class_check``: a pair is counted only when both objects'
      class distributions are similar (cosine >= ``merge_similarity``) to the box's: a box around a
      table contains the cup on it, but the cup is not a piece of the table. ``merge_weak_fraction``
      relaxes this for an object with little class evidence whose 3D box overlaps a class-similar
      one's, or lies inside it (``_weak``, ``_overlaps``).
    - Dynamic objects are never rendered or merged: their stored points lag behind them.
    - Counts survive frames in which an object is out of view (``objects`` may be just the
      objects near the camera); they are forgotten FORGET_STEPS calls after an object was last
      passed (it was deleted or merged, or is far away for long).
    """

    def __init__(self, cfg: Any, voxel_size: float):
        self.cfg = cfg
        self.voxel_size = float(voxel_size)
        self.counts: dict[tuple[int, int], int] = {}
        self._supports = {class_id(name) for name in SUPPORT_CLASSES}
        self._last_step: dict[int, int] = {}  # object id -> the last step it was passed in
        self._steps = 0
        # object id -> (points array they were made from, points to splat, splat half-size): kept
        # until the object map replaces the array (it never edits one in place)
        self._render_pts: dict[int, tuple[Any, np.ndarray, float]] = {}
        self._close: dict[tuple[int, int], tuple[Any, Any, bool]] = {}  # pair -> (points a, points b, eq. 8)
        self.apart: dict[tuple[int, int], int] = {}  # pair -> frames seen as two objects (``count_apart``)
        self.last_label_image: np.ndarray | None = None  # (h, w) int64 object ids, -1 = none (debug/tests)

    def set_config(self, cfg: Any, voxel_size: float) -> None:
        """A new semantics section and the map's voxel size; the render cache of the old size goes."""
        self.cfg = cfg
        if float(voxel_size) != self.voxel_size:
            self.voxel_size = float(voxel_size)
            self._render_pts.clear()
            self._close.clear()

    @property
    def merge_distance_m(self) -> float:
        return float(self.cfg.merge_distance) * self.voxel_size

    def reset(self) -> None:
        self.counts.clear()
        self.apart.clear()
        self._last_step.clear()
        self._render_pts.clear()
        self._close.clear()

    @staticmethod
    def scale(intr: Any) -> int:
        """Down-scaling factor k of the label image (label pixel = k x k image pixels)."""
        return label_image.scale(intr)

    def render(self, objects: Sequence[Any], frame: Frame) -> tuple[np.ndarray, int]:
        """Label image of the static objects seen from ``frame`` (``labels.render``) and its factor k."""
        return label_image.render(objects, frame, self.voxel_size, self._render_pts)

    def _grown(self, det: Detection) -> tuple[float, float, float, float]:
        """The box of eq. 7 grown by ``box_margin`` of its size on each side."""
        x0, y0, x1, y1 = (float(c) for c in det.box)
        f = float(self.cfg.box_margin)
        mx, my = f * (x1 - x0), f * (y1 - y0)
        return x0 - mx, y0 - my, x1 + mx, y1 + my

    def _similar(self, objects: Sequence[Any], boxes: Sequence[Detection]) -> np.ndarray:
        """(N, B) bool: ``class_similarity(object, box) >= merge_similarity`` (True for an object
        with no distribution yet), all pairs in one product of normalised distributions."""
        P = np.zeros((len(objects), NUM_CLASSES))
        known = np.zeros(len(objects), dtype=bool)
        for i, o in enumerate(objects):
            p = getattr(o, "class_probs", None)
            if p is not None:
                P[i], known[i] = np.asarray(p, dtype=np.float64), True
        Q = _unit_rows(np.array([detection_distribution(d) for d in boxes]))
        return (_unit_rows(P) @ Q.T >= float(self.cfg.merge_similarity)) | ~known[:, None]

    def _weak(self, objects: Sequence[Any], sim: np.ndarray) -> np.ndarray:
        """(N, B) bool: object n's class evidence is weak next to box b's class-similar objects:
        its Gamma is below ``merge_weak_fraction`` x the largest Gamma among them.

        Not in the paper: an object a few detections of something else segmented wrongly carries
        their label with a small Gamma; it may pair with a similar object when its Gamma is much
        smaller and (``_overlaps``) their 3D boxes overlap. Objects without a ``gamma`` are never weak."""
        f = float(self.cfg.merge_weak_fraction)
        if f <= 0 or not sim.any():
            return np.zeros_like(sim)
        g = np.array([getattr(o, "gamma", None) for o in objects], dtype=object)
        has = np.array([x is not None for x in g], dtype=bool)
        gv = np.where(has, g, 0.0).astype(np.float64)
        strongest = np.where(sim, gv[:, None], 0.0).max(axis=0)  # (B,)
        return has[:, None] & (gv[:, None] < f * strongest[None, :])

    # -- eqs. 5-8 -------------------------------------------------------------------------------
    def _candidates(self, static: Sequence[Any], boxes: Sequence[Detection], grown: np.ndarray,
                    frame: Frame) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Before rendering: (N, B) candidates (projected bounds overlap the grown box and the class
        check passes), (N, B) class-similar, (N, N) weak-pair overlap, (B,) boxes that could hold a pair."""
        cfg, intr = self.cfg, frame.intrinsics
        bounds = label_image.projected_bounds(static, frame, self.voxel_size)  # (N, 4)
        # Bounds clipped to the image (only on-image pixels are rendered) and their overlap with
        # every box, as a fraction of the clipped bounds' area.
        cb = np.minimum(np.maximum(bounds, 0.0), [intr.width, intr.height, intr.width, intr.height])  # np.clip, ~3x faster
        area = np.maximum(cb[:, 2] - cb[:, 0], 1e-6) * np.maximum(cb[:, 3] - cb[:, 1], 1e-6)
        ow = np.minimum(cb[:, None, 2], grown[None, :, 2]) - np.maximum(cb[:, None, 0], grown[None, :, 0])
        oh = np.minimum(cb[:, None, 3], grown[None, :, 3]) - np.maximum(cb[:, None, 1], grown[None, :, 1])
        cand = (ow > 0) & (oh > 0) & (np.maximum(ow, 0) * np.maximum(oh, 0) >= CANDIDATE_OVERLAP * area[:, None])
        # sim[n, b]: object n may pair with any other of box b's members; weak[n, b]: only with a
        # member of sim (see ``_weak``). Without the class check every object is in sim.
        sim = np.ones_like(cand)
        weak = np.zeros_like(cand)
        overlap = np.ones((len(static), len(static)), dtype=bool)  # only weak objects' pairs consult it
        if cfg.merge_class_check:
            # The class check depends on the object and the box only, so it is applied before
            # rendering: a table's box over the chairs around it then needs no render at all.
            sim = cand & self._similar(static, boxes)
            weak = cand & ~sim & self._weak(static, sim)
            if weak.any():
                overlap = self._overlaps(static)
                weak &= (overlap.astype(np.int64) @ sim.astype(np.int64)) > 0  # a similar object it overlaps is in the box
            cand = sim | weak
        useful = (sim.sum(axis=0) >= 2) | ((sim.sum(axis=0) >= 1) & weak.any(axis=0))  # boxes that could hold a pair
        return cand, sim, overlap, useful

    @staticmethod
    def _label_counts(labels: np.ndarray, static: Sequence[Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """The rendered ids seen in ``labels``, their pixel counts, and the label image as indices
        into those ids (len(ids) where none); None when no object is seen."""
        flat = labels.ravel()
        seen = flat >= 0
        if not seen.any():
            return None
        # np.unique's (ids, inverse, counts) of the seen labels without sorting the pixels: every
        # label is one of the rendered objects' ids
        rendered = np.sort(np.array([int(o.id) for o in static], dtype=np.int64))
        pos = np.searchsorted(rendered, flat[seen])
        per = np.bincount(pos, minlength=len(rendered))
        present = per > 0
        ids, inv, totals = rendered[present], (np.cumsum(present) - 1)[pos], per[present]
        compact = np.full(flat.shape, len(ids), dtype=np.int64)  # label image as indices into ids
        compact[seen] = inv
        return ids, totals, compact.reshape(labels.shape)

    def pairs_in_boxes(self, objects: Sequence[Any], detections: Sequence[Detection],
                       frame: Frame) -> set[tuple[int, int]]:
        """The set Psi (eq. 6) of this frame, over all boxes of B_high (eq. 5), as sorted id pairs."""
        cfg = self.cfg
        self.last_label_image = None
        boxes = [d for d in detections if top_score(d) > cfg.sigma_high and not is_motion_only(d)]
        if not boxes or frame.world_from_camera is None:
            return set()
        static = [o for o in objects if not getattr(o, "dynamic", False)]
        if len(static) < 2:
            return set()
        grown = np.array([self._grown(d) for d in boxes])  # (B, 4)
        cand, sim, overlap, useful = self._candidates(static, boxes, grown, frame)
        if not useful.any():
            return set()
        keep_b = np.flatnonzero(useful)
        rows = np.flatnonzero(cand[:, keep_b].any(axis=1))
        static = [static[i] for i in rows]
        cand, sim, overlap = cand[rows], sim[rows], overlap[np.ix_(rows, rows)]
        labels, k = self.render(static, frame)
        self.last_label_image = labels
        counted = self._label_counts(labels, static)
        if counted is None:
            return set()
        ids, totals, compact = counted
        h, w = labels.shape
        big = totals * (k * k) >= MIN_AREA_PX
        row_of = {int(o.id): r for r, o in enumerate(static)}
        id_rows = np.array([row_of[int(i)] for i in ids], dtype=np.int64)
        out: set[tuple[int, int]] = set()
        for b in keep_b:
            # Eq. 7, top < y < bottom: label pixel (i, j) has its centre at ((j + .5) k, (i + .5) k);
            # the pixels strictly inside the box form one sub-image.
            x0, y0, x1, y1 = grown[b]
            j0, i0 = max(0, int(np.floor(x0 / k - 0.5)) + 1), max(0, int(np.floor(y0 / k - 0.5)) + 1)
            j1, i1 = min(w, int(np.ceil(x1 / k - 0.5))), min(h, int(np.ceil(y1 / k - 0.5)))
            if j1 <= j0 or i1 <= i0:
                continue
            cnt = np.bincount(compact[i0:i1, j0:j1].ravel(), minlength=len(ids) + 1)[:len(ids)]
            ok = (cnt > cfg.sigma_same * totals) & big & cand[id_rows, b]
            members = ids[ok].tolist()
            anchor = sim[id_rows[ok], b].tolist()
            for i in range(len(members)):
                for j in range(i + 1, len(members)):
                    if not (anchor[i] or anchor[j]):  # a weak object pairs only with a class-similar one
                        continue
                    a, c = members[i], members[j]
                    weak_one, similar = (a, c) if not anchor[i] else (c, a)
                    if not (anchor[i] and anchor[j]) and not overlap[row_of[weak_one], row_of[similar]]:
                        continue
                    out.add((a, c) if a < c else (c, a))
        return out

    def _overlaps(self, objects: Sequence[Any]) -> np.ndarray:
        """(N, N) bool: weak object m may pair with class-similar object n: their 3D boxes overlap
        by ``merge_weak_iou`` (IoU; all True at 0), or m's box lies ``merge_weak_inside`` (share of
        its volume) inside n's and n is no support furniture. A chair object made of a table's top
        overlaps the table's box by ~0.5, a cup on the table by < 0.01, a chair pushed under it by
        ~0.25; the top of a chair's back seen over a table lies inside the chair's box, but is a
        tenth of its volume."""
        f = float(self.cfg.merge_weak_iou)
        n = len(objects)
        if f <= 0:
            return np.ones((n, n), dtype=bool)
        P = np.array([np.asarray(o.position, dtype=np.float64) for o in objects]).reshape(n, 3)
        S = np.array([np.asarray(o.size, dtype=np.float64) for o in objects]).reshape(n, 3)
        lo, hi = P - S / 2, P + S / 2
        out = iou_aabb(lo[:, None], hi[:, None], lo[None], hi[None]) >= f
        g = float(self.cfg.merge_weak_inside)
        if g > 0:
            common = overlap_aabb(lo[:, None], hi[:, None], lo[None], hi[None])
            own = np.prod(np.maximum(S, 1e-12), axis=1)
            holder = np.array([_class_of(o) not in self._supports for o in objects], dtype=bool)  # (N,) n may hold m
            out |= (common >= g * own[:, None]) & holder[None, :]
        return out

    def close_enough(self, a: Any, b: Any) -> bool:
        """Eq. 8: the closest stored points of a and b are nearer than sigma_dist. Objects without
        points fall back to the gap between their boxes."""
        d = self.merge_distance_m
        pa, pb = getattr(a, "points", None), getattr(b, "points", None)
        if pa is not None and pb is not None and len(pa) and len(pb):
            pa = np.asarray(pa, dtype=float).reshape(-1, 3)
            pb = np.asarray(pb, dtype=float).reshape(-1, 3)
            # Cheap rejection first: the gap between the point sets' bounding boxes is a lower
            # bound of their closest distance (pairs over sigma_merge are re-checked every frame).
            gap = np.maximum(0.0, np.maximum(pa.min(0) - pb.max(0), pb.min(0) - pa.max(0)))
            if np.linalg.norm(gap) >= d:
                return False
            return bool((kc.nearest_within(pa, pb, float(d)) >= 0).any())
        lo_a = np.asarray(a.position) - np.asarray(a.size) / 2
        hi_a = np.asarray(a.position) + np.asarray(a.size) / 2
        lo_b = np.asarray(b.position) - np.asarray(b.size) / 2
        hi_b = np.asarray(b.position) + np.asarray(b.size) / 2
        gap = np.maximum(0.0, np.maximum(lo_a - hi_b, lo_b - hi_a))
        return bool(np.linalg.norm(gap) < d)

    def count_apart(self, updated: Sequence[tuple[int, Detection]]) -> None:
        """Count the pairs of objects seen as two in this frame: ``updated`` holds (object id, the
        detection it was updated with). Two objects updated by two detections of similar classes
        (``merge_similarity``) whose boxes are apart (less than half of the smaller one inside the
        other) are two things of one kind side by side; after ``merge_apart`` such frames the pair
        is never merged. Not in the paper: eq. 6 also counts a far object that projects into a
        near one's box (two tables end to end, seen along their length)."""
        if self.cfg.merge_apart <= 0 or len(updated) < 2:
            return
        ids = np.array([oid for oid, _ in updated], dtype=np.int64)
        boxes = np.array([np.asarray(d.box, dtype=np.float64) for _, d in updated])
        Q = _unit_rows(np.array([detection_distribution(d) for _, d in updated]))
        similar = Q @ Q.T >= float(self.cfg.merge_similarity)
        area = np.maximum(boxes[:, 2] - boxes[:, 0], 0.0) * np.maximum(boxes[:, 3] - boxes[:, 1], 0.0)
        apart = similar & (intersection_xyxy(boxes, boxes) < 0.5 * np.minimum(area[:, None], area[None, :]))
        for i, j in zip(*np.nonzero(np.triu(apart, 1))):
            a, b = int(ids[i]), int(ids[j])
            if a != b:
                pair = (a, b) if a < b else (b, a)
                self.apart[pair] = self.apart.get(pair, 0) + 1

    def forget_apart(self, ids: set[int]) -> None:
        """Drop the apart counts of the pairs with an object of ``ids`` in them (also called by the
        map when an object's box jumped onto another thing: the frames it was seen apart from
        others were about what it was before)."""
        self.apart = {p: c for p, c in self.apart.items() if p[0] not in ids and p[1] not in ids}

    def seen_apart(self, a: int, b: int) -> bool:
        """Objects a and b have been seen as two (``count_apart``) in ``merge_apart`` frames."""
        n = self.cfg.merge_apart
        return n > 0 and self.apart.get((a, b) if a < b else (b, a), 0) >= n

    def step(self, objects: Sequence[Any], detections: Sequence[Detection],
             frame: Frame) -> list[tuple[int, int]]:
        """One frame: update the pair counts m(a, b) and return the (keep_id, drop_id) pairs to
        merge now, in an order that can be applied one after the other (a dropped id never
        appears later). The kept object is the one with more updates (the lower id on a tie)."""
        if not self.cfg.merge_enabled:
            return []
        present = {int(o.id): o for o in objects}
        # ``objects`` may be only those near the camera (the object map passes those in front
        # within range), so a pair whose object is absent now is kept; it is forgotten once one
        # of its objects has been absent for FORGET_STEPS calls (deleted, merged, or long gone).
        self._steps += 1
        for oid in present:
            self._last_step[oid] = self._steps
        stale = {i for i, s in self._last_step.items() if self._steps - s > FORGET_STEPS}
        if stale:
            for i in stale:
                del self._last_step[i]
            self._forget(stale)
        for pair in self.pairs_in_boxes(objects, detections, frame):
            self.counts[pair] = self.counts.get(pair, 0) + 1
        ready = sorted((p for p, c in self.counts.items()
                        if c > self.cfg.sigma_merge and p[0] in present and p[1] in present),
                       key=lambda p: (-self.counts[p], p))
        keeper: dict[int, int] = {}  # dropped id -> the id it went into

        def root(i: int) -> int:
            while i in keeper:
                i = keeper[i]
            return i

        merges: list[tuple[int, int]] = []
        for a, b in ready:
            ra, rb = root(a), root(b)
            if ra == rb or self.seen_apart(a, b) or self.seen_apart(ra, rb):
                continue
            oa, ob = present[a], present[b]
            # Pairs over sigma_merge that are not close are re-checked every frame; the answer
            # only changes when one of the objects' points do (the map replaces the arrays).
            key = (getattr(oa, "points", None), getattr(ob, "points", None))
            hit = self._close.get((a, b))
            if hit is not None and key[0] is not None and key[1] is not None and hit[0] is key[0] and hit[1] is key[1]:
                close = hit[2]
            else:
                close = self.close_enough(oa, ob)
                self._close[(a, b)] = (key[0], key[1], close)
            if not close:
                continue
            ua, ub = getattr(present[ra], "updates", 0), getattr(present[rb], "updates", 0)
            keep, drop = (ra, rb) if (ua > ub or (ua == ub and ra < rb)) else (rb, ra)
            keeper[drop] = keep
            merges.append((keep, drop))
        if merges:
            self._forget(set(keeper))
        return merges

    def _forget(self, ids: set[int]) -> None:
        """Drop what is kept about objects ``ids`` (gone or merged away): their render cache and
        every pair count, closeness answer and apart count they are in."""
        for i in ids:
            self._render_pts.pop(i, None)
        self.counts = {p: c for p, c in self.counts.items() if p[0] not in ids and p[1] not in ids}
        self._close = {p: c for p, c in self._close.items() if p in self.counts}
        self.forget_apart(ids)
