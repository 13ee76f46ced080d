"""RGB-D odometry against the 7-Scenes ground truth, and its wiring into open_source."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from semmap_core.config import OdometryConfig
from semmap_core.odometry import OdometrySource, RGBDOdometry, absolute_trajectory_error
from semmap_core.recording import open_source
from semmap_core.sources.sevenscenes import SevenScenesSource


@pytest.fixture(scope="module")
def kitchen(shared) -> Path:
    return shared / "data" / "7scenes-redkitchen"


@pytest.fixture(scope="module")
def frames(kitchen):
    return list(SevenScenesSource(str(kitchen), frames=41))


def _angle_deg(R: np.ndarray) -> float:
    return float(np.degrees(Rotation.from_matrix(R / np.cbrt(np.linalg.det(R))).magnitude()))


def test_recovers_ground_truth_relative_motion(frames):
    """Chained odometry over frames 0-40, checked on 10-frame (1/3 s) windows.

    Tolerance: translation error <= 10 mm + 10 % of the motion, rotation error <= 0.6 deg.
    Why: the 7-Scenes ground truth is itself KinectFusion tracking, and its depth is registered to
    colour only to a few pixels, which biases every photometric registration by ~1-2 mm; a window
    chains two keyframe registrations. Measured: 1.7-7.4 mm and 0.06-0.31 deg for 9-47 mm of
    motion. "No motion" would fail (its error is the whole motion), so the bound is meaningful
    for the windows with >= 2 cm of motion, where the error must also stay under 40 %.
    """
    odo = RGBDOdometry()
    est = [odo.step(f) for f in frames]
    gt = [f.world_from_camera for f in frames]
    assert odo.failures == 0
    assert np.array_equal(est[0], np.eye(4))
    for i in range(0, 40, 10):
        G = np.linalg.inv(gt[i]) @ gt[i + 10]
        T = np.linalg.inv(est[i]) @ est[i + 10]
        E = np.linalg.inv(G) @ T
        motion, err = np.linalg.norm(G[:3, 3]), np.linalg.norm(E[:3, 3])
        assert err <= 0.010 + 0.1 * motion, (i, err, motion)
        assert _angle_deg(E[:3, :3]) <= 0.6, i
        if motion >= 0.02:
            assert err < 0.4 * motion, (i, err, motion)
    # absolute trajectory error after rigid alignment: measured 5.9 mm over 41 frames (0.21 m path)
    ate = absolute_trajectory_error(est, gt)
    assert ate["rmse_m"] < 0.015


def test_lost_tracking_keeps_the_pose_and_counts(frames):
    odo = RGBDOdometry(OdometryConfig(keyframe_interval=1))
    odo.step(frames[0])
    blind = frames[1]
    blind = type(blind)(index=1, timestamp=blind.timestamp, rgb=blind.rgb, depth=np.zeros_like(blind.depth),
                        intrinsics=blind.intrinsics)
    assert np.array_equal(odo.step(blind), np.eye(4))
    assert odo.failures == 1


def test_open_source_runs_odometry_when_a_recording_has_no_poses(kitchen, tmp_path):
    dst = tmp_path / "seq" / "frames"
    dst.mkdir(parents=True)
    for i in range(4):
        for ext in ("color.jpg", "depth.png"):
            shutil.copy(kitchen / "frames" / f"frame-{i:06d}.{ext}", dst)
    raw = open_source(tmp_path / "seq", poses="recording")
    assert not raw.has_poses and raw.pose_source == "none"
    src = open_source(tmp_path / "seq")  # poses="auto"
    assert isinstance(src, OdometrySource) and src.has_poses and src.pose_source == "odometry"
    assert len(src) == 4 and src.intrinsics.fx == 585
    posed = list(src)
    assert [f.index for f in posed] == [0, 1, 2, 3]
    assert all(f.world_from_camera is not None for f in posed)
    assert np.array_equal(posed[0].world_from_camera, np.eye(4))
    assert not np.array_equal(posed[3].world_from_camera, np.eye(4))
    assert src.info()["pose_source"] == "odometry"
    # a recording with poses keeps them unless odometry is asked for
    assert open_source(kitchen).pose_source == "file"
    assert open_source(kitchen, poses="odometry").pose_source == "odometry"


def test_static_camera_gets_identity_not_odometry(kitchen, tmp_path):
    shutil.copy(kitchen / "frames" / "frame-000000.color.jpg", tmp_path / "c0.jpg")
    shutil.copy(kitchen / "frames" / "frame-000000.depth.png", tmp_path / "d0.png")
    (tmp_path / "manifest.toml").write_text(
        'color = "c%d.jpg"\ndepth = "d%d.png"\ndepth_scale = 1000\nstatic_camera = true\n'
        '[color_intrinsics]\nfx = 585\nfy = 585\ncx = 320\ncy = 240\n')
    src = open_source(tmp_path)
    assert not isinstance(src, OdometrySource) and src.pose_source == "static"
    assert np.array_equal(next(iter(src)).world_from_camera, np.eye(4))


def test_ate_is_zero_for_a_rigidly_moved_copy():
    rng = np.random.default_rng(1)
    gt = []
    for _ in range(20):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
        T[:3, 3] = rng.normal(size=3)
        gt.append(T)
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec([0.2, -0.4, 1.0]).as_matrix()
    M[:3, 3] = [3, -1, 2]
    assert absolute_trajectory_error([M @ T for T in gt], gt)["rmse_m"] < 1e-9
    shifted = [T.copy() for T in gt]
    shifted[0][:3, 3] += [0.1, 0, 0]
    assert absolute_trajectory_error(shifted, gt)["rmse_m"] > 0.01


def _doubled(f):
    """The frame at 2x its pixels, uncropped (semmap_app.hd's HD copy)."""
    from semmap_app.hd import upscale_frame

    return upscale_frame(f, (2 * f.intrinsics.width, 2 * f.intrinsics.height))


def test_an_hd_camera_is_tracked_at_the_working_width(frames):
    """A 1280x960 copy of the frames is reduced to the working width (320 px, as 640x480 by the
    default downsample) and tracked as well as the original: ATE within 5 mm of it."""
    odo = RGBDOdometry()
    big = [_doubled(f) for f in frames[:21]]
    assert odo._image(big[0]).color.columns == 320 and odo._image(frames[0]).color.columns == 320
    est = [odo.step(f) for f in big]
    ref_odo = RGBDOdometry()
    ref = [ref_odo.step(f) for f in frames[:21]]
    gt = [f.world_from_camera for f in frames[:21]]
    assert odo.failures == 0
    hd, vga = absolute_trajectory_error(est, gt)["rmse_m"], absolute_trajectory_error(ref, gt)["rmse_m"]
    assert hd < vga + 0.005, (hd, vga)
