"""7-Scenes reader on the real redkitchen frames, and its bad-input handling."""
from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest

from semmap_core.errors import RecordingError
from semmap_core.recording import open_source
from semmap_core.sources.sevenscenes import SevenScenesSource


@pytest.fixture(scope="module")
def kitchen(shared) -> Path:
    return shared / "data" / "7scenes-redkitchen"


def small_copy(kitchen: Path, dst: Path, n: int = 5, poses: bool = True) -> Path:
    """A 7-Scenes folder with the first n frames (the tests break some of them)."""
    frames = dst / "frames"
    frames.mkdir(parents=True)
    shutil.copy(kitchen / "camera-intrinsics.txt", dst)
    for i in range(n):
        for ext in ("color.jpg", "depth.png") + (("pose.txt",) if poses else ()):
            shutil.copy(kitchen / "frames" / f"frame-{i:06d}.{ext}", frames)
    return dst


def test_frame0_intrinsics_pose_depth(kitchen):
    src = open_source(kitchen)
    assert isinstance(src, SevenScenesSource)
    assert len(src) == 400 and src.has_poses and src.pose_source == "file"
    f = src.read(0)
    k = f.intrinsics
    assert (k.fx, k.fy, k.cx, k.cy, k.width, k.height) == (585, 585, 320, 240, 640, 480)
    assert np.array_equal(f.world_from_camera, np.loadtxt(kitchen / "frames" / "frame-000000.pose.txt"))
    assert f.depth.dtype == np.float32 and f.rgb.dtype == np.uint8 and f.rgb.shape == (480, 640, 3)
    assert f.depth.max() == pytest.approx(3.493, abs=1e-4)  # metres, not mm
    assert (f.depth == 0).mean() == pytest.approx(0.108, abs=0.002)
    assert f.timestamp == 0.0 and src.read(3).timestamp == pytest.approx(0.1)
    # colour converted from BGR: the JPEG decoded by OpenCV, channels reversed
    import cv2

    bgr = cv2.imread(str(kitchen / "frames" / "frame-000000.color.jpg"))
    assert np.array_equal(f.rgb, bgr[:, :, ::-1])


def test_frames_keep_their_files_bytes_when_they_hold_the_frame(kitchen, tmp_path):
    """A logger passes a recording's own JPEG / PNG on (Frame.rgb_jpeg, depth_png), but only
    while they hold exactly the frame's colour and depth."""
    import cv2

    seq = small_copy(kitchen, tmp_path / "seq", 2)
    frames = seq / "frames"
    depth1 = cv2.imread(str(frames / "frame-000001.depth.png"), cv2.IMREAD_UNCHANGED)
    depth1[10, 20] = 65535  # Kinect's "no reading": the frame holds 0 there, the file does not
    cv2.imwrite(str(frames / "frame-000001.depth.png"), depth1)
    src = open_source(seq)
    f0, f1 = src.read(0), src.read(1)
    assert f0.rgb_jpeg == (frames / "frame-000000.color.jpg").read_bytes()
    assert f0.depth_png == (frames / "frame-000000.depth.png").read_bytes() and f0.depth_png_units == 1000.0
    png = cv2.imdecode(np.frombuffer(f0.depth_png, np.uint8), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(png.astype(np.float32) / np.float32(1000.0), f0.depth)
    assert f1.rgb_jpeg is not None and f1.depth_png is None and f1.depth[10, 20] == 0.0


def test_iteration_and_info(kitchen, tmp_path):
    src = open_source(small_copy(kitchen, tmp_path / "seq", 4))
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 2, 3] and not src.skipped
    info = src.info()
    assert info["frames"] == 4 and info["pose_source"] == "file" and info["depth_max_m"] > 3.0
    # the frames folder itself opens too
    assert len(open_source(tmp_path / "seq" / "frames")) == 4


def test_truncated_image_mid_recording_is_skipped(kitchen, tmp_path):
    root = small_copy(kitchen, tmp_path / "seq", 5)
    jpg = root / "frames" / "frame-000002.color.jpg"
    jpg.write_bytes(jpg.read_bytes()[:5000])
    src = open_source(root)
    frames = list(src)
    assert [f.index for f in frames] == [0, 1, 3, 4]
    assert len(src.skipped) == 1
    rec = src.skipped[0]
    assert rec.frame == 2 and rec.path == str(jpg) and "truncated" in rec.reason


def test_every_frame_bad_is_an_error_naming_the_file(kitchen, tmp_path):
    root = small_copy(kitchen, tmp_path / "seq", 1)
    png = root / "frames" / "frame-000000.depth.png"
    png.write_bytes(b"not a png at all")
    with pytest.raises(RecordingError, match=r"frame-000000\.depth\.png \(frame 0\): not a readable depth"):
        open_source(root)


def test_colour_and_depth_of_different_sizes(kitchen, tmp_path):
    import cv2

    root = small_copy(kitchen, tmp_path / "seq", 1)
    png = root / "frames" / "frame-000000.depth.png"
    cv2.imwrite(str(png), cv2.imread(str(png), cv2.IMREAD_UNCHANGED)[:240, :320])
    with pytest.raises(RecordingError, match=r"depth\.png \(frame 0\): colour is 640x480 but depth is 320x240"):
        open_source(root)


@pytest.mark.parametrize("text,what", [("1 0 0 0\n0 1 0 0\n0 0 one 0\n0 0 0 1\n", "does not parse"),
                                       ("1 0 0 0\n0 1 0 0\n0 0 1 nan\n0 0 0 1\n", "NaN"),
                                       ("2 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n", "not a rigid")])
def test_bad_pose_file(kitchen, tmp_path, text, what):
    root = small_copy(kitchen, tmp_path / "seq", 3)
    pose = root / "frames" / "frame-000001.pose.txt"
    pose.write_text(text)
    src = open_source(root)
    assert [f.index for f in src] == [0, 2]
    assert src.skipped[0].path == str(pose) and what in src.skipped[0].reason


def test_missing_and_unknown_paths(tmp_path):
    with pytest.raises(RecordingError, match="no such file"):
        open_source(tmp_path / "nothing-here")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match=r"empty: not a recording semmap can read"):
        open_source(tmp_path / "empty")
