"""The renderer's fast path (outer-sum rays, sentinel lookups, in-place shading and noise) gives
bit-identical frames to the plain per-pixel formulas it replaced, so optimising it never changes
the recordings the quality figures are measured on."""
from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from semmap_core.sim import FPS, Scene, Simulator
from semmap_core.sim.render import GRAZING_COS, MIN_RANGE, NOISE_A, NOISE_B, POOL_PAD, Renderer


def plain_render(r: Renderer, T: np.ndarray, t: float, rng: np.random.Generator):
    """The straightforward renderer: full-image temporaries, (N,3) x (3,3) ray rotation, masks."""
    h, w = r.intr.height, r.intr.width
    R, origin = T[:3, :3].astype(np.float32), T[:3, 3].astype(np.float32)
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    dirs_cam = np.stack([(u - r.intr.cx) / r.intr.fx, (v - r.intr.cy) / r.intr.fy, np.ones_like(u)], -1).reshape(-1, 3)
    inv_len = (1.0 / np.linalg.norm(dirs_cam, axis=1)).astype(np.float32)
    dirs = np.einsum("ij,kj->ik", dirs_cam, R)
    rays = np.concatenate([np.broadcast_to(origin, dirs.shape), dirs], axis=1).astype(np.float32)
    scene, s_obj, s_part, s_col, s_kind = r._static_for(t)
    hit = scene.cast_rays(o3d.core.Tensor(rays))
    z = hit["t_hit"].numpy().copy()
    prim = hit["primitive_ids"].numpy().astype(np.int64)
    normal = hit["primitive_normals"].numpy().copy()
    valid = np.isfinite(z)
    prim[~valid] = 0
    obj, part, col, kind = s_obj[prim], s_part[prim], s_col[prim], s_kind[prim]
    r._cast_changing(T, t, rays, z, normal, obj, part, col, kind)
    valid = np.isfinite(z)
    obj[~valid] = 0
    part[~valid] = 0
    cos_view = np.abs((normal[:, 0] * dirs[:, 0] + normal[:, 1] * dirs[:, 1] + normal[:, 2] * dirs[:, 2]) * inv_len)
    shade = 0.75 + 0.3 * cos_view
    fl = np.flatnonzero((kind == 1) & valid)
    px, py = origin[0] + dirs[fl, 0] * z[fl], origin[1] + dirs[fl, 1] * z[fl]
    shade[fl] *= 0.82 + 0.18 * ((np.floor(px * 2.0) + np.floor(py * 2.0)) % 2).astype(np.float32)
    col = col * shade[:, None]
    col[~valid] = 0.0
    depth = np.where(valid, z, 0.0)
    depth[valid & (cos_view < GRAZING_COS)] = 0.0
    rgb, depth = col.reshape(h, w, 3), depth.reshape(h, w)
    if r.noise:
        dy, dx = rng.integers(0, POOL_PAD, 2)
        rgb = rgb + r.colour_pool[dy:dy + h, dx:dx + w]
        sigma = NOISE_A + NOISE_B * (depth - 0.4) ** 2
        depth = np.where(depth > 0, depth + sigma * r.depth_pool[dy:dy + h, dx:dx + w], 0.0)
        dy2, dx2 = rng.integers(0, POOL_PAD, 2)
        depth[r.hole_pool[dy2:dy2 + h, dx2:dx2 + w]] = 0.0
    depth[(depth < MIN_RANGE) | (depth > r.scene.max_range)] = 0.0
    return np.clip(rgb, 0, 255).astype(np.uint8), depth.astype(np.float32), obj.reshape(h, w), part.reshape(h, w)


def _assert_same(r: Renderer, scene: Scene, index: int, seed: int) -> tuple:
    t = index / FPS
    T = scene.camera(t)
    fast = r.render(T, t, np.random.default_rng([seed, index, 17]))
    plain = plain_render(r, T, t, np.random.default_rng([seed, index, 17]))
    for name, a, b in zip(("rgb", "depth", "instance", "part"), fast, plain):
        assert a.dtype == b.dtype and a.shape == b.shape, (index, name)
        # bit patterns, so that -0.0 / 0.0 or NaN differences count too
        assert np.array_equal(a.view(np.uint8), b.view(np.uint8)), (index, name, int((a != b).sum()))
    return fast


@pytest.mark.parametrize("parts", [False, True])
def test_fast_renderer_matches_plain_formulas(parts):
    sim = Simulator("office", seed=3, frames=900, parts=parts, width=160, height=120)
    persons = {o.id for o in sim.scene.objects if o.dynamic}
    with_person = 0
    # frames spread over the recording, across the removal (t = 12 s) and the move (18 s)
    for i in (0, 140, 300, 359, 360, 420, 539, 540, 700, 899):
        _, _, inst, _ = _assert_same(sim.renderer, sim.scene, i, sim.seed)
        with_person += bool(persons & set(np.unique(inst).tolist()))
    assert with_person >= 2  # the dynamic-object pass was exercised


def test_fast_renderer_matches_where_rays_miss():
    # The office without walls and ceiling: rays above the horizon hit nothing (sentinel lookups).
    base = Simulator("office", seed=3, frames=900, width=160, height=120).scene
    floor = base.background_kind == 1
    scene = Scene("open", base.objects, base.background[floor], base.background_albedo[floor],
                  base.background_kind[floor], base.camera, base.duration, base.max_range, base.seed)
    sim = Simulator("office", seed=3, frames=900, width=160, height=120)
    for noise in (True, False):
        r = Renderer(scene, sim.intrinsics, 3, noise)
        for i in (30, 300, 650):
            _, depth, inst, _ = _assert_same(r, scene, i, 3)
        assert (depth == 0).mean() > 0.05 and (inst > 0).any()


def test_moving_object_rectangles_lose_no_hit(monkeypatch):
    """Rays outside the projected (near-clipped) boxes of the moving objects are not cast against
    them; casting every ray instead must give the same frames, also while a person passes beside
    or behind the camera (the clipped case)."""
    import semmap_core.sim.render as render

    clipped = []
    real_clip = render._clip_near
    monkeypatch.setattr(render, "_clip_near", lambda pc, near: clipped.append(1) or real_clip(pc, near))
    sim = Simulator("office", seed=0, frames=900, width=96, height=72)
    everything = Renderer(sim.scene, sim.intrinsics, 0)
    everything._mark_rect = lambda mask, pc: mask.fill(True)  # every ray a candidate
    persons = {o.id for o in sim.scene.objects if o.dynamic}
    seen = 0
    for i in range(0, 900, 6):
        t, T = i / FPS, sim.pose(i)
        a = sim.renderer.render(T, t, np.random.default_rng(i))
        b = everything.render(T, t, np.random.default_rng(i))
        for x, y in zip(a, b):
            assert np.array_equal(x.view(np.uint8), y.view(np.uint8)), i
        seen += bool(persons & set(np.unique(a[2]).tolist()))
    assert clipped and seen >= 10
