"""Poses for recordings that have none: frame-to-frame RGB-D odometry, chained.

Each new frame is registered against a recent keyframe with Open3D's tensor multi-scale RGB-D
odometry (hybrid photometric + geometric residual, Park et al. 2017 / Steinbruecker et al.
2011), on images reduced by ``OdometryConfig.downsample``: Open3D's legacy full-resolution call
costs ~0.34 s per pair on this machine, the tensor call at half resolution ~10-15 ms. The
relative motion is chained onto the keyframe's world_from_camera; the first frame defines the
world (identity). The keyframe is renewed every ``keyframe_interval`` frames (default 5): on
7-Scenes each registration carries a small bias of ~1-2 mm (depth is registered to colour only
to a few pixels), which pure frame-to-frame chaining adds up 5 times as often (ATE over 200
frames 3.3 cm at interval 1, 2.4 cm at 5). A failed step (Open3D error or too few inliers) is counted and taken as "no
motion" rather than letting one bad estimate fling the rest of the trajectory away.

``OdometrySource`` wraps a reader without poses so that it yields posed frames
(``pose_source = "odometry"``); ``recording.open_source(..., poses="auto")`` applies it.
"""
from __future__ import annotations

import logging
import time
from collections.abc import Iterator

import cv2
import numpy as np

from .config import OdometryConfig
from .frame import Frame, Intrinsics
from .sources.base import Source

log = logging.getLogger("semmap.odometry")


def _o3d():
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    return o3d


class RGBDOdometry:
    """Chained frame-to-frame odometry. ``step(frame)`` returns the frame's world_from_camera."""

    def __init__(self, cfg: OdometryConfig | None = None):
        self.cfg = cfg or OdometryConfig()
        o3d = _o3d()
        self._o3d = o3d
        odo = o3d.t.pipelines.odometry
        # Open3D indexes criteria from the finest level (0) to the coarsest.
        self._criteria = [odo.OdometryConvergenceCriteria(n) for n in
                          (self.cfg.iterations_fine, self.cfg.iterations_mid, self.cfg.iterations_coarse)]
        self._method = {"hybrid": odo.Method.Hybrid, "intensity": odo.Method.Intensity,
                        "point_to_plane": odo.Method.PointToPlane}[self.cfg.method]
        self._loss = odo.OdometryLossParams(depth_outlier_trunc=self.cfg.depth_diff)
        self.reset()

    def reset(self) -> None:
        self._key = None  # keyframe as an Open3D RGBD image, its intrinsics and world pose
        self._key_K = None
        self._key_pose = np.eye(4)
        self._since_key = 0
        self.world_from_camera = np.eye(4)
        self.failures = 0
        self.steps = 0
        self.last_ms = 0.0

    def _scale(self, width: int) -> int:
        """The image reduction: ``downsample``, more for a camera wider than ``working_width`` (an HD
        frame costs what a 640 px one does)."""
        s = int(self.cfg.downsample)
        if self.cfg.working_width > 0:
            s = max(s, int(np.ceil(width / self.cfg.working_width)))
        return s

    def _image(self, frame: Frame):
        s = self._scale(frame.rgb.shape[1])
        rgb, depth = frame.rgb, frame.depth
        if s > 1:
            size = (frame.rgb.shape[1] // s, frame.rgb.shape[0] // s)
            rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
            # Nearest, not averaging: mixing depths across an edge invents surfaces in between.
            depth = cv2.resize(depth, size, interpolation=cv2.INTER_NEAREST)
        o3d = self._o3d
        return o3d.t.geometry.RGBDImage(o3d.t.geometry.Image(np.ascontiguousarray(rgb)),
                                        o3d.t.geometry.Image(np.ascontiguousarray(depth)))

    def _intrinsics(self, intr: Intrinsics):
        s = float(self._scale(intr.width))
        # Pixel centres: a pixel u of the reduced image covers [s*u, s*(u+1)) of the original.
        K = np.array([[intr.fx / s, 0, (intr.cx + 0.5) / s - 0.5],
                      [0, intr.fy / s, (intr.cy + 0.5) / s - 0.5],
                      [0, 0, 1]])
        return self._o3d.core.Tensor(K, self._o3d.core.float64)

    def _register(self, src, tgt, K, init) -> tuple[np.ndarray, float]:
        o3d = self._o3d
        res = o3d.t.pipelines.odometry.rgbd_odometry_multi_scale(
            src, tgt, K, o3d.core.Tensor(np.eye(4) if init is None else init, o3d.core.float64),
            1.0, self.cfg.depth_max, self._criteria, self._method, self._loss)
        return res.transformation.numpy().astype(float), float(res.fitness)

    def step(self, frame: Frame) -> np.ndarray:
        t0 = time.perf_counter()
        img = self._image(frame)
        new_key = self._key is None
        if self._key is not None:
            self.steps += 1
            # Start from the previous estimate (camera still since the last frame).
            init = np.linalg.inv(self._key_pose) @ self.world_from_camera
            try:
                # Open3D's transformation maps the source (this frame) into the target (the
                # keyframe): key_from_cur, so world_from_cur = world_from_key @ key_from_cur.
                T, fitness = self._register(img, self._key, self._key_K, init)
                ok = fitness >= self.cfg.min_fitness and np.all(np.isfinite(T))
            except RuntimeError as exc:
                log.debug("odometry failed at frame %d: %s", frame.index, exc)
                ok, fitness = False, 0.0
            self._since_key += 1
            if ok:
                self.world_from_camera = self._key_pose @ T
            else:  # keep the previous pose and start again from this frame
                self.failures += 1
                log.warning("odometry lost at frame %d (fitness %.3f): assuming no motion", frame.index, fitness)
            new_key = not ok or self._since_key >= self.cfg.keyframe_interval
        if new_key:
            self._key, self._key_K = img, self._intrinsics(frame.intrinsics)
            self._key_pose = self.world_from_camera.copy()
            self._since_key = 0
        self.last_ms = (time.perf_counter() - t0) * 1e3
        return self.world_from_camera.copy()


class OdometrySource(Source):
    """A ``Source`` wrapper that fills ``world_from_camera`` by odometry."""

    has_poses = True
    pose_source = "odometry"

    def __init__(self, inner: Source, cfg: OdometryConfig | None = None):  # noqa: no super(): state is inner's
        self.inner = inner
        self.cfg = cfg or OdometryConfig()
        self.odometry: RGBDOdometry | None = None

    def __getattr__(self, name):  # uri, intrinsics, frame_rate, read, streams, ...
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    @property
    def skipped(self):
        return self.inner.skipped

    @property
    def is_live(self) -> bool:  # type: ignore[override]
        return self.inner.is_live

    def __len__(self) -> int:
        return len(self.inner)

    def __iter__(self) -> Iterator[Frame]:
        self.odometry = RGBDOdometry(self.cfg)
        for frame in self.inner:
            frame.world_from_camera = self.odometry.step(frame)
            yield frame

    def info(self) -> dict:
        out = self.inner.info()
        out["poses"] = True
        out["pose_source"] = "odometry"
        out["odometry"] = self.cfg.model_dump()
        return out

    def close(self) -> None:
        self.inner.close()


def absolute_trajectory_error(estimated: list[np.ndarray], truth: list[np.ndarray]) -> dict:
    """ATE as in the TUM benchmark: RMSE of camera positions after the rigid (rotation +
    translation, no scale) alignment of the estimate to the truth that minimises it (Horn/Umeyama)."""
    P = np.array([T[:3, 3] for T in estimated])
    Q = np.array([T[:3, 3] for T in truth])
    mp, mq = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((Q - mq).T @ (P - mp))
    S = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ S @ Vt
    aligned = (P - mp) @ R.T + mq
    err = np.linalg.norm(aligned - Q, axis=1)
    return {"rmse_m": float(np.sqrt(np.mean(err ** 2))), "max_m": float(err.max()),
            "path_length_m": float(np.sum(np.linalg.norm(np.diff(Q, axis=0), axis=1)))}
