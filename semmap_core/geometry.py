"""Geometry shared by every stage: back-projection, rigid transforms, projection, box overlaps."""
from __future__ import annotations

import math

import numpy as np

from .frame import Intrinsics


def backproject(depth: np.ndarray, intr: Intrinsics, box: np.ndarray | None = None,
                max_range: float | None = None, stride: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Camera-frame points of the valid depth pixels, optionally only inside an xyxy ``box``.

    Returns ``(points (N, 3) float32, pixel_index (N,) flat indices into the full image)``.
    A pixel is inside ``[x0, x1) x [y0, y1)`` after rounding the box outwards to whole pixels.
    ``stride`` > 1 takes every stride-th pixel of every stride-th row, starting at the box corner.
    """
    h, w = depth.shape
    x0, y0, x1, y1 = (0, 0, w, h) if box is None else (int(c) for c in pixel_bounds(box, w, h))
    stride = max(1, int(stride))
    sub = depth[y0:y1:stride, x0:x1:stride]
    valid = sub > 0
    if max_range is not None:
        valid &= sub <= max_range
    vs, us = np.nonzero(valid)
    z = sub[vs, us].astype(np.float32)
    us = us * stride + x0
    vs = vs * stride + y0
    x = (us - intr.cx) / intr.fx * z
    y = (vs - intr.cy) / intr.fy * z
    pts = np.stack([x, y, z], axis=1).astype(np.float32)
    return pts, vs * w + us


def pixel_bounds(box: np.ndarray, w: int, h: int) -> np.ndarray:
    """Whole-pixel bounds (x0, y0, x1, y1) int64 of an xyxy box in a w x h image, rounded outwards
    and clipped: pixel (u, v) is inside when x0 <= u < x1 and y0 <= v < y1."""
    x0, y0, x1, y1 = (float(v) for v in box[:4])  # scalars: np.clip on 4 values cost ~13 us a call
    if not all(map(math.isfinite, (x0, y0, x1, y1))):
        return np.zeros(4, dtype=np.int64)  # no pixels
    return np.array([min(max(math.floor(x0), 0), w), min(max(math.floor(y0), 0), h),
                     min(max(math.ceil(x1), 0), w), min(max(math.ceil(y1), 0), h)], dtype=np.int64)


_VOXEL_OFF = 1 << 20  # keys pack three 21-bit voxel indices: +-1,048,576 voxels (+-52 km at 5 cm)


def voxel_keys(points: np.ndarray, leaf: float) -> np.ndarray:
    """One int64 key per point for its origin-anchored voxel of size ``leaf`` (equal keys = same
    voxel; ``voxel_indices`` inverts it)."""
    k = np.floor(np.asarray(points, dtype=np.float64).reshape(-1, 3) / leaf).astype(np.int64) + _VOXEL_OFF
    return (k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2]


def voxel_indices(keys: np.ndarray) -> np.ndarray:
    """(M, 3) integer voxel indices of ``voxel_keys`` keys."""
    m = (1 << 21) - 1
    return np.stack([(keys >> 42) & m, (keys >> 21) & m, keys & m], axis=1) - _VOXEL_OFF


def voxel_grid(cols: np.ndarray, leaf: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """PCL VoxelGrid of finite points given as C-contiguous float32 columns (3, N): voxel (i, j, k) =
    floor(p * (1 / leaf)) in float32, anchored at the origin. Returns ``(centroids (M, 3) float32 in
    PCL order, counts (M,), point_voxel (N,))``: each point's voxel (an index into the centroids)."""
    from .kernels import common as kc  # here, not at the top: geometry is imported where numba is not

    keys = kc.pcl_voxel_keys(cols, leaf)
    if len(keys) < cols.shape[1]:  # absurd extents for the leaf: rank the (k, j, i) rows instead
        floors = np.floor(cols * (np.float32(1.0) / np.float32(leaf))).astype(np.float64)
        keys = np.unique(floors[::-1].T, axis=0, return_inverse=True)[1].ravel().astype(np.int64)
    return kc.voxels_of_keys(keys, cols)


def voxel_centroids(points: np.ndarray, leaf: float) -> np.ndarray:
    """``voxel_grid``'s centroids (float32, PCL order) of (N, 3) points; non-finite points are ignored
    (as PCL does)."""
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    finite = np.isfinite(pts)
    if not finite.all():
        pts = pts[finite.all(axis=1)]
    if not len(pts):
        return np.zeros((0, 3), dtype=np.float32)
    return np.asarray(voxel_grid(np.ascontiguousarray(pts.T), leaf)[0], dtype=np.float32)


def transform_points(T: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 rigid transform to (N, 3) points."""
    pts = np.asarray(pts)
    return pts @ T[:3, :3].T + T[:3, 3]


def invert_pose(T: np.ndarray) -> np.ndarray:
    """Inverse of a rigid 4x4 transform."""
    R = T[:3, :3]
    out = np.eye(4)
    out[:3, :3] = R.T
    out[:3, 3] = -R.T @ T[:3, 3]
    return out


def project(points_cam: np.ndarray, intr: Intrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N, 2) of camera-frame points and their depth z (N,)."""
    z = points_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = points_cam[:, 0] / z * intr.fx + intr.cx
        v = points_cam[:, 1] / z * intr.fy + intr.cy
    return np.stack([u, v], axis=1), z


def finite_pose(T: np.ndarray | None) -> bool:
    """A pose is given and all its entries are finite (the floor and wall trackers' test; the
    object map also asks for a rigid one, ``is_rigid``)."""
    return T is not None and bool(np.all(np.isfinite(T)))


_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])


def is_rigid(T: np.ndarray, tol: float = 1e-4) -> bool:
    """True if T is a finite 4x4 rigid transform (orthonormal rotation, det +1, last row 0 0 0 1)."""
    T = np.asarray(T, dtype=float)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        return False
    R = T[:3, :3]
    eye = np.eye(3)
    # np.allclose(a, b, atol=tol) written out (its own overhead was most of this check's time)
    return bool(np.all(np.abs(R @ R.T - eye) <= tol + 1e-5 * eye) and abs(np.linalg.det(R) - 1.0) < tol
                and np.all(np.abs(T[3] - _LAST_ROW) <= tol + 1e-5 * _LAST_ROW))


def quaternion_to_matrix(qx: float, qy: float, qz: float, qw: float) -> np.ndarray:
    """3x3 rotation of a unit quaternion (x, y, z, w order as in TUM and ROS)."""
    q = np.array([qw, qx, qy, qz], dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-12:
        raise ValueError("quaternion has zero or non-finite norm")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def intersection_xyxy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise intersection areas (N, M) of xyxy boxes."""
    a = np.asarray(a, dtype=float).reshape(-1, 4)
    b = np.asarray(b, dtype=float).reshape(-1, 4)
    ix0 = np.maximum(a[:, None, 0], b[None, :, 0])
    iy0 = np.maximum(a[:, None, 1], b[None, :, 1])
    ix1 = np.minimum(a[:, None, 2], b[None, :, 2])
    iy1 = np.minimum(a[:, None, 3], b[None, :, 3])
    return np.maximum(ix1 - ix0, 0.0) * np.maximum(iy1 - iy0, 0.0)


def iou_xyxy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Pairwise IoU (N, M) of xyxy boxes, with no +1 in widths."""
    a = np.asarray(a, dtype=float).reshape(-1, 4)
    b = np.asarray(b, dtype=float).reshape(-1, 4)
    inter = intersection_xyxy(a, b)
    area_a = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    area_b = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    union = area_a[:, None] + area_b[None, :] - inter
    ok = union > 0  # a safe divisor rather than np.errstate (~5 us a call)
    return np.where(ok, inter / np.where(ok, union, 1.0), 0.0)


def iou_pair(a, b) -> float:
    """``iou_xyxy`` of one pair of boxes, in scalars (no array set-up: for per-detection loops)."""
    inter = max(0.0, min(a[2], b[2]) - max(a[0], b[0])) * max(0.0, min(a[3], b[3]) - max(a[1], b[1]))
    union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter
    return float(inter / union) if union > 0 else 0.0


def iou_of_sizes(size_a: np.ndarray, size_b: np.ndarray) -> np.ndarray:
    """3D IoU of axis-aligned boxes placed at the same centre (the main paper's "detection box
    shifted to the object's position"): only the extents matter. Broadcasts over leading axes."""
    a = np.asarray(size_a, dtype=float)
    b = np.asarray(size_b, dtype=float)
    inter = np.prod(np.minimum(a, b), axis=-1)
    union = np.prod(a, axis=-1) + np.prod(b, axis=-1) - inter
    ok = union > 0  # (a safe divisor rather than np.errstate, whose context costs ~5 us a call)
    return np.where(ok, inter / np.where(ok, union, 1.0), 0.0)


def overlap_aabb(min_a: np.ndarray, max_a: np.ndarray, min_b: np.ndarray, max_b: np.ndarray) -> np.ndarray:
    """Volume of the intersection of axis-aligned boxes given by their corners (xyz on the last
    axis), broadcast over the leading axes."""
    return np.prod(np.maximum(np.minimum(max_a, max_b) - np.maximum(min_a, min_b), 0.0), axis=-1)


def iou_aabb(min_a: np.ndarray, max_a: np.ndarray, min_b: np.ndarray, max_b: np.ndarray) -> np.ndarray:
    """3D IoU of axis-aligned boxes given by their corners (xyz on the last axis), broadcast over
    the leading axes (0 where both boxes are empty)."""
    inter = overlap_aabb(min_a, max_a, min_b, max_b)
    union = np.prod(max_a - min_a, axis=-1) + np.prod(max_b - min_b, axis=-1) - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)
