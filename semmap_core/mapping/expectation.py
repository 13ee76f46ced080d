"""Expectation (paper section 4): the objects that should be seen in this image.

Paper: objects within a radius in front of the camera whose centre projects into the image; the
radius is read as the Euclidean distance from the camera centre, "in front" as z > 0 in the camera
frame. The gates of ``gates.py`` then leave out an object occluded in the depth image (or with no
valid depth at its centre), one mostly outside the image (``visible_fraction``) and one too small to
be detected (``expected_area``); those failing only the border test are "cut off": the empty-place
test still applies to them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..config import PipelineConfig
from . import gates
from .projection import depth_at, near_side
from .store import FrameView, MapStore, centres_sizes


@dataclass
class Expectation:
    """This frame's expectation: expected ids, ids in front within range, cut-off ids, and per
    expected id (u, v, centre depth z, depth seen there)."""

    expected: list[int] = field(default_factory=list)
    in_front: list[int] = field(default_factory=list)
    cut_off: list[int] = field(default_factory=list)
    seen: dict[int, tuple[float, float, float, float]] = field(default_factory=dict)


class FrustumRays:
    """The range-limited view frustum's 9 corner, edge-midpoint and centre rays, kept per camera."""

    def __init__(self) -> None:
        self._key: tuple | None = None
        self._rays: np.ndarray | None = None

    def rays(self, intr, r: float) -> np.ndarray:
        w, h = intr.width, intr.height
        key = (w, h, intr.fx, intr.fy, intr.cx, intr.cy, r)
        if self._key != key:  # the same for every frame of a camera
            us = np.array([0, w / 2, w, 0, w / 2, w, 0, w / 2, w], float)
            vs = np.array([0, 0, 0, h / 2, h / 2, h / 2, h, h, h], float)
            rays = np.stack([(us - intr.cx) / intr.fx, (vs - intr.cy) / intr.fy, np.ones(9)], axis=1)
            self._key, self._rays = key, rays / np.linalg.norm(rays, axis=1, keepdims=True) * r
        return self._rays


def expect(store: MapStore, cfg: PipelineConfig, fv: FrameView, frustum: FrustumRays) -> Expectation:
    """The paper's expectation with the occlusion, border and size gates (module docstring)."""
    out = Expectation()
    if not store.objects:
        return out
    a = cfg.association
    r = a.expectation_range
    intr, R, cam = fv.intr, fv.R, fv.cam
    pts = np.vstack([cam, frustum.rays(intr, r) @ R.T + cam])
    pad = 0.1 * r  # the spherical far cap
    ids = store.grid.query_box(pts.min(axis=0) - pad, pts.max(axis=0) + pad)
    if not ids:
        return out
    P, S = centres_sizes([store.objects[i] for i in ids])
    pc = (P - cam) @ R  # camera frame: R^T (p - t)
    dist = np.linalg.norm(pc, axis=1)
    front = (pc[:, 2] > 1e-6) & (dist <= r)
    out.in_front = [ids[k] for k in np.nonzero(front)[0]]
    if not front.any():
        return out
    idx = np.nonzero(front)[0]
    pc, P, S, dist = pc[idx], P[idx], S[idx], dist[idx]
    u = pc[:, 0] / pc[:, 2] * intr.fx + intr.cx
    v = pc[:, 1] / pc[:, 2] * intr.fy + intr.cy
    ok = (u >= 0) & (u < intr.width) & (v >= 0) & (v < intr.height)
    framed, big = gates.visible_fraction_and_area(cfg, fv, P, S)
    framed &= ok
    ok = framed & big
    out.cut_off = [ids[idx[j]] for j in np.flatnonzero(big & ~framed)]
    if ok.any():
        k = np.nonzero(ok)[0]
        med, has = depth_at(fv.depth, u[k], v[k], a.depth_window)
        visible = has & (med >= near_side(pc[k], dist[k], S[k], R) - a.occlusion_margin)
        ok[k] = visible
        out.seen = {ids[idx[j]]: (u[j], v[j], pc[j, 2], m) for j, m, vis in zip(k, med, visible) if vis}
    out.expected = [ids[idx[j]] for j in np.nonzero(ok)[0]]
    return out
