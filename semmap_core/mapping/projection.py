"""Projections the map stages share: 3D boxes into the image, depth windows, a box's near side."""
from __future__ import annotations

import numpy as np

from ..kernels import mapping as mk

# Box corner signs, for the projected 2D box of an object's 3D box.
CORNERS = np.array([[sx, sy, sz] for sx in (-0.5, 0.5) for sy in (-0.5, 0.5) for sz in (-0.5, 0.5)])


def projected_boxes(P: np.ndarray, S: np.ndarray, R: np.ndarray, cam: np.ndarray, intr) -> np.ndarray:
    """(N, 4) image boxes (x0, y0, x1, y1) of the 3D boxes (centres P, sizes S), not clipped; a
    corner behind the camera projects far out (the box counts as cut off)."""
    cc = ((P[:, None, :] + S[:, None, :] * CORNERS[None]) - cam) @ R
    z = np.maximum(cc[..., 2], 1e-3)
    cu = cc[..., 0] / z * intr.fx + intr.cx
    cv = cc[..., 1] / z * intr.fy + intr.cy
    return np.stack([cu.min(1), cv.min(1), cu.max(1), cv.max(1)], axis=1)


def depth_at(depth: np.ndarray, u: np.ndarray, v: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray]:
    """Median of the valid depth in the (2 half + 1)^2 window at each pixel (u, v), and whether the
    window had any (a window is robust to single invalid or edge pixels, one pixel is not)."""
    return mk.window_medians(np.asarray(depth), np.asarray(u).astype(np.int64), np.asarray(v).astype(np.int64),
                             int(half))


def near_side(pc: np.ndarray, dist: np.ndarray, S: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Depth of each box's near side along the viewing ray to its centre (camera-frame centres
    ``pc`` at ``dist``, map-frame sizes ``S``): the centre depth minus the box's half-extent in the
    ray direction, so that a large object seen face-on is not taken for an occluded one."""
    ray = pc / dist[:, None]
    half = 0.5 * (np.abs(ray @ R.T) * S).sum(1)
    return pc[:, 2] - half * pc[:, 2] / dist
