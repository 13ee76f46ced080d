"""The over-segmentation merge's label image (Nakajima & Saito eq. 6): map objects' stored points
splatted at about 1/8 resolution into a z-buffer, hidden pixels dropped."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from ..frame import Frame
from ..geometry import invert_pose, transform_points
from ..kernels import mapping as mk

# Label image width: eq. 6 is a ratio of pixel counts, which needs no full-resolution render.
RENDER_WIDTH = 80
# Points rendered per object at most: at 80 label pixels across a few hundred cover any footprint.
RENDER_MAX_POINTS = 250
# Largest splat half-width (label pixels) of one stored point.
MAX_SPLAT = 3
# The 8 corners of a box as selectors of its 3 edges (x, y, z).
_CORNER_SEL = np.array([[sx, sy, sz] for sx in (0, 1) for sy in (0, 1) for sz in (0, 1)], dtype=np.float64)


def scale(intr: Any) -> int:
    """Down-scaling factor k of the label image (label pixel = k x k image pixels)."""
    return max(1, int(np.ceil(intr.width / RENDER_WIDTH)))


def object_points(obj: Any, voxel_size: float, cache: dict) -> tuple[np.ndarray, float]:
    """Map-frame points to splat for one object and their splat half-size in metres; ``cache``
    keeps them per object id until the map replaces the points array (it never edits one)."""
    pts = getattr(obj, "points", None)
    if pts is not None and len(pts):
        c = cache.get(int(obj.id))
        if c is not None and c[0] is pts:
            return c[1], c[2]
        pw = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
        leaf = voxel_size
        if len(pw) > RENDER_MAX_POINTS:
            # Thin by a coarser voxel grid (one point per occupied coarse cell, splatted at the
            # coarse cell's size): unlike an even stride it keeps the footprint gap-free, and
            # eq. 6 is a ratio of pixel counts that a uniform coarsening barely moves.
            pw = np.ascontiguousarray(pw)
            for factor in (2, 3, 4, 6, 8):
                leaf = factor * voxel_size
                first = mk.first_in_voxels(pw, float(leaf))
                if len(first) <= RENDER_MAX_POINTS:
                    break
            pw = pw[first]
        cache[int(obj.id)] = (pts, pw, 0.5 * leaf)
        return pw, 0.5 * leaf
    # No stored points: the box's footprint, as a grid of points over its volume.
    pos = np.asarray(obj.position, dtype=np.float64)
    size = np.maximum(np.asarray(obj.size, dtype=np.float64), 1e-3)
    n = np.clip(np.ceil(size / max(voxel_size, 1e-3)), 2, 8).astype(int)
    axes = [np.linspace(pos[i] - size[i] / 2, pos[i] + size[i] / 2, n[i]) for i in range(3)]
    pw = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
    return pw, 0.5 * float(np.max(size / (n - 1)))


def render(objects: Sequence[Any], frame: Frame, voxel_size: float, cache: dict) -> tuple[np.ndarray, int]:
    """Label image of the static objects seen from ``frame``'s pose: (h, w) int64 object ids,
    -1 where no object; and the down-scaling factor k (label pixel = k x k image pixels)."""
    intr = frame.intrinsics
    k = scale(intr)
    w, h = int(np.ceil(intr.width / k)), int(np.ceil(intr.height / k))
    labels = np.full(h * w, -1, dtype=np.int64)
    if frame.world_from_camera is None:
        return labels.reshape(h, w), k
    world, halves, oids = [], [], []
    for obj in objects:
        if getattr(obj, "dynamic", False):
            continue
        pw, half_m = object_points(obj, voxel_size, cache)
        world.append(pw)
        halves.append(half_m)
        oids.append(int(obj.id))
    if not world:
        return labels.reshape(h, w), k
    n_pts = [len(pw) for pw in world]
    cam_from_world = invert_pose(np.asarray(frame.world_from_camera, dtype=np.float64))
    pc = transform_points(cam_from_world, np.concatenate(world))
    half_m = np.repeat(np.array(halves), n_pts)
    owner = np.repeat(np.array(oids, dtype=np.int64), n_pts)
    z = pc[:, 2]
    front = z > 0.05
    if not front.all():
        pc, z, half_m, owner = pc[front], z[front], half_m[front], owner[front]
    fx, fy, cx, cy = intr.fx / k, intr.fy / k, intr.cx / k, intr.cy / k
    u = np.floor(pc[:, 0] / z * fx + cx).astype(np.int64)
    v = np.floor(pc[:, 1] / z * fy + cy).astype(np.int64)
    half = np.clip(np.rint(half_m * fx / z - 0.5), 0, MAX_SPLAT).astype(np.int64)
    on = (u >= -half) & (u < w + half) & (v >= -half) & (v < h + half)
    u, v, z, half, owner = u[on], v[on], z[on], half[on], owner[on]
    if not len(u):
        return labels.reshape(h, w), k
    # Splats (at this resolution nearly all half-widths are 0 or 1) into a z-buffer: the nearest
    # splat of each label pixel wins (ties between objects are rare and either answer is
    # right); compiled (kernels.mapping.splat_labels)
    labels, zbuf = mk.splat_labels(u, v, np.ascontiguousarray(z, dtype=np.float64), half, owner, w, h)
    # Hidden behind something the map does not hold (the measured depth at the label pixel's
    # centre is nearer than the object by more than 3 voxels).
    px_idx = np.flatnonzero(labels >= 0)
    depth = np.asarray(frame.depth)
    py = np.minimum((px_idx // w) * k + k // 2, depth.shape[0] - 1)
    px = np.minimum((px_idx % w) * k + k // 2, depth.shape[1] - 1)
    measured = depth[py, px]
    hidden = (measured > 0) & (zbuf[px_idx] > measured + 3.0 * voxel_size)
    labels[px_idx[hidden]] = -1
    return labels.reshape(h, w), k


def box_bounds(objects: Sequence[Any], voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) lo and hi of each object's box grown by one voxel. With the default
    ``association.box_rule`` "evidence" the box is the bounds of the stored points (voxel
    centres) to within half a voxel; this only preselects what to render, so the box is
    used rather than a min / max over every object's points in every frame."""
    pos = np.array([o.position for o in objects], dtype=np.float64).reshape(-1, 3)
    half = np.array([o.size for o in objects], dtype=np.float64).reshape(-1, 3) / 2 + voxel_size
    return pos - half, pos + half


def projected_bounds(objects: Sequence[Any], frame: Frame, voxel_size: float) -> np.ndarray:
    """(N, 4) xyxy image bounds of each object's grown box (``box_bounds``); the whole image
    plane (infinite) when part of it is behind the camera."""
    T = np.asarray(frame.world_from_camera, dtype=np.float64)
    R, t = T[:3, :3].T, -(T[:3, :3].T @ T[:3, 3])  # camera_from_world
    intr = frame.intrinsics
    lo, hi = box_bounds(objects, voxel_size)
    # Camera coordinates of the 8 corners: R (lo + s (hi - lo)) + t for the selectors s.
    base = lo @ R.T + t  # (N, 3)
    ext = (hi - lo)[:, :, None] * R.T[None]  # (N, 3 axes, 3 coords): each axis' edge vector
    cc = base[:, None, :] + np.einsum("sa,nac->nsc", _CORNER_SEL, ext)  # (N, 8, 3)
    z = cc[..., 2]
    behind = (z <= 0.05).any(1)
    zz = np.where(z > 0.05, z, 1.0)
    u = cc[..., 0] / zz * intr.fx + intr.cx
    v = cc[..., 1] / zz * intr.fy + intr.cy
    out = np.stack([u.min(1), v.min(1), u.max(1), v.max(1)], axis=1)
    out[behind] = [-np.inf, -np.inf, np.inf, np.inf]
    return out
