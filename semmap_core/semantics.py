"""Class probabilities per map object and merging of over-segmented objects (Nakajima & Saito).

Nakajima & Saito keep one class distribution P(c | I_1..t) and a confidence Gamma per geometric
segment instead of per surfel (section III-D, eq. 4), and merge segments that keep showing up
together inside one confident detection box (section III-E, eqs. 5-8). Here the segments are
our map objects (``object_map.MapObject``); the functions below are the hooks the object map
calls (see CONTRACTS.md):

- ``detection_distribution(det)``: the detector's full class distribution of one detection,
- ``fuse_class_probs(probs, gamma, det, cfg)``: eq. 4,
- ``class_similarity(p, q)``: the "semantic" association rule,
- ``merge_class_probs(pa, ga, pb, gb)``: the class state of two merged objects,
- ``OverSegmentationMerger(cfg, voxel_size).step(objects, detections, frame)``: eqs. 5-8.

Only numpy and scipy; no state outside the merger (which deep-copies for snapshots).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from .classes import CLASS_NAMES, MOVING_OBJECT, NUM_CLASSES
from .frame import Detection, Frame
from .geometry import invert_pose, transform_points

__all__ = ["detection_distribution", "fuse_class_probs", "class_similarity", "merge_class_probs",
           "top_classes", "top_score", "OverSegmentationMerger", "semantic_state_bytes"]


# ---------------------------------------------------------------------------------------------
# class distributions
# ---------------------------------------------------------------------------------------------
def top_score(det: Detection) -> float:
    """max_c P(c | I_t) of eqs. 2 and 5. We read it as the detection's reported score: for YOLOX
    that is obj x cls of its top class, which is also the maximum of its ``class_scores``; for
    fused detections it is the WBF score the rest of the pipeline thresholds on."""
    return float(det.score)


def _is_motion_only(det: Detection) -> bool:
    # A box from the motion detector alone says "something moves here", nothing about its class.
    return det.class_id == MOVING_OBJECT and det.class_scores is None


def detection_distribution(det: Detection) -> np.ndarray:
    """The detection's class distribution over the registry, (NUM_CLASSES,) float64, sums to 1.

    ``det.class_scores`` when the detector gave one (YOLOX's per-class scores are independent
    sigmoids, so they are normalised here; a shorter vector, e.g. YOLOX's 80 COCO scores, is
    zero-padded because COCO ids come first in the registry). Otherwise (or when the scores are
    all zero or not finite) a peaked distribution: ``score`` on ``class_id`` and the rest
    ``1 - score`` spread evenly over the other classes, i.e. "the detector is ``score`` sure".
    """
    if det.class_scores is not None:
        s = np.asarray(det.class_scores, dtype=np.float64).ravel()
        if s.size > NUM_CLASSES:
            s = s[:NUM_CLASSES]
        elif s.size < NUM_CLASSES:
            s = np.concatenate([s, np.zeros(NUM_CLASSES - s.size)])
        s = np.where(np.isfinite(s), np.clip(s, 0.0, None), 0.0)
        total = s.sum()
        if total > 0:
            return s / total
    p = float(np.clip(det.score if np.isfinite(det.score) else 0.0, 0.0, 1.0))
    cid = int(det.class_id) if 0 <= det.class_id < NUM_CLASSES else None
    if cid is None:
        return np.full(NUM_CLASSES, 1.0 / NUM_CLASSES)
    out = np.full(NUM_CLASSES, (1.0 - p) / (NUM_CLASSES - 1))
    out[cid] = p
    # A score below 1/N would make the reported class not the arg-max; keep it the peak.
    if p < 1.0 / NUM_CLASSES:
        out[:] = 0.0
        out[cid] = 1.0
    return out / out.sum()


def fuse_class_probs(probs: np.ndarray | None, gamma: float, det: Detection,
                     cfg: Any) -> tuple[np.ndarray | None, float]:
    """Eq. 4: P <- (Gamma P + P_det) / (Gamma + 1), normalised, Gamma <- Gamma + 1.

    Applied only when the detection's top score exceeds ``cfg.sigma_low`` (eq. 2). Returns new
    arrays (the input is not modified). Two readings where the paper is silent:

    - An object with no distribution yet (``probs is None``) that meets a detection below
      sigma_low gets that detection's distribution with Gamma = 0: a provisional guess that the
      first real update replaces completely (eq. 4 with Gamma = 0 gives P = P_det), matching the
      paper's "initialised to 0, Gamma 0" while giving the semantic association rule something
      to compare.
    - A motion-only detection ("moving object", no class scores) carries no class evidence, so it
      does not change an existing distribution (it still initialises a missing one, as above).
    """
    if probs is not None and _is_motion_only(det):
        return probs, float(gamma)
    pd = detection_distribution(det)
    if top_score(det) <= cfg.sigma_low:
        if probs is None:
            return pd, 0.0
        return probs, float(gamma)
    g = max(0.0, float(gamma))
    if probs is None:
        g = 0.0
        prev = np.zeros(NUM_CLASSES)
    else:
        prev = np.asarray(probs, dtype=np.float64)
    new = (g * prev + pd) / (g + 1.0)
    total = new.sum()  # Z of eq. 4
    new = new / total if total > 0 else pd
    return new, g + 1.0


def class_similarity(p: np.ndarray | None, q: np.ndarray | None) -> float:
    """Cosine similarity (dot product of L2-normalised vectors) of two class distributions, in [0, 1].

    Why cosine and not the Bhattacharyya coefficient sum(sqrt(p q)): both give 1 for equal
    distributions, but the square root amplifies the diffuse low mass every real distribution
    has (YOLOX's 80 small sigmoid scores, the even remainder of a peaked fallback): two score-0.5
    detections of unrelated classes with the remainder spread over 86 classes already have
    BC ~ 0.6, so BC cannot separate "chair vs tv" from "chair vs bench". The cosine is dominated
    by the peaks: unrelated classes give ~0.03, a chair seen once as a bench (the bench report
    keeping part of its mass on chair) ~0.5-0.7, equal classes ~0.95+.
    None (no distribution) is similar to nothing: 0.
    """
    if p is None or q is None:
        return 0.0
    a = np.asarray(p, dtype=np.float64)
    b = np.asarray(q, dtype=np.float64)
    na = float(np.linalg.norm(a))
    nb = float(np.linalg.norm(b))
    if na <= 0 or nb <= 0 or not np.isfinite(na) or not np.isfinite(nb):
        return 0.0
    return float(np.clip(np.dot(a, b) / (na * nb), 0.0, 1.0))


def merge_class_probs(pa: np.ndarray | None, ga: float, pb: np.ndarray | None,
                      gb: float) -> tuple[np.ndarray | None, float]:
    """Class state of two merged objects: the Gamma-weighted mean of their distributions (each
    object's P is the mean of Gamma detections, so this is the mean over all of them), Gamma
    the sum. Equal weights when both Gammas are 0; a missing distribution yields the other."""
    ga, gb = max(0.0, float(ga)), max(0.0, float(gb))
    if pa is None and pb is None:
        return None, ga + gb
    if pa is None:
        return np.asarray(pb, dtype=np.float64).copy(), ga + gb
    if pb is None:
        return np.asarray(pa, dtype=np.float64).copy(), ga + gb
    wa, wb = (ga, gb) if ga + gb > 0 else (1.0, 1.0)
    p = (wa * np.asarray(pa, dtype=np.float64) + wb * np.asarray(pb, dtype=np.float64)) / (wa + wb)
    total = p.sum()
    return (p / total if total > 0 else p), ga + gb


def top_classes(probs: np.ndarray | None, k: int = 3) -> list[tuple[str, float]]:
    """The k most probable (class name, probability), for labels and the map file."""
    if probs is None:
        return []
    p = np.asarray(probs, dtype=np.float64)
    idx = np.argsort(-p, kind="stable")[:k]
    return [(CLASS_NAMES[i] if i < len(CLASS_NAMES) else f"class {i}", float(p[i])) for i in idx if p[i] > 0]


def semantic_state_bytes(probs_dtype: np.dtype | type = np.float32, num_classes: int = NUM_CLASSES) -> int:
    """Bytes of one object's semantic state: its distribution plus Gamma (same dtype)."""
    return int(np.dtype(probs_dtype).itemsize * (num_classes + 1))


# ---------------------------------------------------------------------------------------------
# over-segmentation merge (eqs. 5-8)
# ---------------------------------------------------------------------------------------------
# The label image is rendered at a reduced resolution: the decision is a pixel ratio (eq. 6), and
# a 160-px-wide image resolves objects of a few voxels at the 5 m range while costing ~16x less.
RENDER_WIDTH = 160
# An object needs this many visible label pixels to be judged "inside a box": a sliver at the
# image border is 100 % inside any box touching the border, which says nothing.
MIN_PIXELS = 6
# Pair counts of an object not passed to ``step`` for this many calls are forgotten (30 s at
# 30 Hz: long enough to look away and back, short enough to bound the table).
FORGET_STEPS = 900
# Points rendered per object at most (an object holds up to association.max_points).
RENDER_MAX_POINTS = 400
# Largest splat half-width (label pixels) of one stored point.
MAX_SPLAT = 4


class OverSegmentationMerger:
    """Counts, over frames, how often two map objects both lie inside one confident detection box
    (eqs. 5-7) and returns the pairs to merge once the count exceeds sigma_merge and their
    closest stored points are nearer than sigma_dist (eq. 8).

    Readings of the paper on map objects instead of surfels:

    - The label image L is rendered from each object's stored map-frame ``points``; each point is
      splatted as a square of its voxel's projected size so that a nearer object occludes a
      farther one (z-buffer), and a rendered pixel farther than the measured depth by more than
      3 voxels is dropped (hidden behind something not in the map, e.g. a wall). Objects without
      points are rendered as their box's 8 corners' and centre's footprint (a filled rectangle).
    - Dynamic objects are not rendered and never merged: their stored points lag behind them.
    - Eq. 7 prints ``y < b(top)``; we read it as ``top < y < bottom`` (pixel centres strictly
      inside the box).
    - A pair is counted at most once per frame even if several boxes contain it (duplicate boxes
      of two detectors must not count twice).
    - With ``merge_class_check`` both objects' class distributions must be similar
      (``min_similarity``) to the box's: a box around a table contains the cup on it, and
      the cup touches the table, but it is not a piece of the table.
    - Counts survive frames in which an object is out of view (``objects`` may be just the
      objects near the camera); they are forgotten FORGET_STEPS calls after an object was last
      passed (it was deleted or merged, or is far away for long).
    """

    def __init__(self, cfg: Any, voxel_size: float):
        self.cfg = cfg
        self.voxel_size = float(voxel_size)
        self.counts: dict[tuple[int, int], int] = {}
        self._last_step: dict[int, int] = {}  # object id -> the last step it was passed in
        self._steps = 0
        self.last_label_image: np.ndarray | None = None  # (h, w) int64 object ids, -1 = none (debug/tests)

    @property
    def merge_distance_m(self) -> float:
        return float(self.cfg.merge_distance) * self.voxel_size

    def reset(self) -> None:
        self.counts.clear()
        self._last_step.clear()

    # -- rendering ------------------------------------------------------------------------------
    def render(self, objects: Sequence[Any], frame: Frame) -> tuple[np.ndarray, int]:
        """Label image of the static objects seen from ``frame``'s pose: (h, w) int64 object ids,
        -1 where no object; and the down-scaling factor k (label pixel = k x k image pixels)."""
        intr = frame.intrinsics
        k = max(1, int(np.ceil(intr.width / RENDER_WIDTH)))
        w, h = int(np.ceil(intr.width / k)), int(np.ceil(intr.height / k))
        labels = np.full(h * w, -1, dtype=np.int64)
        if frame.world_from_camera is None:
            return labels.reshape(h, w), k
        cam_from_world = invert_pose(np.asarray(frame.world_from_camera, dtype=float))
        fx, fy = intr.fx / k, intr.fy / k
        cx, cy = intr.cx / k, intr.cy / k
        # Gather every object's points (or box grid) with its id, then splat them all at once.
        world, halves, owners = [], [], []
        for obj in objects:
            if getattr(obj, "dynamic", False):
                continue
            pts = getattr(obj, "points", None)
            if pts is not None and len(pts):
                pw = np.asarray(pts, dtype=float).reshape(-1, 3)
                half_m = 0.5 * self.voxel_size
                if len(pw) > RENDER_MAX_POINTS:
                    # An even stride keeps the footprint's shape; eq. 6 is a ratio of pixel counts,
                    # so thinning both sides alike barely moves it, and it bounds the cost.
                    pw = pw[np.linspace(0, len(pw) - 1, RENDER_MAX_POINTS).astype(int)]
                    half_m *= 1.5  # fewer points: splat each a little wider to keep the cover
            else:
                # No stored points: the box's footprint, as a grid of points over its volume.
                pos = np.asarray(obj.position, dtype=float)
                size = np.maximum(np.asarray(obj.size, dtype=float), 1e-3)
                n = np.clip(np.ceil(size / max(self.voxel_size, 1e-3)), 2, 12).astype(int)
                axes = [np.linspace(pos[i] - size[i] / 2, pos[i] + size[i] / 2, n[i]) for i in range(3)]
                pw = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
                half_m = 0.5 * float(np.max(size / (n - 1)))
            world.append(pw)
            halves.append(np.full(len(pw), half_m))
            owners.append(np.full(len(pw), int(obj.id), dtype=np.int64))
        if not world:
            return labels.reshape(h, w), k
        pc = transform_points(cam_from_world, np.concatenate(world))
        half_m, owner = np.concatenate(halves), np.concatenate(owners)
        front = pc[:, 2] > 0.05
        pc, half_m, owner = pc[front], half_m[front], owner[front]
        z = pc[:, 2]
        u = np.floor(pc[:, 0] / z * fx + cx)
        v = np.floor(pc[:, 1] / z * fy + cy)
        half = np.clip(np.rint(half_m * fx / z - 0.5), 0, MAX_SPLAT).astype(int)
        onimg = (u >= -MAX_SPLAT) & (u < w + MAX_SPLAT) & (v >= -MAX_SPLAT) & (v < h + MAX_SPLAT)
        all_idx, all_z, all_lab = [], [], []
        for r in np.unique(half[onimg]):
            sel = onimg & (half == r)
            off = np.arange(-r, r + 1)
            du, dv = np.meshgrid(off, off, indexing="xy")
            uu = (u[sel][:, None] + du.ravel()[None, :]).ravel().astype(np.int64)
            vv = (v[sel][:, None] + dv.ravel()[None, :]).ravel().astype(np.int64)
            ok = (uu >= 0) & (uu < w) & (vv >= 0) & (vv < h)
            all_idx.append(vv[ok] * w + uu[ok])
            all_z.append(np.repeat(z[sel], du.size)[ok])
            all_lab.append(np.repeat(owner[sel], du.size)[ok])
        if not all_idx:
            return labels.reshape(h, w), k
        idx = np.concatenate(all_idx)
        zs = np.concatenate(all_z)
        lab = np.concatenate(all_lab)
        if not len(idx):
            return labels.reshape(h, w), k
        order = np.lexsort((zs, idx))  # by pixel, then nearest first: the z-buffer
        idx, zs, lab = idx[order], zs[order], lab[order]
        first = np.r_[True, idx[1:] != idx[:-1]]
        idx, zs, lab = idx[first], zs[first], lab[first]
        # Hidden behind something the map does not hold (the measured depth is nearer).
        depth = np.asarray(frame.depth)
        py = np.minimum((idx // w) * k + k // 2, depth.shape[0] - 1)
        px = np.minimum((idx % w) * k + k // 2, depth.shape[1] - 1)
        measured = depth[py, px]
        visible = (measured <= 0) | (zs <= measured + 3.0 * self.voxel_size)
        labels[idx[visible]] = lab[visible]
        return labels.reshape(h, w), k

    @staticmethod
    def _projected_bounds(objects: Sequence[Any], frame: Frame) -> np.ndarray:
        """(N, 4) xyxy image bounds of each object's 3D bounds (its points' box, else its box);
        the whole image plane (infinite) when part of it is behind the camera."""
        cam_from_world = invert_pose(np.asarray(frame.world_from_camera, dtype=float))
        intr = frame.intrinsics
        lo, hi = [], []
        for o in objects:
            pts = getattr(o, "points", None)
            if pts is not None and len(pts):
                pts = np.asarray(pts, dtype=float).reshape(-1, 3)
                lo.append(pts.min(0))
                hi.append(pts.max(0))
            else:
                c, sz = np.asarray(o.position, dtype=float), np.asarray(o.size, dtype=float)
                lo.append(c - sz / 2)
                hi.append(c + sz / 2)
        lo, hi = np.array(lo), np.array(hi)
        sel = np.array([[sx, sy, sz] for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)], dtype=float)
        corners = lo[:, None, :] + (hi - lo)[:, None, :] * sel[None]  # (N, 8, 3)
        cc = corners @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
        z = cc[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = cc[..., 0] / z * intr.fx + intr.cx
            v = cc[..., 1] / z * intr.fy + intr.cy
        out = np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], axis=1)
        behind = (z <= 0.05).any(1)
        out[behind] = [-np.inf, -np.inf, np.inf, np.inf]
        return out

    # -- eqs. 5-8 -------------------------------------------------------------------------------
    def pairs_in_boxes(self, objects: Sequence[Any], detections: Sequence[Detection],
                       frame: Frame) -> set[tuple[int, int]]:
        """The set Psi (eq. 6) of this frame, over all boxes of B_high (eq. 5), as sorted id pairs."""
        cfg = self.cfg
        boxes = [d for d in detections if top_score(d) > cfg.sigma_high and not _is_motion_only(d)]
        if not boxes or frame.world_from_camera is None:
            return set()
        static = [o for o in objects if not getattr(o, "dynamic", False)]
        if len(static) < 2:
            return set()
        # Only objects whose projected bounds overlap a box can be inside it, and only boxes with
        # two such objects can give a pair: render just those (most frames need no render at all).
        # Occlusion by the objects left out is still respected through the measured depth test.
        bounds = self._projected_bounds(static, frame)
        keep_boxes, cand = [], set()
        for det in boxes:
            x0, y0, x1, y1 = (float(c) for c in det.box)
            hit = np.nonzero((bounds[:, 0] < x1) & (bounds[:, 2] > x0) & (bounds[:, 1] < y1) & (bounds[:, 3] > y0))[0]
            if len(hit) >= 2:
                keep_boxes.append(det)
                cand.update(hit.tolist())
        if not keep_boxes:
            return set()
        boxes = keep_boxes
        static = [static[i] for i in sorted(cand)]
        labels, k = self.render(static, frame)
        self.last_label_image = labels
        flat = labels.ravel()
        seen = flat >= 0
        if not seen.any():
            return set()
        ids, inv, totals = np.unique(flat[seen], return_inverse=True, return_counts=True)
        h, w = labels.shape
        pix = np.nonzero(seen)[0]
        uc = (pix % w + 0.5) * k  # label-pixel centres in image pixels
        vc = (pix // w + 0.5) * k
        by_id = {int(o.id): o for o in static}
        out: set[tuple[int, int]] = set()
        for det in boxes:
            x0, y0, x1, y1 = (float(c) for c in det.box)
            inside = (uc > x0) & (uc < x1) & (vc > y0) & (vc < y1)  # eq. 7, top < y < bottom
            if not inside.any():
                continue
            cnt = np.bincount(inv[inside], minlength=len(ids))
            frac = cnt / totals
            members = [int(ids[i]) for i in np.nonzero((frac > cfg.sigma_same) & (totals >= MIN_PIXELS))[0]]
            if len(members) < 2:
                continue
            if cfg.merge_class_check:
                pd = detection_distribution(det)
                members = [m for m in members
                           if getattr(by_id[m], "class_probs", None) is None
                           or class_similarity(by_id[m].class_probs, pd) >= cfg.min_similarity]
            for i in range(len(members)):
                for j in range(i + 1, len(members)):
                    a, b = members[i], members[j]
                    out.add((a, b) if a < b else (b, a))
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
            if len(pa) < len(pb):
                pa, pb = pb, pa
            dist, _ = cKDTree(pa).query(pb, k=1, distance_upper_bound=d)
            return bool(np.any(dist < d))
        lo_a = np.asarray(a.position) - np.asarray(a.size) / 2
        hi_a = np.asarray(a.position) + np.asarray(a.size) / 2
        lo_b = np.asarray(b.position) - np.asarray(b.size) / 2
        hi_b = np.asarray(b.position) + np.asarray(b.size) / 2
        gap = np.maximum(0.0, np.maximum(lo_a - hi_b, lo_b - hi_a))
        return bool(np.linalg.norm(gap) < d)

    def step(self, objects: Sequence[Any], detections: Sequence[Detection],
             frame: Frame) -> list[tuple[int, int]]:
        """One frame: update the pair counts m(a, b) and return the (keep_id, drop_id) pairs to
        merge now, in an order that can be applied one after the other (a dropped id never
        appears later). The kept object is the one with more updates (the lower id on a tie)."""
        if not getattr(self.cfg, "merge_enabled", True):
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
            self.counts = {p: c for p, c in self.counts.items() if p[0] not in stale and p[1] not in stale}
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
            if ra == rb:
                continue
            oa, ob = present[a], present[b]
            if not self.close_enough(oa, ob):
                continue
            ua, ub = getattr(present[ra], "updates", 0), getattr(present[rb], "updates", 0)
            keep, drop = (ra, rb) if (ua > ub or (ua == ub and ra < rb)) else (rb, ra)
            keeper[drop] = keep
            merges.append((keep, drop))
        if merges:
            dropped = set(keeper)
            self.counts = {p: c for p, c in self.counts.items() if p[0] not in dropped and p[1] not in dropped}
        return merges
