"""Headless RGB-D rendering of a ``Scene`` with Open3D's ``RaycastingScene``.

The static geometry is one mesh in one raycasting scene built once. Objects that move, appear
or disappear are put into a small second scene each frame and only the rays inside their
projected boxes are cast against it; the nearer hit wins. (One scene for both would need a BVH
rebuild every frame, and could break exact static/moving ties differently than "static wins".)

Rays are built as K^-1 [u, v, 1] rotated into the world, i.e. with camera-frame z = 1. Open3D
returns ``t_hit`` in units of the direction's length, so ``t_hit`` is the depth z directly (with
unit directions, as ``create_rays_pinhole`` gives, it would be the distance along the ray).

Speed: the static ``cast_rays`` (Open3D/Embree, ~35 ms CPU for 640x480) is most of a frame and is
left exactly as it is; everything around it avoids (N,3) x (3,3) products, fancy indexing and
fresh full-image temporaries (page faults), and the per-pixel float32 arithmetic is kept
operation for operation, so the frames are bit-identical to the plain formulas
(tests/test_sim_speed_invariance.py).
"""
from __future__ import annotations

import threading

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
CAMERA_MARGIN = 0.05  # m; a moving object this close to the camera makes every ray a candidate
_UNIT_CORNERS = np.array([[x, y, q] for x in (0, 1) for y in (0, 1) for q in (0, 1)], dtype=float)
_BOX_EDGES = [(i, i | b) for i in range(8) for b in (1, 2, 4) if not i & b]  # corners differing in one axis
# Floor shade factor 0.82 + 0.18 checker for checker = 0, 1 (float32, as the per-pixel formula gives).
_CHECKER = np.float32(0.82) + np.float32(0.18) * np.array([0.0, 1.0], np.float32)


class Renderer:
    """Renders frames of one scene at one resolution. ``render`` is serialised by a lock: it
    reuses preallocated ray and scratch buffers (fresh multi-MB temporaries per frame cost as
    much in page faults as the arithmetic)."""

    def __init__(self, scene: Scene, intr: Intrinsics, seed: int, noise: bool = True):
        self.scene, self.intr, self.noise = scene, intr, noise
        h, w = intr.height, intr.width
        # Camera-frame ray directions (x, y, 1): x depends on the column only, y on the row only.
        self.xs = (np.arange(w, dtype=np.float32) - intr.cx) / intr.fx
        self.ys = (np.arange(h, dtype=np.float32) - intr.cy) / intr.fy
        dirs_cam = np.stack(np.broadcast_arrays(self.xs[None, :], self.ys[:, None], np.float32(1.0)), -1).reshape(-1, 3)
        self.inv_len = (1.0 / np.linalg.norm(dirs_cam, axis=1)).astype(np.float32)
        self._max_dir_len = float(1.0 / self.inv_len.min())
        self._build_static()
        # Noise pools, cropped at a random offset per frame: cheap and deterministic per seed.
        rng = np.random.default_rng([seed, 99])
        ph, pw = h + POOL_PAD, w + POOL_PAD
        self.depth_pool = rng.standard_normal((ph, pw), dtype=np.float32)
        self.colour_pool = rng.normal(0.0, 3.0, (ph, pw, 3)).astype(np.float32)
        self.hole_pool = rng.random((ph, pw), dtype=np.float32) < HOLE_RATE
        self._lock = threading.Lock()
        n = h * w
        self._rays = np.empty((n, 6), np.float32)  # interleaved origin + direction, as Open3D wants them
        self._dirs = np.empty((3, n), np.float32)  # the directions again, contiguous per axis for shading
        self._index = np.empty(n, np.intp)
        self._col = np.empty((n, 3), np.float32)
        self._f = np.empty((2, n), np.float32)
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
        turned = []  # (first box row, object) of objects turned by a yaw: their vertices turned below
        for o in objects:
            if o.yaw:
                turned.append((sum(len(b) for b in boxes), o))
                wb = o.boxes.copy()
                wb[:, :3] += o.position_at(t)
            else:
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
        for row, o in turned:
            v[8 * row:8 * (row + len(o.boxes))] = o.turn_vertices(v[8 * row:8 * (row + len(o.boxes))], t)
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
            # One extra row at the end for rays that hit nothing: Open3D's INVALID_ID (2^32 - 1) read
            # as int32 is -1, so it picks this row (background, black, not floor) with no masking.
            col = alb * _lambert(v, f)[:, None] * 255.0
            pad = lambda a: np.concatenate([a, np.zeros((1,) + a.shape[1:], a.dtype)])  # noqa: E731
            self._static_cache[key] = (rc, pad(obj), pad(part), pad(col), pad(kind))
        return self._static_cache[key]

    # ---- rendering -----------------------------------------------------------------------
    def render(self, T: np.ndarray, t: float, rng: np.random.Generator):
        """RGB uint8, depth float32 (0 = invalid), instance and part images for pose T at time t."""
        with self._lock:
            return self._render(T, t, rng)

    def _render(self, T: np.ndarray, t: float, rng: np.random.Generator):
        # Every float32 operation below is the one (and in the order) of the plain formulas in the
        # comments, only done in place / on subsets, so frames stay bit-identical to them
        # (tests/test_sim_speed_invariance.py checks this against a straightforward renderer).
        h, w = self.intr.height, self.intr.width
        R, origin = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
        rays, dirs = self._rays, self._dirs
        for k in range(3):
            rays[:, k] = origin[k]  # column by column: numpy iterates 3-long rows slowly
            # dirs = R @ [x, y, 1] per pixel, as an outer sum of a row and a column term:
            # (x R[k,0] + y R[k,1]) + R[k,2], ~10x cheaper than an (N,3) x (3,3) product.
            d = dirs[k].reshape(h, w)
            np.add(self.xs * R[k, 0], (self.ys * R[k, 1])[:, None], out=d)
            d += R[k, 2]
            rays[:, 3 + k] = dirs[k]
        scene, s_obj, s_part, s_col, s_kind = self._static_for(t)
        hit = scene.cast_rays(o3d.core.Tensor.from_numpy(rays))
        # The result arrays are views that keep Open3D's buffers alive; written in place below.
        z, normal = hit["t_hit"].numpy(), hit["primitive_normals"].numpy()
        idx = self._index
        np.copyto(idx, hit["primitive_ids"].numpy().view(np.int32))  # misses: -1 -> the sentinel row
        # np.take: several times faster than fancy indexing for these gathers ("wrap" takes -1 and
        # writes into ``out`` unbuffered).
        obj, part = np.take(s_obj, idx, mode="wrap"), np.take(s_part, idx, mode="wrap")
        col, kind = np.take(s_col, idx, axis=0, out=self._col, mode="wrap"), np.take(s_kind, idx, mode="wrap")
        self._cast_changing(T, t, rays, z, normal, obj, part, col, kind)
        valid = np.isfinite(z)  # no hit: obj = part = 0 and col = 0 from the sentinel row

        # Colour: per-triangle albedo x (ambient + sun), here x (0.75 + head light), and a floor
        # checker so that visual odometry finds texture.
        # cos_view = |n . d| / |d|;  shade = 0.75 + 0.3 cos_view
        cos_view, shade = self._f
        np.multiply(normal[:, 0], dirs[0], out=cos_view)
        np.multiply(normal[:, 1], dirs[1], out=shade)
        cos_view += shade
        np.multiply(normal[:, 2], dirs[2], out=shade)
        cos_view += shade
        cos_view *= self.inv_len
        np.abs(cos_view, out=cos_view)
        np.multiply(cos_view, np.float32(0.3), out=shade)
        shade += np.float32(0.75)
        fl = np.flatnonzero((kind == 1) & valid)
        if len(fl):
            # checker = (floor(2 px) + floor(2 py)) mod 2 on the floor point (px, py): 0.5 m tiles.
            zf = np.take(z, fl)
            px = np.take(dirs[0], fl)
            px *= zf
            px += origin[0]
            py = np.take(dirs[1], fl)
            py *= zf
            py += origin[1]
            np.multiply(px, np.float32(2.0), out=px)
            np.multiply(py, np.float32(2.0), out=py)
            np.floor(px, out=px)
            np.floor(py, out=py)
            px += py  # small integers, exact in float32: parity via int
            shade[fl] *= _CHECKER[px.astype(np.int32) & 1]
        col *= shade[:, None]
        if not valid.all():
            col[~valid] = 0.0
        # depth = z where valid and not grazing, else 0
        keep = valid & ~(cos_view < GRAZING_COS)
        z0 = np.where(keep, z, np.float32(0.0)).reshape(h, w)

        rgb = col.reshape(h, w, 3)
        if self.noise:
            dy, dx = rng.integers(0, POOL_PAD, 2)
            rgb += self.colour_pool[dy:dy + h, dx:dx + w]
            # depth = z0 + (A + B (z0 - 0.4)^2) n  where z0 > 0, then holes
            depth = np.subtract(z0, np.float32(0.4))
            np.multiply(depth, depth, out=depth)
            depth *= np.float32(NOISE_B)
            depth += np.float32(NOISE_A)
            depth *= self.depth_pool[dy:dy + h, dx:dx + w]
            depth += z0
            dy2, dx2 = rng.integers(0, POOL_PAD, 2)
            drop = ~(z0 > 0)
            drop |= self.hole_pool[dy2:dy2 + h, dx2:dx2 + w]
        else:
            depth, drop = z0, np.zeros((h, w), bool)
        drop |= depth < MIN_RANGE
        drop |= depth > self.scene.max_range
        depth[drop] = 0.0
        np.clip(rgb, 0, 255, out=rgb)
        return rgb.astype(np.uint8), depth, obj.reshape(h, w), part.reshape(h, w)

    def _mark_rect(self, mask: np.ndarray, pc: np.ndarray) -> None:
        """Set the pixel rectangle covering the projections of camera-frame points pc (z > 0)."""
        if not len(pc):
            return
        h, w = mask.shape
        uv = pc[:, :2] / pc[:, 2:3] * [self.intr.fx, self.intr.fy] + [self.intr.cx, self.intr.cy]
        x0, y0 = np.clip(np.floor(uv.min(0)).astype(int), 0, [w, h])
        x1, y1 = np.clip(np.ceil(uv.max(0)).astype(int) + 1, 0, [w, h])
        mask[y0:y1, x0:x1] = True

    def _cast_changing(self, T, t, rays, z, normal, obj, part, col, kind) -> None:
        """Cast the rays inside the projected boxes of the moving objects; keep the nearer hits."""
        alive = [o for o in self.changing if o.alive(t)]
        if not alive:
            return
        h, w = self.intr.height, self.intr.width
        cam_from_world = np.linalg.inv(T)
        boxes = []  # (world min corner, size, corners in the camera frame) per object
        for o in alive:
            lo = o.position_at(t) + o.local_center - o.local_size / 2
            corners = lo + o.local_size * _UNIT_CORNERS
            boxes.append((lo, o.local_size, corners @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]))
        mask = np.zeros((h, w), bool)
        if any((pc[:, 2] <= 0.05).any() and not (pc[:, 2] <= 0.05).all() for _, _, pc in boxes):
            # A box reaches behind the camera. Every ray is a candidate then (the dynamic scene holds
            # all alive objects), so the mask must cover every pixel any of them can be hit in: the
            # projection of each box clipped to z >= near. Hits nearer than ``near`` cannot exist
            # while the camera keeps CAMERA_MARGIN from the box: a hit at depth z lies at most
            # z |d|max from the camera. Closer than that, cast everything.
            near = CAMERA_MARGIN / 2 / self._max_dir_len
            c = T[:3, 3]
            for lo, size, pc in boxes:
                if np.linalg.norm(np.maximum(np.maximum(lo - c, c - (lo + size)), 0.0)) < CAMERA_MARGIN:
                    mask[:] = True
                    break
                self._mark_rect(mask, _clip_near(pc, near))
        else:
            for _, _, pc in boxes:  # one rectangle per object: far fewer rays than their union's bounding box
                if not (pc[:, 2] <= 0.05).all():
                    self._mark_rect(mask, pc)
        idx = np.flatnonzero(mask)
        if not len(idx):
            return
        v, f, d_obj, d_part, d_alb, d_kind = self._mesh(alive, t, False)
        d_col = d_alb * _lambert(v, f)[:, None] * 255.0
        dyn = o3d.t.geometry.RaycastingScene()
        dyn.add_triangles(o3d.core.Tensor(v), o3d.core.Tensor(f))
        hit = dyn.cast_rays(o3d.core.Tensor.from_numpy(np.take(rays, idx, axis=0)))
        tz = hit["t_hit"].numpy()
        nearer = np.isfinite(tz) & ~(tz >= np.take(z, idx))
        sel = idx[nearer]
        if not len(sel):
            return
        prim = hit["primitive_ids"].numpy()[nearer].astype(np.int64)
        z[sel] = tz[nearer]
        normal[sel] = hit["primitive_normals"].numpy()[nearer]
        obj[sel], part[sel], col[sel], kind[sel] = d_obj[prim], d_part[prim], d_col[prim], d_kind[prim]


def _clip_near(pc: np.ndarray, near: float) -> np.ndarray:
    """Vertices of the box with camera-frame corners ``pc`` (``_UNIT_CORNERS`` order) clipped to
    z >= near: the corners in front plus the points where its edges cross the plane."""
    zc = pc[:, 2] - near
    pts = [pc[zc >= 0]]
    for i, j in _BOX_EDGES:
        if (zc[i] < 0) != (zc[j] < 0):
            s = zc[i] / (zc[i] - zc[j])
            q = pc[i] + s * (pc[j] - pc[i])
            q[2] = near  # exactly on the plane despite rounding
            pts.append(q[None])
    return np.concatenate(pts)


def _lambert(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Ambient + sun term per triangle from its outward normal (boxes are wound outwards)."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
    return (0.3 + 0.4 * np.clip(n @ LIGHT, 0, None)).astype(np.float32)
