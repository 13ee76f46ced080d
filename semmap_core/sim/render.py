"""Headless RGB-D rendering of a ``Scene`` with Open3D's ``RaycastingScene``.

The static geometry is one mesh in one raycasting scene built once. Objects that move, appear
or disappear are put into a small second scene each frame and only the rays inside their
projected boxes are cast against it; the nearer hit wins.

Rays are built as K^-1 [u, v, 1] rotated into the world, i.e. with camera-frame z = 1. Open3D
returns ``t_hit`` in units of the direction's length, so ``t_hit`` is the depth z directly (with
unit directions, as ``create_rays_pinhole`` gives, it would be the distance along the ray).
"""
from __future__ import annotations

import numpy as np
import open3d as o3d

from ..frame import Intrinsics
from .scene import Scene, box_triangles, part_id

# Kinect v1 axial noise model (Nguyen, Izadi, Lovell 2012): sigma(z) = 1.2 mm + 1.9 mm (z - 0.4 m)^2.
NOISE_A, NOISE_B = 0.0012, 0.0019
MIN_RANGE = 0.3
GRAZING_COS = 0.1  # surfaces seen this obliquely return no depth (as on real sensors)
HOLE_RATE = 0.01  # random invalid pixels
LIGHT = np.array([0.3, 0.5, 1.0]) / np.linalg.norm([0.3, 0.5, 1.0])
POOL_PAD = 48


class Renderer:
    def __init__(self, scene: Scene, intr: Intrinsics, seed: int, noise: bool = True):
        self.scene, self.intr, self.noise = scene, intr, noise
        h, w = intr.height, intr.width
        u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        self.dirs_cam = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], -1).reshape(-1, 3)
        self.inv_len = (1.0 / np.linalg.norm(self.dirs_cam, axis=1)).astype(np.float32)
        self._build_static()
        # Noise pools, cropped at a random offset per frame: cheap and deterministic per seed.
        rng = np.random.default_rng([seed, 99])
        ph, pw = h + POOL_PAD, w + POOL_PAD
        self.depth_pool = rng.standard_normal((ph, pw), dtype=np.float32)
        self.colour_pool = rng.normal(0.0, 3.0, (ph, pw, 3)).astype(np.float32)
        self.hole_pool = rng.random((ph, pw), dtype=np.float32) < HOLE_RATE

    # ---- geometry ------------------------------------------------------------------------
    def _mesh(self, objects, t: float, with_background: bool):
        """Vertices, triangles and per-triangle (object id, part id, albedo, kind) lookups."""
        boxes, obj, part, alb, kind = [], [], [], [], []
        if with_background and len(self.scene.background):
            bg = self.scene.background
            boxes.append(bg)
            obj.append(np.zeros(len(bg), int))
            part.append(np.zeros(len(bg), int))
            alb.append(self.scene.background_albedo)
            kind.append(self.scene.background_kind)
        for o in objects:
            wb = o.world_boxes(t)
            boxes.append(wb)
            obj.append(np.full(len(wb), o.id))
            part.append(np.array([part_id(o.id, int(k)) for k in o.box_part]))
            alb.append(np.repeat(o.albedo[None], len(wb), 0))
            kind.append(np.zeros(len(wb), int))
        if not boxes:
            return None
        boxes = np.concatenate(boxes)
        v, f = box_triangles(boxes)
        rep = lambda a: np.repeat(np.concatenate(a), 12, axis=0)  # noqa: E731 - 12 triangles per box
        return v.astype(np.float32), f.astype(np.uint32), rep(obj).astype(np.int32), rep(part).astype(np.int32), \
            rep(alb).astype(np.float32), rep(kind).astype(np.int8)

    def _epoch(self, t: float) -> tuple:
        """State of the semi-static objects (alive, moved yet) — constant between their events."""
        return tuple((o.alive(t), o.moved_at is not None and t >= o.moved_at) for o in self.semi_static)

    def _build_static(self) -> None:
        # Semi-static objects change only at their event times, so the static scene is rebuilt
        # once per "epoch" (three in a scene with one removal and one move), never per frame.
        self.semi_static = [o for o in self.scene.objects if o.changes and not o.dynamic]
        self.changing = [o for o in self.scene.objects if o.dynamic]
        self._static_cache: dict[tuple, tuple] = {}

    def _static_for(self, t: float) -> tuple:
        key = self._epoch(t)
        if key not in self._static_cache:
            objs = [o for o in self.scene.objects if not o.dynamic and o.alive(t)]
            v, f, obj, part, alb, kind = self._mesh(objs, t, True)
            rc = o3d.t.geometry.RaycastingScene()
            rc.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
            if len(self._static_cache) >= 4:
                self._static_cache.pop(next(iter(self._static_cache)))
            self._static_cache[key] = (rc, obj, part, alb * _lambert(v, f)[:, None] * 255.0, kind)
        return self._static_cache[key]

    # ---- rendering -----------------------------------------------------------------------
    def render(self, T: np.ndarray, t: float, rng: np.random.Generator):
        """RGB uint8, depth float32 (0 = invalid), instance and part images for pose T at time t."""
        h, w = self.intr.height, self.intr.width
        R, origin = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        # R @ d for every ray with einsum, not ``@``: a threaded BLAS sgemm on an (N, 3) x (3, 3)
        # product was 8x slower than einsum here when the cores are shared.
        rays = np.empty((len(self.dirs_cam), 6), np.float32)
        rays[:, :3] = origin
        dirs = rays[:, 3:]
        np.einsum("ij,kj->ik", self.dirs_cam, R, out=dirs)
        scene, s_obj, s_part, s_col, s_kind = self._static_for(t)
        hit = scene.cast_rays(o3d.core.Tensor(rays))
        z = hit["t_hit"].numpy().copy()
        prim = hit["primitive_ids"].numpy().astype(np.int64)
        normal = hit["primitive_normals"].numpy().copy()
        valid = np.isfinite(z)
        prim[~valid] = 0
        # np.take: several times faster than fancy indexing for these gathers.
        obj, part = np.take(s_obj, prim), np.take(s_part, prim)
        col, kind = np.take(s_col, prim, axis=0), np.take(s_kind, prim)
        self._cast_changing(T, t, rays, z, normal, obj, part, col, kind)
        valid = np.isfinite(z)
        obj[~valid] = 0
        part[~valid] = 0

        # Colour: per-triangle albedo x (ambient + sun), here x (0.75 + head light), and a floor
        # checker so that visual odometry finds texture.
        ndot = (normal[:, 0] * dirs[:, 0] + normal[:, 1] * dirs[:, 1] + normal[:, 2] * dirs[:, 2]) * self.inv_len
        cos_view = np.abs(ndot)
        shade = 0.75 + 0.3 * cos_view
        floor = (kind == 1) & valid
        fl = np.flatnonzero(floor)
        if len(fl):
            zf = z[fl]
            px = origin[0] + np.take(dirs[:, 0], fl) * zf
            py = origin[1] + np.take(dirs[:, 1], fl) * zf
            checker = ((np.floor(px * 2.0) + np.floor(py * 2.0)) % 2).astype(np.float32)  # 0.5 m tiles
            shade[fl] *= 0.82 + 0.18 * checker
        col *= shade[:, None]
        col[~valid] = 0.0
        depth = np.where(valid, z, 0.0).astype(np.float32)
        depth[valid & (cos_view < GRAZING_COS)] = 0.0

        rgb = col.reshape(h, w, 3)
        depth = depth.reshape(h, w)
        if self.noise:
            dy, dx = rng.integers(0, POOL_PAD, 2)
            rgb = rgb + self.colour_pool[dy:dy + h, dx:dx + w]
            sigma = NOISE_A + NOISE_B * (depth - 0.4) ** 2
            depth = np.where(depth > 0, depth + sigma * self.depth_pool[dy:dy + h, dx:dx + w], 0.0)
            dy2, dx2 = rng.integers(0, POOL_PAD, 2)
            depth[self.hole_pool[dy2:dy2 + h, dx2:dx2 + w]] = 0.0
        depth[(depth < MIN_RANGE) | (depth > self.scene.max_range)] = 0.0
        rgb = np.clip(rgb, 0, 255).astype(np.uint8)
        return rgb, depth.astype(np.float32), obj.reshape(h, w), part.reshape(h, w)

    def _cast_changing(self, T, t, rays, z, normal, obj, part, col, kind) -> None:
        """Cast the rays inside the projected boxes of the moving objects; keep the nearer hits."""
        alive = [o for o in self.changing if o.alive(t)]
        if not alive:
            return
        h, w = self.intr.height, self.intr.width
        cam_from_world = np.linalg.inv(T)
        mask = np.zeros((h, w), bool)
        for o in alive:  # one rectangle per object: far fewer rays than their union's bounding box
            lo = o.position_at(t) + o.local_center - o.local_size / 2
            corners = lo + o.local_size * np.array([[x, y, q] for x in (0, 1) for y in (0, 1) for q in (0, 1)])
            pc = corners @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
            if (pc[:, 2] <= 0.05).all():
                continue
            if (pc[:, 2] <= 0.05).any():  # reaches behind the camera: cast everything
                mask[:] = True
                break
            uv = pc[:, :2] / pc[:, 2:3] * [self.intr.fx, self.intr.fy] + [self.intr.cx, self.intr.cy]
            x0, y0 = np.clip(np.floor(uv.min(0)).astype(int), 0, [w, h])
            x1, y1 = np.clip(np.ceil(uv.max(0)).astype(int) + 1, 0, [w, h])
            mask[y0:y1, x0:x1] = True
        idx = np.flatnonzero(mask)
        if not len(idx):
            return
        v, f, d_obj, d_part, d_alb, d_kind = self._mesh(alive, t, False)
        d_col = d_alb * _lambert(v, f)[:, None] * 255.0
        dyn = o3d.t.geometry.RaycastingScene()
        dyn.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
        hit = dyn.cast_rays(o3d.core.Tensor(rays[idx]))
        tz = hit["t_hit"].numpy()
        nearer = np.isfinite(tz) & ~(tz >= z[idx])
        sel = idx[nearer]
        if not len(sel):
            return
        prim = hit["primitive_ids"].numpy()[nearer].astype(np.int64)
        z[sel] = tz[nearer]
        normal[sel] = hit["primitive_normals"].numpy()[nearer]
        obj[sel], part[sel], col[sel], kind[sel] = d_obj[prim], d_part[prim], d_col[prim], d_kind[prim]


def _lambert(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Ambient + sun term per triangle from its outward normal (boxes are wound outwards)."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    return (0.3 + 0.4 * np.clip(n @ LIGHT, 0, None)).astype(np.float32)
