"""RealSense reader: the shared ROS1 .bag (7-Scenes frames 0-29 with a 6-DoF pose stream), a
.db3 recorded here with rs.software_device + rs.recorder, the live-frame conversion, bad input."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from semmap_core.errors import RecordingError
from semmap_core.recording import open_source
from semmap_core.sources.sevenscenes import SevenScenesSource
from rs_record import intrinsics, push, record

rs = pytest.importorskip("pyrealsense2")
W, H = 64, 48


def test_shared_bag_equals_7scenes(shared):
    bag = shared / "data" / "realsense" / "redkitchen-30f-pose.bag"
    src = open_source(bag)
    ref = SevenScenesSource(str(shared / "data" / "7scenes-redkitchen"), frames=30)
    assert src.has_poses and src.pose_source == "pose stream"
    assert src.intrinsics == ref.intrinsics  # from the colour stream profile: 585, 585, 320, 240
    frames = list(src)
    # Every frame, also the first that rs.pipeline would drop (see realsense.py)
    assert len(frames) == 30 and not src.skipped
    for f in frames:
        i = int(round(f.timestamp * 30))  # device timestamps: frame i at i/30 s
        assert f.index == i
        r = ref.read(i)
        assert np.array_equal(f.depth, r.depth), i
        assert np.array_equal(f.rgb, r.rgb), i
        # float32 pose stream vs 8-digit text: 1e-4 (the 7-Scenes matrices are rigid to ~6e-5)
        assert np.allclose(f.world_from_camera, r.world_from_camera, atol=1e-4), i
    info = src.info()
    assert info["frames"] == 30 and info["depth_units_m"] == 0.001
    assert any(s.startswith("pose") for s in info["streams"])


def test_pose_extrinsic_is_applied(shared):
    bag = shared / "data" / "realsense" / "redkitchen-30f-pose.bag"
    E = np.eye(4)
    E[:3, 3] = (0.1, 0.0, -0.05)  # colour camera 10 cm right, 5 cm behind the pose sensor
    plain = next(iter(open_source(bag)))
    moved = next(iter(open_source(bag, pose_extrinsic=E)))
    assert np.allclose(moved.world_from_camera, plain.world_from_camera @ E)


def _intr(fx=50.0):
    return intrinsics(W, H, fx, fx + 1, 31.5, 23.5)


def _software_device(color_fmt=rs.format.rgb8):
    sd = rs.software_device()
    ds, cs = sd.add_sensor("Stereo Module"), sd.add_sensor("RGB Camera")
    profiles = []
    for sensor, kind, fmt, bpp, uid in ((ds, rs.stream.depth, rs.format.z16, 2, 0),
                                        (cs, rs.stream.color, color_fmt, 3, 1)):
        v = rs.video_stream()
        v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt = kind, 0, uid, W, H, 30, bpp, fmt
        v.intrinsics = _intr()
        profiles.append(sensor.add_video_stream(v))
    ds.add_read_only_option(rs.option.depth_units, 0.001)
    return sd, (ds, cs), profiles


def _push(sensors, profiles, i, depth, color):
    push(sensors[0], profiles[0], depth, 2, i)
    push(sensors[1], profiles[1], color, 3, i)


def _images(n):
    rng = np.random.default_rng(0)
    return ([rng.integers(0, 4000, (H, W), dtype=np.uint16) for _ in range(n)],
            [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(n)])


def _record(path, n, depth_only=False):
    """Record n software-device frames to path with rs.recorder; returns the images pushed."""
    sd, sensors, profiles = _software_device()
    depths, colors = _images(n)
    record(path, sd, n, lambda i: _push(sensors, profiles, i, depths[i], colors[i]),
           pause=0.01, settle=0.2, sensors=1 if depth_only else None)
    return depths, colors


def test_db3_recorded_with_software_device_reads_back(tmp_path):
    path = tmp_path / "sw.db3"
    depths, colors = _record(path, 5)

    src = open_source(path, poses="recording")
    assert not src.has_poses and src.intrinsics.fx == 50.0 and src.intrinsics.fy == 51.0
    assert (src.intrinsics.cx, src.intrinsics.cy, src.intrinsics.width) == (31.5, 23.5, W)
    frames = list(src)
    assert len(frames) == 5 and not src.skipped
    for i, f in enumerate(frames):
        assert np.array_equal(f.depth, depths[i].astype(np.float32) / 1000)
        assert np.array_equal(f.rgb, colors[i])
        assert f.timestamp == pytest.approx(i / 30, abs=1e-6)


def test_live_frame_conversion_with_software_device():
    """The conversion a live camera uses (frameset -> Frame), fed by a software device in BGR."""
    from semmap_core.sources.realsense import _Streams, frameset_to_frame

    sd, sensors, profiles = _software_device(rs.format.bgr8)
    sd.create_matcher(rs.matchers.dlr_c)  # pair depth and colour by timestamp, as a camera does
    sync = rs.syncer()
    for s, p in zip(sensors, profiles):
        s.open(p)
        s.start(sync)
    depths, colors = _images(3)
    streams = _Streams("software", profiles[0], profiles[1], 0.001)
    frame = None
    for i in range(3):
        _push(sensors, profiles, i, depths[i], colors[i])
        ok, fs = sync.try_wait_for_frames(1000)
        if ok and (frame := frameset_to_frame(streams, fs, 7)) is not None:
            break
    assert frame is not None, "the software device never delivered a colour + depth frameset"
    i = int(round(frame.timestamp * 30))
    for s in sensors:
        s.stop()
        s.close()
    assert frame.index == 7 and frame.intrinsics.fx == 50.0
    assert np.array_equal(frame.depth, depths[i].astype(np.float32) / 1000)
    assert np.array_equal(frame.rgb, colors[i][:, :, ::-1])  # BGR -> RGB


def test_recording_without_colour(tmp_path):
    path = tmp_path / "depth-only.db3"
    _record(path, 2, depth_only=True)
    with pytest.raises(RecordingError, match=r"depth-only\.db3: not a RealSense recording with colour and depth"):
        open_source(path)


def test_not_a_realsense_bag(tmp_path):
    bad = tmp_path / "other.bag"
    bad.write_bytes(b"#ROSBAG V2.0\n" + bytes(200))
    with pytest.raises(RecordingError, match=r"other\.bag: not a RealSense recording"):
        open_source(bad)


def test_no_camera_connected():
    if len(rs.context().query_devices()):
        pytest.skip("a RealSense camera is connected")
    with pytest.raises(RecordingError, match="realsense://: no RealSense camera is connected"):
        open_source("realsense://")


def test_missing_pyrealsense2_is_a_clear_error(shared, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import now raises ImportError
    with pytest.raises(RecordingError, match=r"pip install 'semmap\[realsense\]'"):
        open_source(shared / "data" / "realsense" / "redkitchen-30f-pose.bag")


def test_depth_is_aligned_to_colour_with_the_stored_extrinsics():
    """Extrinsics stored on the profiles, p_color = p_depth + (-0.4 m, 0, 0): a patch at 2 m
    lands f * b / z = 50 * 0.4 / 2 = 10 px to the left in colour, still at 2 m."""
    from semmap_core.sources.realsense import _Streams

    sd, sensors, profiles = _software_device()
    e = rs.extrinsics()
    e.rotation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    e.translation = [-0.4, 0.0, 0.0]
    profiles[0].register_extrinsics_to(profiles[1], e)
    streams = _Streams("software", profiles[0], profiles[1], 0.001)
    assert not streams.registered
    raw = np.zeros((H, W), np.uint16)
    raw[10:30, 30:40] = 2000
    f = streams.convert(0, 0.0, np.zeros((H, W, 3), np.uint8), raw, None)
    cols = np.nonzero(f.depth.max(0) > 0)[0]
    assert (cols.min(), cols.max()) == (20, 29)
    assert np.allclose(f.depth[f.depth > 0], 2.0)
