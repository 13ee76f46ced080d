"""Walls: large vertical planes found in the depth image and kept in the map frame.

Why (not in the paper): furniture stands against walls. In a detection's box the wall behind a
fridge, a couch or a table is a few centimetres from the object's back, so single linkage at the
paper's 0.1 m tolerance joins the two, and the object's segment (and then its map box) carries a
slab of wall: on sim://office that moved boxes 0.1-0.3 m off their objects and made false
objects of wall patches. A wall is one plane across much of the image, so, like the floor, it
is found once per frame on a sparse grid of the depth image; ``Segmenter`` removes the points of
a thin slab around each known wall from every box before clustering.

What makes a plane a wall and not a fridge's front or a stack of boxes: it is vertical (its
normal is perpendicular to the floor's), wide and tall, nothing is seen behind it (around a
fridge or a box stack the wall behind them shows), and the camera is never behind it (a rack's
front, seen from its aisle, is seen from the next aisle from behind).
"""
from __future__ import annotations

import numpy as np

from .kernels import segmentation as ks
from .geometry import finite_pose, transform_points


def fit_walls(points: np.ndarray, down: np.ndarray, heights: np.ndarray, distance: float, min_fraction: float,
              min_width: float, min_height: float, max_walls: int = 2, iterations: int = 64,
              seed: int = 0) -> list[tuple[np.ndarray, float]]:
    """Walls among ``points`` (N, 3, camera frame, the camera at the origin): a list of ``(n, c)``
    with unit normal ``n`` perpendicular to ``down`` and pointing away from the camera, so the
    plane is n . p = c with c > 0 and the camera's side is n . p < c.

    ``heights`` are the points' heights above the floor (the floor's own points should be left
    out by the caller). RANSAC on pairs of points (two points and the vertical give a vertical
    plane), the best-supported plane refitted to its inliers (least-variance horizontal
    direction); it is a wall when its inliers are at least ``min_fraction`` of the points, span
    ``min_width`` along the floor and ``min_height`` up, and fewer than a tenth as many points lie
    behind it (within its span). Its inliers are then removed and the next wall sought."""
    P = np.asarray(points, dtype=np.float64)
    H = np.asarray(heights, dtype=np.float64)
    down = np.asarray(down, dtype=np.float64)
    n_all = len(P)
    rng = np.random.default_rng(seed)
    walls: list[tuple[np.ndarray, float]] = []
    for _ in range(max_walls):
        if len(P) < max(20, min_fraction * n_all):
            break
        pair = rng.integers(0, len(P), size=(iterations, 2))
        d = P[pair[:, 1]] - P[pair[:, 0]]
        d -= (d @ down)[:, None] * down[None, :]  # horizontal part of the pair's offset
        nrm = np.cross(d, down)
        ln = np.linalg.norm(nrm, axis=1)
        ok = ln > 0.2  # points at least 0.2 m apart horizontally: a well-defined direction
        if not ok.any():
            break
        nrm = nrm[ok] / ln[ok, None]
        c = (nrm * P[pair[ok, 0]]).sum(axis=1)
        _, support = ks.plane_counts(P, np.ascontiguousarray(nrm), np.ascontiguousarray(c), float(distance))
        k = int(np.argmax(support))
        if support[k] < min_fraction * n_all:
            break
        n, off = nrm[k], float(c[k])
        for _ in range(2):  # refit: the normal across the inliers' main horizontal direction
            inl = P[np.abs(P @ n - off) < distance]
            flat = inl - (inl @ down)[:, None] * down[None, :]
            mu = flat.mean(axis=0)
            _, _, vt = np.linalg.svd(flat - mu, full_matrices=False)
            n = np.cross(vt[0], down)  # vt[0]: the inliers' main horizontal direction, along the wall
            n /= np.linalg.norm(n)
            off = float(n @ mu)
        if off < 0:
            n, off = -n, -off
        dist = P @ n - off
        on = np.abs(dist) < distance
        ta = P @ np.cross(n, down)  # position along the wall
        t_lo, t_hi = np.percentile(ta[on], [2, 98]) if on.any() else (0.0, 0.0)
        h_lo, h_hi = np.percentile(H[on], [2, 98]) if on.any() else (0.0, 0.0)
        behind = np.count_nonzero((dist > 2 * distance) & (ta >= t_lo) & (ta <= t_hi))
        is_wall = (on.sum() >= min_fraction * n_all and t_hi - t_lo >= min_width and h_hi - h_lo >= min_height
                   and behind < 0.1 * on.sum())
        if is_wall:
            walls.append((n, off))
        P, H = P[~on], H[~on]  # a refused plane's points are not a wall's either
    return walls


class WallTracker:
    """The walls seen so far, in the map frame: ``[n_w, c_w, hits, refuted]`` with n_w . p = c_w and
    the camera's side n_w . p < c_w.

    A frame's wall joins a known one when their normals are within ``_SAME_DEG`` (either way round)
    and the fit's near point lies within ``_SAME_OFFSET`` of the known plane; the normal is then a running mean and the offset the
    newest fit's. Walls seen in at least ``confirm`` fits are returned for every frame, including
    frames that do not show them whole (a wall seen at a grazing angle is hard to fit, and its slab
    is as much in the way). A wall bounds the space the camera moves in and sees: a plane that the
    camera has been behind (more than ``_BEHIND``), that was fitted from its other side, or that
    a later frame shows things behind (``_BEHIND`` beyond it, at least ``_BEHIND_FRACTION`` of that
    frame's samples) is the face of something standing in the room (a rack seen from its aisle, a
    stack of boxes seen up close) and is never used again (``refuted``)."""

    _SAME_DEG = 5.0
    _SAME_OFFSET = 0.1
    _BEHIND = 0.3
    _BEHIND_FRACTION = 0.02

    def __init__(self, confirm: int = 2, max_walls: int = 64) -> None:
        self.confirm = int(confirm)
        self.max_walls = int(max_walls)
        self.walls: list[list] = []  # [n_w (3,), c_w, hits, refuted]

    def update(self, fits: list[tuple[np.ndarray, float]], pose: np.ndarray | None,
               points: np.ndarray | None = None) -> np.ndarray:
        """Add this frame's wall ``fits`` (camera frame; ``points``: the samples they were fitted on)
        and return the walls to remove, camera frame, as an (K, 4) array of rows (n, c). Without a
        pose only this frame's fits are returned."""
        if not finite_pose(pose):
            return _rows(fits)
        R, t = np.asarray(pose[:3, :3], dtype=float), np.asarray(pose[:3, 3], dtype=float)
        pw = None if points is None or not len(points) else transform_points(np.asarray(pose, dtype=float), np.asarray(points, dtype=float))
        for w in self.walls:
            if w[3]:
                continue
            if w[0] @ t - w[1] > self._BEHIND:
                w[3] = True  # the camera is behind it
            elif pw is not None and np.count_nonzero(pw @ w[0] - w[1] > self._BEHIND) >= self._BEHIND_FRACTION * len(pw):
                w[3] = True  # things are seen behind it
        cos_same = np.cos(np.radians(self._SAME_DEG))
        for n, c in fits:
            n_w = R @ n
            on = R @ (n * c) + t  # the fit's point nearest the camera, map frame
            for w in self.walls:
                s = 1.0 if n_w @ w[0] > 0 else -1.0
                # by the distance of that point from the known plane (offsets from the map's origin
                # differ by the distance along the wall times the angle between the fits)
                if s * (n_w @ w[0]) > cos_same and abs(w[0] @ on - w[1]) < self._SAME_OFFSET:
                    if s < 0:
                        w[3] = True  # seen from its other side
                    m = 0.9 * w[0] + 0.1 * s * n_w
                    m /= np.linalg.norm(m)
                    w[0], w[1], w[2] = m, float(m @ on), w[2] + 1
                    break
            else:
                if len(self.walls) >= self.max_walls:
                    # full: the oldest plane seen only once makes room (refuted ones stay, so that
                    # they are not learnt again)
                    once = [i for i, w in enumerate(self.walls) if w[2] == 1 and not w[3]]
                    if not once:
                        continue
                    del self.walls[once[0]]
                self.walls.append([n_w, float(n_w @ on), 1, False])
        return _rows([(R.T @ w[0], float(w[1] - w[0] @ t)) for w in self.walls if w[2] >= self.confirm and not w[3]])


def _rows(planes: list[tuple[np.ndarray, float]]) -> np.ndarray:
    if not planes:
        return np.zeros((0, 4))
    return np.array([[*n, c] for n, c in planes], dtype=np.float64)


__all__ = ["fit_walls", "WallTracker"]
