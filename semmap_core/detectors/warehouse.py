"""Geometric warehouse detector: the object-recognition front end of the logistics paper
("Online semantic mapping of logistic environments using RGB-D cameras", sections "Ground plane
segmentation" to "ROI estimation").

Per frame: remove the ground (a plane found by RANSAC in a teach-in on the first frames, checked
each frame), build a polar range scan s(b) and a height scan over measurement cones of width
theta_hfov / image width (eq. 2), find boundaries at peaks of the shifted range difference
(eqs. 4-6), turn the contour between consecutive boundaries into a segment with width (eq. 8)
and median height (eq. 7), and retrieve its class by nearest neighbour in a KD-tree of class
dimensions under a Mahalanobis distance with range- and border-dependent covariance
(eqs. 9-14). The segment's image ROI is the detection box.

Their appearance check (CNN features + SVMs trained on their images) cannot be rebuilt without
their weights. ``fuse_appearance`` gives a geometric detection the class of a YOLOX box that
covers its ROI; without one the geometric class stands.

How we read the paper where it is ambiguous is said at each place below.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .. import classes
from ..config import PipelineConfig, WarehouseConfig
from ..errors import ConfigError
from ..frame import Detection, Frame, Intrinsics
from ..geometry import iou_xyxy
from .base import Detector

log = logging.getLogger(__name__)

# Base variances of eq. 10 (m^2): occlusions hit the width more than the height.
_VAR_W, _VAR_H = 0.5, 0.1
_CANDIDATES = 8  # KD-tree candidates re-ranked under each query's own covariance


@dataclass
class WarehouseDetection(Detection):
    """A geometric detection plus what the semantic grid needs: the labelled range-scan cones.

    ``contour`` holds camera-frame points of the segment's cones (each cone's contour point at
    its top height and near the ground), so the grid can map the annotated range scan.
    """

    contour: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    width_m: float = 0.0
    height_m: float = 0.0
    range_m: float = 0.0
    distance: float = 0.0  # Mahalanobis distance of the retrieval


@dataclass
class GroundPlane:
    """n . p + d = height over ground of a camera-frame point p; n points up, d > 0 (camera above)."""

    normal: np.ndarray
    d: float
    inlier_fraction: float = 0.0


def fit_ground_plane(points: np.ndarray, distance: float, max_tilt_deg: float,
                     rng: np.random.Generator, iterations: int = 200) -> GroundPlane | None:
    """RANSAC plane whose normal is within ``max_tilt_deg`` of the camera's up (-y).

    The tilt prior keeps a wall or a rack face from winning over a floor that fills less of the
    image. The winner is refined by least squares on its inliers.
    """
    if len(points) < 50:
        return None
    if len(points) > 4000:
        points = points[rng.choice(len(points), 4000, replace=False)]
    up = np.array([0.0, -1.0, 0.0])
    cos_tilt = np.cos(np.radians(max_tilt_deg))
    idx = rng.integers(0, len(points), size=(iterations, 3))
    a, b, c = points[idx[:, 0]], points[idx[:, 1]], points[idx[:, 2]]
    n = np.cross(b - a, c - a)
    norm = np.linalg.norm(n, axis=1)
    ok = norm > 1e-9
    n[ok] /= norm[ok, None]
    n[np.sum(n * up, axis=1) < 0] *= -1
    ok &= (n @ up) >= cos_tilt
    if not ok.any():
        return None
    n, a = n[ok], a[ok]
    d = -np.sum(n * a, axis=1)
    counts = (np.abs(points @ n.T + d) < distance).sum(axis=0)
    best = int(np.argmax(counts))
    inl = points[np.abs(points @ n[best] + d[best]) < distance]
    if len(inl) < 3:
        return None
    centre = inl.mean(axis=0)
    normal = np.linalg.svd(inl - centre, full_matrices=False)[2][2]
    if normal @ up < 0:
        normal = -normal
    if normal @ up < cos_tilt:
        normal = n[best]
    dd = -float(normal @ centre)
    if dd <= 0:  # the camera must be above its ground
        return None
    frac = float(np.mean(np.abs(points @ normal + dd) < distance))
    return GroundPlane(normal.astype(float), dd, frac)


class ClassTable:
    """The prior object database P of (width, height, class) entries and its KD-tree."""

    def __init__(self, table: dict[str, list[list[float]]]):
        rows, cids = [], []
        for name, entries in table.items():
            try:
                cid = classes.class_id(name)
            except KeyError as exc:
                raise ConfigError(f"detectors.warehouse.classes: {exc.args[0]}") from None
            for e in entries:
                if len(e) != 2 or min(e) <= 0:
                    raise ConfigError(f"detectors.warehouse.classes[{name!r}]: entries are [width, height] "
                                      f"in metres > 0, got {e!r}")
                rows.append([float(e[0]), float(e[1])])
                cids.append(cid)
        if not rows:
            raise ConfigError("detectors.warehouse.classes: the class table is empty")
        self.dims = np.array(rows)
        self.class_ids = np.array(cids)
        # The tree lives in the space scaled by eq. 10's constant variances; each query's own
        # weights (m_w, m_h, m_r) rescale it, so the k nearest there are re-ranked exactly.
        self._scale = 1.0 / np.sqrt([_VAR_W, _VAR_H])
        self.tree = cKDTree(self.dims * self._scale)
        self.k = min(_CANDIDATES, len(rows))

    def retrieve(self, wh: np.ndarray, var: np.ndarray, censored: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For (S, 2) observations and (S, 2) variances: nearest class id, its Mahalanobis
        distance (eq. 14) and the per-class distance matrix (S, NUM_CLASSES), inf where unseen.

        ``censored`` (S, 2) bool marks a width / height cut by the image border: it is only a
        lower bound, so an entry larger than it is no distance away along that axis (our
        addition; the paper only widens the covariance there, eqs. 11-12). Censored queries
        are compared with every entry, the others with the tree's nearest candidates.
        """
        S = len(wh)
        per_class = np.full((S, classes.NUM_CLASSES), np.inf)
        if S == 0:
            return np.zeros(0, int), np.zeros(0), per_class
        k = len(self.dims) if censored is not None and censored.any() else self.k
        _, cand = self.tree.query(wh * self._scale, k=k)
        cand = np.asarray(cand).reshape(S, k)
        diff = wh[:, None, :] - self.dims[cand]
        if censored is not None:
            diff = np.where(censored[:, None, :] & (diff < 0), 0.0, diff)
        dist = np.sqrt(np.sum(diff ** 2 / var[:, None, :], axis=2))
        rows = np.repeat(np.arange(S), k)
        np.minimum.at(per_class, (rows, self.class_ids[cand].ravel()), dist.ravel())
        best = np.argmin(dist, axis=1)
        return self.class_ids[cand[np.arange(S), best]], dist[np.arange(S), best], per_class


def _gauss(x: np.ndarray | float, mu: float, sigma: float) -> np.ndarray:
    return np.exp(-0.5 * ((np.asarray(x, float) - mu) / sigma) ** 2)


def covariance(x0: np.ndarray, x1: np.ndarray, y0: np.ndarray, rng: np.ndarray, width_px: int,
               cfg: WarehouseConfig) -> np.ndarray:
    """Diagonal of eq. 10's M for segments with ROI columns x0..x1, top row y0 and range rng.

    Eq. 11 lists the left and right border as exclusive cases; a segment touching both borders
    takes the larger weight. p_x, p_y are pixel distances from the border. Eq. 13 as printed,
    exp(-(r - mu_r)^2 / 2 sigma_r^2) with mu_r = 0, would make far objects *more* certain,
    against the text ("range-dependent measurement accuracy"); we use its inverse,
    exp(+(r - mu_r)^2 / 2 sigma_r^2) >= 1, so the covariance grows with range.
    """
    left = np.where(x0 < cfg.gamma_x, _gauss(x0, cfg.mu_w, cfg.sigma_w), 0.0)
    right = np.where(x1 > width_px - cfg.gamma_x, _gauss(width_px - x1, cfg.mu_w, cfg.sigma_w), 0.0)
    m_w = 1.0 + np.maximum(left, right)
    m_h = 1.0 + np.where(y0 < cfg.gamma_y, _gauss(y0, cfg.mu_h, cfg.sigma_h), 0.0)
    m_r = 1.0 / _gauss(rng, cfg.mu_r, cfg.sigma_r)
    return np.stack([_VAR_W * m_w * m_r, _VAR_H * m_h * m_r], axis=1)


def fill_gaps(s: np.ndarray, max_gap: int = 2) -> np.ndarray:
    """Fill runs of at most ``max_gap`` empty (inf) cones with the previous cone's range.

    Eq. 2's cones have equal angles but pinhole pixels do not: near the image centre a pixel is
    wider than a cone, so some cones get no point at all. The paper suggests excluding or
    interpolating such cones; a short gap takes its left neighbour's range.
    """
    empty = ~np.isfinite(s)
    if not empty.any() or empty.all():
        return s
    idx = np.where(empty, 0, np.arange(len(s)))
    np.maximum.accumulate(idx, out=idx)
    gap = np.arange(len(s)) - idx  # cones since the last filled one
    # length of each empty run, written on every cone of the run
    run_id = np.cumsum(~empty)
    lengths = np.bincount(run_id, weights=empty)[run_id]
    fill = empty & (lengths <= max_gap) & np.isfinite(s[idx]) & (gap > 0) & (run_id > 0)
    out = s.copy()
    out[fill] = s[idx[fill]]
    return out


def median3(s: np.ndarray) -> np.ndarray:
    """Median over each cone and its two neighbours: a single-cone spike (one stray pixel
    column of a low object seen through few sampled rows) would otherwise be two boundaries."""
    if len(s) < 3:
        return s
    out = s.copy()
    a, b, c = s[:-2], s[1:-1], s[2:]
    out[1:-1] = np.maximum(np.minimum(a, b), np.minimum(np.maximum(a, b), c))
    return out


def boundaries(s: np.ndarray, offset: int, lam: float, min_step: float = 0.0) -> np.ndarray:
    """Cone indices where segments start (eqs. 4-6), with 0 and len(s) included.

    s_hat(b) = s(b) - s(b - w). Cones with s_hat > lambda (e+) or < -lambda (e-) are peaks;
    positive and negative ones are kept apart as the paper asks. A run of peaks of one sign
    (runs closer than w merged) is one boundary, placed at the cone of the largest one-cone
    jump of that sign inside the run's support [first - w + 1, last]: for a step this is the
    first cone of the new surface, and a receding surface seen at a grazing angle (where s_hat
    hovers around lambda for many cones) yields one boundary instead of a string of slivers.
    The paper writes e+ on s_hat(b - 1), an index shift that this placement makes moot.
    A run whose largest one-cone jump is below ``min_step`` (our addition) is a steep but
    continuous surface, e.g. the side of a box seen at a slant, and makes no boundary.
    """
    B = len(s)
    sh = np.zeros(B)
    if B > offset:
        sh[offset:] = s[offset:] - s[:-offset]
    d1 = np.zeros(B)
    d1[1:] = s[1:] - s[:-1]
    starts = [0]
    for sign in (1.0, -1.0):
        peaks = np.flatnonzero(sign * sh > lam)
        if len(peaks) == 0:
            continue
        breaks = np.flatnonzero(np.diff(peaks) > offset)
        for r0, r1 in zip(np.r_[peaks[0], peaks[breaks + 1]], np.r_[peaks[breaks], peaks[-1]]):
            lo = max(1, r0 - offset + 1)
            k = lo + int(np.argmax(sign * d1[lo:r1 + 1]))
            if sign * d1[k] >= min_step:
                starts.append(k)
    return np.append(np.unique(starts), B)


class _Rays:
    """Per-pixel terms of the sub-sampled image for one plane: the scans are then a few
    multiplications per pixel (height = z * a + d, range = z * g; the bearing, hence the cone,
    does not depend on z)."""

    def __init__(self, intr: Intrinsics, plane: GroundPlane, stride: int):
        self.key = (intr, id(plane), stride)
        v, u = np.mgrid[0:intr.height:stride, 0:intr.width].astype(np.float64)
        rx, ry = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
        n = plane.normal
        fwd = np.array([0.0, 0.0, 1.0]) - n[2] * n  # camera z on the plane
        fwd /= np.linalg.norm(fwd)
        left = np.cross(n, fwd)
        self.basis = np.stack([fwd, left, n])  # rows: ground-frame axes in camera coordinates
        ray = np.stack([rx, ry, np.ones_like(rx)], axis=-1)
        f, l, a = ray @ fwd, ray @ left, ray @ n
        self.a = a.astype(np.float32)
        self.g = np.hypot(f, l).astype(np.float32)  # horizontal range per metre of depth
        self.fwd_pos = f > 0
        half = intr.horizontal_fov / 2.0
        self.cone_width = intr.horizontal_fov / intr.width  # eq. 2
        theta = np.arctan2(l, f)
        self.cone = np.clip(((half - theta) / self.cone_width).astype(np.int64), 0, intr.width - 1)
        self.cone_theta = half - (np.arange(intr.width) + 0.5) * self.cone_width
        self.u = u.astype(np.int32)
        self.v = v.astype(np.int32)


@dataclass
class RangeScan:
    """Per cone: contour range s(b) (inf = empty), top height, and the ROI pixel extent."""

    s: np.ndarray
    height: np.ndarray
    umin: np.ndarray
    umax: np.ndarray
    vmin: np.ndarray
    vmax: np.ndarray
    ground_fraction: float


class WarehouseDetector(Detector):
    name = "warehouse"

    def __init__(self, cfg: WarehouseConfig, seed: int = 0):
        self.cfg = cfg
        self.table = ClassTable(cfg.classes)
        self._rng = np.random.default_rng(seed)
        self.plane: GroundPlane | None = None
        self._teach_seen = 0
        self._invalid_run = 0
        self._rays: _Rays | None = None
        self.stats = {"frames": 0, "no_ground": 0, "invalid_ground": 0, "reteach": 0}
        self.last_scan: RangeScan | None = None

    # ---- ground ------------------------------------------------------------------------------
    def _teach_in(self, frame: Frame) -> None:
        c = self.cfg
        z = frame.depth[::c.row_stride * 2, ::4]
        vs, us = np.nonzero((z > 0) & (z <= c.max_range))
        zz = z[vs, us].astype(np.float64)
        intr = frame.intrinsics
        pts = np.stack([(us * 4 - intr.cx) / intr.fx * zz, (vs * c.row_stride * 2 - intr.cy) / intr.fy * zz, zz], 1)
        plane = fit_ground_plane(pts, c.ground_distance, c.ground_max_tilt, self._rng)
        self._teach_seen += 1
        # Keep the best plane of the teach-in (most inliers); it is then fixed (paper).
        if plane is not None and (self.plane is None or plane.inlier_fraction > self.plane.inlier_fraction):
            self.plane = plane
            self._rays = None

    def reset(self) -> None:
        """Repeat the teach-in from the next frame (e.g. after the camera was re-mounted)."""
        self.plane, self._rays, self._teach_seen, self._invalid_run = None, None, 0, 0

    # ---- scans -------------------------------------------------------------------------------
    def scan(self, frame: Frame) -> RangeScan:
        c, plane = self.cfg, self.plane
        assert plane is not None
        if self._rays is None or self._rays.key != (frame.intrinsics, id(plane), c.row_stride):
            self._rays = _Rays(frame.intrinsics, plane, c.row_stride)
        R = self._rays
        z = frame.depth[::c.row_stride]
        valid = z > 0
        h = z * R.a + np.float32(plane.d)
        ground = valid & (np.abs(h) < c.ground_distance)
        n_valid = int(valid.sum())
        ground_fraction = float(ground.sum()) / max(n_valid, 1)
        rho = z * R.g
        keep = valid & (h >= max(c.min_height, c.ground_distance)) & (rho <= c.max_range) & R.fwd_pos
        b, rk, hk = R.cone[keep], rho[keep], h[keep]
        B = frame.intrinsics.width
        s = np.full(B, np.inf, np.float32)
        np.minimum.at(s, b, rk)  # eq. 3: the nearest point of each cone
        near = rk <= s[b] + c.height_band  # the surface the contour point lies on
        b2 = b[near]
        height = np.zeros(B, np.float32)
        np.maximum.at(height, b2, hk[near])
        uk, vk = R.u[keep][near], R.v[keep][near]
        umin = np.full(B, frame.intrinsics.width, np.int32)
        umax = np.full(B, -1, np.int32)
        vmin = np.full(B, frame.intrinsics.height, np.int32)
        vmax = np.full(B, -1, np.int32)
        np.minimum.at(umin, b2, uk)
        np.maximum.at(umax, b2, uk)
        np.minimum.at(vmin, b2, vk)
        np.maximum.at(vmax, b2, vk)
        return RangeScan(s, height, umin, umax, vmin, vmax, ground_fraction)

    # ---- detection ---------------------------------------------------------------------------
    def detect(self, frame: Frame) -> list[Detection]:
        c = self.cfg
        self.stats["frames"] += 1
        if self._teach_seen < c.teach_in_frames or self.plane is None:  # teach-in lasts until a plane is found
            self._teach_in(frame)
        if self.plane is None:
            self.stats["no_ground"] += 1
            return []
        sc = self.scan(frame)
        self.last_scan = sc
        if self._teach_seen >= c.teach_in_frames:
            self._check_ground(frame, sc)
            if self.plane is None:  # the check started a new teach-in
                return []
        return self.segments(frame, sc)

    def _check_ground(self, frame: Frame, sc: RangeScan) -> None:
        # Validity check (paper: "forcing a minimum number of points being on the ground plane").
        # A frame that fails is still processed with the fixed plane (a close wall hides the
        # floor without moving the camera); a long run of failures repeats the teach-in.
        if sc.ground_fraction >= self.cfg.ground_min_fraction:
            self._invalid_run = 0
            return
        self.stats["invalid_ground"] += 1
        self._invalid_run += 1
        if self.cfg.reteach_after and self._invalid_run >= self.cfg.reteach_after:
            log.warning("warehouse detector: ground plane invalid for %d frames (frame %d); repeating the teach-in",
                        self._invalid_run, frame.index)
            self.stats["reteach"] += 1
            self.reset()

    def segments(self, frame: Frame, sc: RangeScan) -> list[Detection]:
        c, R, plane = self.cfg, self._rays, self.plane
        seen = np.isfinite(sc.s)  # cones with points of their own
        # Empty cones read as far away so that an object next to them ends there.
        s = median3(fill_gaps(sc.s))
        empty = ~np.isfinite(s)
        s = np.where(empty, c.max_range + 10 * c.lambda_ds + 1.0, s)
        E = boundaries(s, c.offset, c.lambda_ds, c.min_step)
        th = R.cone_theta
        cand = []
        for i0, i1 in zip(E[:-1], E[1:]):
            own = np.flatnonzero(seen[i0:i1]) + i0
            if len(own) < c.min_cones or np.count_nonzero(~empty[i0:i1]) < 0.5 * (i1 - i0):
                continue
            a, b = own[0], own[-1]
            pa = s[a] * np.array([np.cos(th[a]), np.sin(th[a])])
            pb = s[b] * np.array([np.cos(th[b]), np.sin(th[b])])
            width = float(np.hypot(*(pa - pb)))  # eq. 8
            if width < c.min_width:
                continue
            cand.append((own, width, float(np.median(sc.height[own])), float(np.median(s[own]))))
        if not cand:
            return []
        W = frame.intrinsics.width
        boxes = np.array([[sc.umin[f].min(), sc.vmin[f].min(), sc.umax[f].max() + 1, sc.vmax[f].max() + c.row_stride]
                          for f, *_ in cand], float)
        boxes[:, 3] = np.minimum(boxes[:, 3], frame.intrinsics.height)
        wh = np.array([[w, h] for _, w, h, _ in cand])
        rng = np.array([r for *_, r in cand])
        var = covariance(boxes[:, 0], boxes[:, 2], boxes[:, 1], rng, W, c)
        censored = None
        if c.censor_borders:
            censored = np.stack([(boxes[:, 0] <= c.border_px) | (boxes[:, 2] >= W - c.border_px),
                                 boxes[:, 1] <= c.border_px], axis=1)
        cid, dist, per_class = self.table.retrieve(wh, var, censored)
        out: list[Detection] = []
        for k, (filled, width, height, r) in enumerate(cand):
            known = dist[k] <= c.max_distance
            if not known and not c.emit_unknown:
                continue
            logits = -0.5 * per_class[k] ** 2
            scores = np.exp(logits - logits.max()) if np.isfinite(logits).any() else np.zeros(classes.NUM_CLASSES)
            scores /= max(scores.sum(), 1e-12)
            out.append(WarehouseDetection(
                box=boxes[k], score=float(np.exp(-0.5 * (dist[k] / max(c.max_distance, 1e-6)) ** 2)),
                class_id=int(cid[k]) if known else classes.UNKNOWN, source=self.name,
                class_scores=scores.astype(np.float32) if known else None,
                contour=self._contour(filled, sc, R, plane), width_m=width, height_m=height, range_m=r,
                distance=float(dist[k])))
        return out

    @staticmethod
    def _contour(filled: np.ndarray, sc: RangeScan, R: _Rays, plane: GroundPlane) -> np.ndarray:
        """Camera-frame points of the cones' contour, at the top and 0.1 m over the ground."""
        th, s = R.cone_theta[filled], sc.s[filled].astype(float)
        fwd, left = s * np.cos(th), s * np.sin(th)
        pts = []
        top = sc.height[filled].astype(float)
        for hh in (top, np.minimum(top, 0.1)):
            g = np.stack([fwd, left, hh - plane.d], 1)  # ground-frame axes, origin at the camera
            pts.append(g @ R.basis)
        return np.concatenate(pts).astype(np.float32)


def fuse_appearance(geometric: list[Detection], cnn: list[Detection], min_iou: float) -> list[Detection]:
    """Stand-in for the paper's CNN+SVM check: a geometric detection whose ROI a CNN box of a
    known class overlaps by ``min_iou`` takes that box's class (and mixes the distributions);
    the others keep their geometric class. Returns new detections; the inputs are unchanged."""
    import dataclasses

    if not geometric or not cnn:
        return list(geometric)
    cnn = [d for d in cnn if d.class_id not in (classes.MOVING_OBJECT, classes.UNKNOWN)]
    if not cnn:
        return list(geometric)
    iou = iou_xyxy(np.array([d.box for d in geometric]), np.array([d.box for d in cnn]))
    out = []
    for i, g in enumerate(geometric):
        j = int(np.argmax(iou[i]))
        if iou[i, j] < min_iou:
            out.append(g)
            continue
        other = cnn[j]
        scores = g.class_scores
        if other.class_scores is not None and scores is not None:
            scores = 0.5 * (scores + other.class_scores)
        out.append(dataclasses.replace(g, class_id=other.class_id, class_scores=scores,
                                       score=max(g.score, other.score)))
    return out


def create(config: PipelineConfig) -> Detector:
    return WarehouseDetector(config.detectors.warehouse)
