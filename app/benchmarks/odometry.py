"""RGB-D odometry: cost per frame and absolute trajectory error (ATE) on the first 200 frames of
7-Scenes redkitchen (``$SEMMAP_SHARED/data/7scenes-redkitchen``), with Open3D's legacy
full-resolution call timed on a few of the same frame pairs for the ratio.

The per-frame cost is one ``RGBDOdometry.step`` (resize, Open3D image creation, registration,
chaining) measured on frames already decoded, so file reading is excluded. ATE is the RMSE of
camera positions after the best rigid alignment (TUM benchmark definition).
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from semmap_app.benchmarks import Figure, median_p95, timings_ms

AREA = "odometry"
ROOT = Path(__file__).resolve().parents[2]


def _kitchen() -> Path:
    return Path(os.environ.get("SEMMAP_SHARED", ROOT.parent / "shared")) / "data" / "7scenes-redkitchen"


def _legacy_pair_ms(frames, repeat: int) -> np.ndarray:
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    k = frames[0].intrinsics
    intr = o3d.camera.PinholeCameraIntrinsic(k.width, k.height, k.fx, k.fy, k.cx, k.cy)

    def rgbd(f):
        return o3d.geometry.RGBDImage.create_from_color_and_depth(
            o3d.geometry.Image(f.rgb), o3d.geometry.Image(f.depth), depth_scale=1.0, depth_trunc=4.0,
            convert_rgb_to_intensity=True)

    a, b = rgbd(frames[1]), rgbd(frames[0])
    return timings_ms(lambda: o3d.pipelines.odometry.compute_rgbd_odometry(
        a, b, intr, np.eye(4), o3d.pipelines.odometry.RGBDOdometryJacobianFromHybridTerm(),
        o3d.pipelines.odometry.OdometryOption()), repeat)


def run(quick: bool) -> list[Figure]:
    from semmap_core.odometry import RGBDOdometry, absolute_trajectory_error
    from semmap_core.sources.sevenscenes import SevenScenesSource

    root = _kitchen()
    if not root.is_dir():
        return [Figure(AREA, "skipped", float("nan"), "", "7-Scenes data not found (set SEMMAP_SHARED)")]
    n = 30 if quick else 200
    frames = list(SevenScenesSource(str(root), frames=n))
    odo = RGBDOdometry()
    est, ms = [], []
    for f in frames:
        est.append(odo.step(f))
        ms.append(odo.last_ms)
    ate = absolute_trajectory_error(est, [f.world_from_camera for f in frames])
    cfg = odo.cfg
    note = (f"7-Scenes frames 0-{n - 1}, tensor multi-scale hybrid, 1/{cfg.downsample} resolution, "
            f"iterations {cfg.iterations_fine}/{cfg.iterations_mid}/{cfg.iterations_coarse}, "
            f"keyframe every {cfg.keyframe_interval}")
    figs = median_p95(AREA, "per frame", ms[1:], note)
    legacy = _legacy_pair_ms(frames, 2 if quick else 5)
    figs += [
        Figure(AREA, "legacy full-res per pair median", float(np.median(legacy)), "ms",
               "o3d.pipelines.odometry.compute_rgbd_odometry, hybrid, 640x480, same machine and run"),
        Figure(AREA, "legacy / ours", float(np.median(legacy) / np.median(ms[1:])), "x"),
        Figure(AREA, "ATE rmse", ate["rmse_m"] * 100, "cm", f"over {ate['path_length_m']:.2f} m of camera path"),
        Figure(AREA, "ATE max", ate["max_m"] * 100, "cm"),
        Figure(AREA, "lost frames", float(odo.failures), "frames"),
    ]
    return figs
