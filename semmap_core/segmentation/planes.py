"""The floor (not in the paper): one supporting plane a frame, fitted by RANSAC on a sparse grid of
the depth image and kept across frames in the map frame.

Why: a box around a table, chair or plant holds floor pixels, and at the paper's 0.1 m tolerance the
floor links to the legs into one large cluster that wins eq. 1 on size. The floor is one plane
across the whole image, so it is found once per frame and its points are removed from every box
before clustering (``segmentation.ground_removal``; measurements in docs/decisions.md).
"""
from __future__ import annotations

import zlib

import numpy as np

from ..frame import Frame
from ..geometry import finite_pose
from ..kernels import segmentation as ks


def axis_vector(name: str) -> np.ndarray:
    """The unit vector of an axis name such as "+z" or "-y"."""
    v = np.zeros(3)
    v["xyz".index(name[1])] = 1.0 if name[0] == "+" else -1.0
    return v


def content_seed(points: np.ndarray) -> int:
    """A RANSAC seed from the sampled points themselves: the same images give the same planes
    whatever their frame numbers (a log renumbered from 0 maps as the original folder)."""
    return zlib.crc32(np.ascontiguousarray(points).tobytes()) & 0xFFFF


def fit_ground_plane(points: np.ndarray, down: np.ndarray, max_tilt_deg: float, distance: float,
                     min_fraction: float, iterations: int = 256, seed: int = 0) -> tuple[np.ndarray, float] | None:
    """The supporting (ground) plane among ``points`` (N, 3), camera frame: ``(n, c)`` with unit
    normal ``n`` pointing *down* (n . down > 0) and offset c, so that n . p - c is a point's height
    *below* the plane (points above it have n . p < c), or None when no such plane has the support.

    RANSAC over plane hypotheses whose normal is within ``max_tilt_deg`` of ``down``; a hypothesis'
    support is its inliers within ``distance``. The floor is not always the best-supported
    horizontal plane (a table top seen from close by can hold more pixels), but it is the one with
    nothing under it: among the hypotheses with at least a quarter of the best support (and
    ``min_fraction`` of the points) the one with the fewest points more than ``distance`` below it
    gives the level, the best-supported hypothesis at that level the plane, which is then refitted
    to its inliers by least squares. 256 draws: a floor holding 15 % of the samples is drawn clean
    with a probability of 0.58 (docs/decisions.md)."""
    n_pts = len(points)
    if n_pts < 20:
        return None
    rng = np.random.default_rng(seed)
    P = np.ascontiguousarray(points, dtype=np.float64)
    cos_tilt = float(np.cos(np.radians(max_tilt_deg)))
    found, n, off = ks.ground_hypothesis(P, rng.integers(0, n_pts, size=(iterations, 3)),
                                         np.asarray(down, dtype=np.float64), cos_tilt, float(distance),
                                         float(min_fraction))
    if not found:
        return None
    for _ in range(2):  # least-squares refit to the inliers (normal = least-variance direction)
        inl = P[np.abs(P @ n - off) < distance]
        if len(inl) < 3:
            return None
        mu = inl.mean(axis=0)
        _, sv, vt = np.linalg.svd(inl - mu, full_matrices=False)
        if sv[1] < 0.1 * np.sqrt(len(inl)):
            return None  # inliers spread < 0.1 m (std) across: a crease of two planes, not a floor
        n2 = vt[2]
        n2 = n2 * np.sign(n2 @ down)
        if n2 @ down < cos_tilt:
            return None  # the points of a steeper plane (a band across it), not a floor
        n, off = n2, float(n2 @ mu)
    return n, float(off)


class SampleGrid:
    """Camera-frame points of a sparse grid (about ``n`` pixels) of the depth image, for the floor fit."""

    def __init__(self, n: int = 2500) -> None:
        self.n = n
        self._grid: tuple | None = None  # (image shape, the pixel grid for it)

    def samples(self, frame: Frame, max_range: float) -> np.ndarray | None:
        """The grid's points within ``max_range`` (None when fewer than 20)."""
        depth = frame.depth
        h, w = depth.shape[:2]
        if self._grid is None or self._grid[0] != (h, w):
            step = max(1, int(np.sqrt(h * w / float(self.n))))
            self._grid = ((h, w), np.mgrid[step // 2:h:step, step // 2:w:step])
        vv, uu = self._grid[1]
        z = depth[vv, uu].astype(np.float64)
        ok = np.isfinite(z) & (z > 0) & (z <= max_range)
        if ok.sum() < 20:
            return None
        intr = frame.intrinsics
        z, uu, vv = z[ok], uu[ok], vv[ok]
        return np.stack([(uu - intr.cx) / intr.fx * z, (vv - intr.cy) / intr.fy * z, z], axis=1)


def down_direction(frame: Frame, ground_axis: str) -> np.ndarray:
    """Which way is down, camera frame: a recording's world frame is arbitrary (z-up, y-up, or the
    first camera pose), so with ``ground_axis`` "camera" down is the camera's image-down axis (+y of
    the optical frame; a hand-held or robot camera is roughly upright); with the world's up axis
    known (the simulator: "+z") it comes from the pose, which also holds for a rolled camera."""
    if ground_axis == "camera" or frame.world_from_camera is None:
        return np.array([0.0, 1.0, 0.0])
    R = np.asarray(frame.world_from_camera, dtype=float)[:3, :3]
    down = -(R.T @ axis_vector(ground_axis))
    if not np.all(np.isfinite(down)) or np.linalg.norm(down) < 0.5:
        return np.array([0.0, 1.0, 0.0])
    return down / np.linalg.norm(down)


class FloorTracker:
    """The floor across frames, in the map frame (``known``: (normal pointing down, offset)).

    A frame that shows no floor (the camera close to a desk) gets its lowest well-supported plane
    from a table top or a counter, and removing everything below it removes the chairs under it.
    So a frame's plane more than ``floor_jump`` above the known floor, or tilted more than
    ``floor_max_turn`` from it, is replaced by the known floor; a plane at about its height (or
    lower) updates it (normal: running mean; offset: the newest fit), which lets it follow pose
    drift. Without a pose each frame stands alone."""

    def __init__(self) -> None:
        self.known: tuple[np.ndarray, float] | None = None
        self.refused: tuple[np.ndarray, int] | None = None  # last fit refused for its tilt, how many in a row

    def update(self, plane: tuple[np.ndarray, float] | None, pose: np.ndarray | None,
               cfg) -> tuple[np.ndarray, float] | None:
        """The floor for this frame (camera frame) given its fit ``plane`` (camera frame or None)."""
        if not finite_pose(pose):
            return plane
        R, t = np.asarray(pose[:3, :3], dtype=float), np.asarray(pose[:3, 3], dtype=float)
        known = self.known
        if plane is not None:
            n_w = R @ plane[0]
            c_w = plane[1] + float(n_w @ t)  # n_w . p_world = c_w on the plane, n_w pointing down
            # compared by the camera's height above each plane (n . p < c above it), which also
            # ranks two planes of slightly different tilt sensibly
            higher = known is not None and c_w - n_w @ t <= known[1] - known[0] @ t - cfg.floor_jump
            cos_turn = np.cos(np.radians(cfg.floor_max_turn))
            tilted = known is not None and n_w @ known[0] <= cos_turn
            if tilted and not higher:
                # the known floor may itself be a tilted first fit: fits that agree with each
                # other but not with it, floor_reset times in a row, replace it
                same = self.refused is not None and n_w @ self.refused[0] > cos_turn
                self.refused = (n_w, (self.refused[1] + 1) if same else 1)
                if self.refused[1] >= cfg.floor_reset:
                    known, tilted, self.refused = None, False, None
            if not higher and not tilted:
                self.refused = None
                if known is not None:
                    # the normal is a running mean (one tilted fit cannot turn the floor); the
                    # offset follows the newest fit, through the same point of it
                    m = 0.9 * known[0] + 0.1 * n_w
                    m /= np.linalg.norm(m)
                    on = R @ (plane[0] * plane[1]) + t  # the fit's point nearest the camera
                    n_w, c_w = m, float(m @ on)
                self.known = (n_w, c_w)
                return R.T @ n_w, float(c_w - n_w @ t)
        if known is None:
            return None
        return R.T @ known[0], float(known[1] - known[0] @ t)
