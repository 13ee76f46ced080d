"""TUM RGB-D reader: a TUM-format folder written from 7-Scenes frames (known depth and poses),
the real TUM frame shipped with Open3D's test data, and bad input."""
from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from semmap_core.errors import RecordingError
from semmap_core.recording import open_source
from semmap_core.sources.tum import PUBLISHED_INTRINSICS, TumSource, associate
from semmap_core.sources.sevenscenes import SevenScenesSource

T0 = 1305031102.0  # a TUM-like epoch timestamp: association must survive large values


def write_tum(kitchen: Path, root: Path, n: int = 6) -> list[np.ndarray]:
    """Colour at T0 + i/30, depth 7 ms later, plus a decoy depth 15 ms after colour 0; ground
    truth only at the even frames (odd frames must be interpolated) and 1 s beyond."""
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    src = SevenScenesSource(str(kitchen), frames=n)
    rgb_lines, depth_lines, gt_lines, poses = ["# colour"], ["# depth"], ["# ground truth"], []
    for i in range(n):
        f = src.read(i)
        t = T0 + i / 30
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), f.rgb[:, :, ::-1])
        cv2.imwrite(str(root / "depth" / f"{t + 0.007:.6f}.png"), np.round(f.depth * 5000).astype(np.uint16))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        if i == 0:  # decoy: farther from colour 0 than the real one, must lose the greedy match
            cv2.imwrite(str(root / "depth" / "decoy.png"), np.zeros((480, 640), np.uint16))
            depth_lines.append(f"{t - 0.015:.6f} depth/decoy.png")
        depth_lines.append(f"{t + 0.007:.6f} depth/{t + 0.007:.6f}.png")
        poses.append(f.world_from_camera)
        if i % 2 == 0 or i == n - 1:
            T = f.world_from_camera
            q = Rotation.from_matrix(T[:3, :3]).as_quat()  # x y z w
            gt_lines.append(f"{t:.6f} " + " ".join(f"{v:.9f}" for v in (*T[:3, 3], *q)))
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    (root / "groundtruth.txt").write_text("\n".join(gt_lines) + "\n")
    return poses


@pytest.fixture(scope="module")
def tum_template(shared, tmp_path_factory) -> tuple[Path, list[np.ndarray], Path]:
    kitchen = shared / "data" / "7scenes-redkitchen"
    root = tmp_path_factory.mktemp("tum") / "rgbd_dataset_freiburg3_kitchen"
    return root, write_tum(kitchen, root), kitchen


@pytest.fixture()
def tum(tum_template, tmp_path) -> tuple[Path, list[np.ndarray], Path]:
    """A fresh copy per test (tests break it)."""
    root, poses, kitchen = tum_template
    copy = tmp_path / root.name
    shutil.copytree(root, copy)
    return copy, poses, kitchen


def test_reads_depth_poses_intrinsics(tum):
    root, poses, kitchen = tum
    src = open_source(root)
    assert isinstance(src, TumSource) and src.has_poses and src.pose_source == "groundtruth"
    assert len(src) == 6 and src.camera == "fr3"
    k = src.intrinsics
    assert (k.fx, k.fy, k.cx, k.cy) == PUBLISHED_INTRINSICS["fr3"] == (535.4, 539.2, 320.1, 247.6)
    ref = SevenScenesSource(str(kitchen), frames=6)
    frames = list(src)
    assert not src.skipped
    for i, f in enumerate(frames):
        r = ref.read(i)
        assert f.timestamp == pytest.approx(T0 + i / 30, abs=1e-6)
        # depth 5000 units/m: the 7-Scenes millimetres come back exactly (mm * 5 is an integer)
        assert np.array_equal(f.depth, r.depth)
        assert np.array_equal(f.rgb, r.rgb)  # PNG is lossless
        assert f.rgb_jpeg is None and f.depth_png is not None and f.depth_png_units == 5000.0  # a logger's bytes
        if i % 2 == 0:
            # 1e-4: the 7-Scenes rotations are orthonormal only to ~6e-5; the quaternion we
            # wrote is of the nearest rotation
            assert np.allclose(f.world_from_camera, poses[i], atol=1e-4)
    # odd frames: interpolated halfway between the even neighbours (linear + slerp)
    f1 = frames[1].world_from_camera
    assert np.allclose(f1[:3, 3], (poses[0][:3, 3] + poses[2][:3, 3]) / 2, atol=1e-6)
    ang = lambda A, B: Rotation.from_matrix(A[:3, :3].T @ B[:3, :3]).magnitude()
    assert ang(poses[0], f1) == pytest.approx(ang(f1, poses[2]), abs=1e-6)
    assert ang(poses[0], f1) > 1e-4
    # ... and close to the real pose of frame 1 (the camera moves smoothly)
    assert np.abs(f1[:3, 3] - poses[1][:3, 3]).max() < 2e-3


def test_intrinsics_override_and_unknown_camera(tum):
    root, _, _ = tum
    assert open_source(root, intrinsics="fr1").intrinsics.fx == 517.3
    assert open_source(root, intrinsics=(500, 501, 300, 200)).intrinsics.cx == 300
    with pytest.raises(RecordingError, match="unknown TUM camera"):
        open_source(root, intrinsics="fr9")


def test_association_is_greedy_nearest_within_20ms():
    a = np.array([0.0, 1 / 30, 2 / 30, 1.0])
    b = np.array([-0.015, 0.007, 1 / 30 + 0.019, 2 / 30 - 0.001, 1.5])
    assert associate(a, b) == [(0, 1), (1, 2), (2, 3)]
    # one depth near two colours: the nearer colour wins, the other stays unmatched
    assert associate(np.array([0.0, 0.012]), np.array([0.010])) == [(1, 0)]


def test_open3d_tum_frame(shared, tmp_path):
    """The real TUM frame in Open3D's test data, as a one-frame TUM folder."""
    o = shared / "data" / "open3d-rgbd" / "RGBD" / "other_formats"
    root = tmp_path / "tum_single"
    root.mkdir()
    shutil.copy(o / "TUM_color.png", root)
    shutil.copy(o / "TUM_depth.png", root)
    (root / "rgb.txt").write_text("0.000000 TUM_color.png\n")
    (root / "depth.txt").write_text("0.010000 TUM_depth.png\n")
    src = open_source(root, poses="recording")
    assert len(src) == 1 and not src.has_poses and src.camera == "ros"
    f = next(iter(src))
    raw = cv2.imread(str(o / "TUM_depth.png"), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(f.depth, raw.astype(np.float32) / 5000)
    assert 0.5 < np.median(f.depth[f.depth > 0]) < 5.0  # metres: a room-scale scene


def _edit(path: Path, line_no: int, new: str) -> None:
    lines = path.read_text().splitlines()
    lines[line_no] = new
    path.write_text("\n".join(lines) + "\n")


def test_pose_line_that_does_not_parse(tum):
    root = tum[0]
    _edit(root / "groundtruth.txt", 2, f"{T0 + 2 / 30:.6f} 0 0 zero 0 0 0 1")
    with pytest.raises(RecordingError, match=r"groundtruth\.txt: pose at t=.* does not parse"):
        open_source(root)


def test_pose_with_nan(tum):
    root = tum[0]
    _edit(root / "groundtruth.txt", 2, f"{T0 + 2 / 30:.6f} 0 0 nan 0 0 0 1")
    with pytest.raises(RecordingError, match=r"groundtruth\.txt: pose at t=.* NaN"):
        open_source(root)


def test_timestamps_out_of_order(tum):
    root = tum[0]
    lines = (root / "rgb.txt").read_text().splitlines()
    lines[2], lines[3] = lines[3], lines[2]
    (root / "rgb.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(RecordingError, match=r"rgb\.txt: line 4: timestamps out of order"):
        open_source(root)


def test_missing_depth_image_is_skipped(tum):
    root = tum[0]
    victim = sorted((root / "depth").glob("1*.png"))[3]
    victim.unlink()
    src = open_source(root)
    assert [f.index for f in src] == [0, 1, 2, 4, 5]
    assert src.skipped[0].frame == 3 and src.skipped[0].path == str(victim)
    assert "not found" in src.skipped[0].reason


def test_frame_outside_ground_truth_is_skipped(tum):
    root = tum[0]
    lines = (root / "groundtruth.txt").read_text().splitlines()
    (root / "groundtruth.txt").write_text("\n".join([lines[0]] + lines[2:]) + "\n")  # drop frame 0's pose
    src = open_source(root)
    assert [f.index for f in src] == [2, 3, 4, 5]  # frames 0 and 1 come before the ground truth
    assert [s.frame for s in src.skipped] == [0, 1]
    assert "no ground-truth pose" in src.skipped[0].reason and src.skipped[0].path.endswith("groundtruth.txt")
