"""A RealSense recording as HD cameras write it: colour 1280x720 and depth 848x480 (other
intrinsics, a 15 mm baseline), recorded here with rs.software_device + rs.recorder. The reader
must give colour-sized depth that measures, at every colour pixel, the surface seen there."""
from __future__ import annotations

import numpy as np
import pytest

from rs_record import intrinsics, push, record
from semmap_core.recording import open_source

rs = pytest.importorskip("pyrealsense2")

COLOR = (1280, 720, 910.0, 910.0, 640.5, 360.5)  # w, h, fx, fy, cx, cy (D435-like)
DEPTH = (848, 480, 425.0, 425.0, 424.0, 240.0)
BASELINE = 0.015  # m: the colour camera 15 mm to the depth camera's right (x)
Z0, SLOPE = 2.0, 0.5  # the scene: a plane z = Z0 + SLOPE * x (depth camera frame, metres)


def plane_depth(w, h, fx, fy, cx, cy, shift_x=0.0):
    """Depth of the plane in a camera at x = shift_x (depth-camera frame, no rotation)."""
    a = (np.arange(w) - cx) / fx
    # z = Z0 + SLOPE * (z a + shift_x)  ->  z = (Z0 + SLOPE shift_x) / (1 - SLOPE a)
    z = (Z0 + SLOPE * shift_x) / (1.0 - SLOPE * a)
    return np.ascontiguousarray(np.broadcast_to(z, (h, w)), dtype=np.float64)  # C order: the device reads raw memory


def _record(path, n):
    sd = rs.software_device()
    ds, cs = sd.add_sensor("Stereo Module"), sd.add_sensor("RGB Camera")
    profiles = []
    for sensor, kind, fmt, bpp, uid, (w, h, *k) in ((ds, rs.stream.depth, rs.format.z16, 2, 0, DEPTH),
                                                     (cs, rs.stream.color, rs.format.rgb8, 3, 1, COLOR)):
        v = rs.video_stream()
        v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt = kind, 0, uid, w, h, 30, bpp, fmt
        v.intrinsics = intrinsics(w, h, *k)
        profiles.append(sensor.add_video_stream(v))
    ex = rs.extrinsics()
    ex.rotation, ex.translation = [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], [-BASELINE, 0.0, 0.0]  # colour from depth
    profiles[0].register_extrinsics_to(profiles[1], ex)
    ds.add_read_only_option(rs.option.depth_units, 0.001)
    depth = np.round(plane_depth(*DEPTH) * 1000).astype(np.uint16)
    rgb = np.zeros((COLOR[1], COLOR[0], 3), np.uint8)
    rgb[..., 0] = (np.arange(COLOR[0]) % 256).astype(np.uint8)

    def frame(i):
        push(ds, profiles[0], depth, 2, i)
        push(cs, profiles[1], rgb, 3, i)

    record(path, sd, n, frame)
    return rgb


def test_hd_colour_with_smaller_depth_is_aligned_at_every_colour_pixel(tmp_path):
    path = tmp_path / "hd.db3"
    rgb = _record(path, 3)
    src = open_source(path, poses="recording")
    k = src.intrinsics
    assert (k.width, k.height, k.fx, k.cx) == (1280, 720, 910.0, 640.5)  # the colour camera's
    frames = list(src)
    src.close()
    assert len(frames) >= 2
    truth = plane_depth(*COLOR, shift_x=BASELINE)
    # where the depth camera sees the plane (it is narrower than the colour camera: ~86 % of its width)
    a = (np.arange(COLOR[0]) - COLOR[4]) / COLOR[2]
    xs = truth[0] * a + BASELINE  # depth-camera x of the point seen at each colour column
    seen = np.abs(xs / (truth[0]) * DEPTH[2]) < DEPTH[4] - 2
    for f in frames:
        assert f.rgb.shape == (720, 1280, 3) and f.depth.shape == (720, 1280)
        assert np.array_equal(f.rgb, rgb)
        inner = f.depth[:, seen]
        assert (inner > 0).mean() > 0.99, f"frame {f.index}: {(inner == 0).mean():.1%} of the colour pixels lack depth"
        err = np.abs(inner - truth[:, seen])[inner > 0]
        # within 1 % of the depth: mm rounding and nearest-pixel resampling of a sloped plane
        assert np.percentile(err, 99) < 0.01 * Z0, np.percentile(err, 99)
