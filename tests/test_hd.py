"""HD frames (semmap_app.hd: a recording's frames upscaled 2x and centre-cropped to 1280x720) and
the stages that must not depend on the camera's resolution: the motion detector's working
resolution, the map's segments."""
from __future__ import annotations

import numpy as np
import pytest

from semmap_core.config import MotionConfig, PipelineConfig
from semmap_core.detectors.motion import MotionDetector
from semmap_core.frame import Frame, Intrinsics
from semmap_core.recording import open_source

from semmap_app.hd import UpscaledSource, parse_size, upscale_frame, write_hd_copy


def _kitchen(shared, start, stop, hd):
    src = open_source(str(shared / "data" / "7scenes-redkitchen"), poses="recording")
    frames = (f for f in (UpscaledSource(src) if hd else src) if start <= f.index < stop)
    return src, frames


def test_upscaled_frame_keeps_every_pixel_on_its_ray():
    """An HD pixel back-projects (with its depth) to the 3D point of the source pixel it came from."""
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    depth = rng.uniform(0.5, 4.0, (480, 640)).astype(np.float32)
    k = Intrinsics(640, 480, 585.0, 580.0, 320.0, 240.0)
    f = Frame(3, 0.1, rgb, depth, k, rgb_jpeg=b"x", depth_png=b"y")
    hd = upscale_frame(f)
    assert hd.rgb.shape == (720, 1280, 3) and hd.depth.shape == (720, 1280)
    assert hd.rgb_jpeg is None and hd.depth_png is None  # the files no longer hold these images
    K = hd.intrinsics
    assert (K.width, K.height, K.fx, K.fy) == (1280, 720, 1170.0, 1160.0)
    for v, u in ((0, 0), (359, 640), (719, 1279), (100, 7)):
        z = hd.depth[v, u]
        su, sv = u // 2, (v + 120) // 2  # source pixel (the crop drops 120 rows of the 960)
        assert z == depth[sv, su]
        p_hd = np.array([(u - K.cx) / K.fx, (v - K.cy) / K.fy]) * z
        p_src = np.array([(su - k.cx) / k.fx, (sv - k.cy) / k.fy]) * z
        # within half a source pixel (an HD pixel is a quarter of one off the source pixel's centre)
        assert np.all(np.abs(p_hd - p_src) <= 0.26 / np.array([k.fx, k.fy]) * z)
    with pytest.raises(ValueError, match="larger than"):
        upscale_frame(f, (1400, 720))
    assert parse_size("848x480") == (848, 480)
    with pytest.raises(ValueError, match="WIDTHxHEIGHT"):
        parse_size("hd")


def test_motion_boxes_at_hd_come_back_in_camera_pixels():
    """A square moving over texture in a 1280x720 image: the detector works at 640 px, its boxes
    are exactly those of the same images shrunk to 640x360, doubled, and lie on the square in
    the 1280x720 image."""
    import cv2

    rng = np.random.default_rng(1)
    tex = cv2.GaussianBlur(rng.integers(0, 255, (720, 1280), dtype=np.uint8), (0, 0), 6)
    tex = np.dstack([cv2.normalize(tex, None, 30, 200, cv2.NORM_MINMAX)] * 3)
    checker = np.where((np.indices((128, 128)) // 16).sum(axis=0) % 2 == 0, 230, 20).astype(np.uint8)[..., None]
    det, small = MotionDetector(MotionConfig()), MotionDetector(MotionConfig())
    k, k_small = Intrinsics(1280, 720, 1170, 1170, 640, 360), Intrinsics(640, 360, 585, 585, 320, 180)
    found = 0
    for i in range(12):
        img = tex.copy()
        x = 400 + 12 * i
        img[400:528, x:x + 128] = checker
        dets = det.detect(Frame(i, i / 30, img, np.zeros((720, 1280), np.float32), k))
        assert det.last_mask.shape == (360, 640)  # the working resolution
        shrunk = cv2.resize(img, (640, 360), interpolation=cv2.INTER_AREA)
        ref = small.detect(Frame(i, i / 30, shrunk, np.zeros((360, 640), np.float32), k_small))
        assert [d.box.tolist() for d in dets] == [(d.box * 2).tolist() for d in ref], f"frame {i}"
        for d in dets:  # on the square's path (its edges and the ground it uncovers), in HD pixels
            assert 400 - 16 <= d.box[0] < d.box[2] <= x + 128 + 16 and 384 <= d.box[1] < d.box[3] <= 544, (i, d.box)
        found += bool(dets) if i >= 5 else 0
    assert found == 7  # every frame once the model is old enough


def test_no_motion_false_alarms_at_hd_on_the_static_kitchen(shared):
    """Kitchen frames 0-65 at 1280x720: at the working resolution no motion box, as at
    640x480; the unscaled detector (working_width 0) flags static texture within 16 frames."""
    counts = {}
    for label, width, hd, start in (("640x480", 640, False, 0), ("hd", 640, True, 0), ("hd unscaled", 0, True, 50)):
        src, frames = _kitchen(shared, start, 66, hd)
        det = MotionDetector(MotionConfig(working_width=width))
        counts[label] = sum(len(det.detect(f)) for f in frames)
        src.close()
    assert counts["640x480"] == 0 and counts["hd"] == 0, counts
    assert counts["hd unscaled"] > 0, counts  # what the working resolution is for


def test_hd_run_maps_the_same_segments(shared, tmp_path):
    """YOLOX + motion + segmentation on kitchen frames 0-5 at 1280x720 and on the same view at its
    own resolution (the 640x360 middle of the 640x480 frames): the same objects segmented, at
    the same places. Which of two detections sharing a cluster keeps it (the best-fitting box)
    may tip either way at another resolution: most, not all, segments must pair up."""
    from semmap_core.detectors import build_detectors
    from semmap_core.pipeline import Pipeline

    model = shared / "models" / "yolox-nano" / "yolox_nano.onnx"
    cfg = PipelineConfig().with_value("detectors.yolox.model", str(model))
    seen = {}
    for label, size, factor in (("crop", (640, 360), 1), ("hd", (1280, 720), 2)):
        src = open_source(str(shared / "data" / "7scenes-redkitchen"), poses="recording")
        pipe = Pipeline(cfg, build_detectors("yolox,motion", cfg))
        seen[label] = [pipe.process(f).segments for f, _ in zip(UpscaledSource(src, size, factor), range(6))]
        pipe.close()
        src.close()
    paired = total = 0
    for small, big in zip(seen["crop"], seen["hd"]):
        assert big, "no segment at HD"
        for s in big:
            total += 1
            d = [np.linalg.norm(t.center - s.center) for t in small if t.detection.class_id == s.detection.class_id]
            paired += bool(d) and min(d) < 0.05
    assert paired >= 0.8 * total, (paired, total)
    hd_copy = write_hd_copy(shared / "data" / "7scenes-redkitchen", tmp_path / "hd", range(2, 4))
    with open_source(str(hd_copy)) as copy:
        got = list(copy)
    assert [f.index for f in got] == [2, 3] and got[0].rgb.shape == (720, 1280, 3)
    assert copy.intrinsics.fx == 1170.0 and copy.has_poses


def test_tsdf_integrates_an_hd_frame_at_the_vga_cost(shared):
    """The obstacle layer's stride grows with the camera (4 at 1280 px against 2 at 640): an HD
    frame made from a kitchen frame gives about as many surface points as the frame itself, on
    the same surfaces."""
    from scipy.spatial import cKDTree

    from semmap_core.layers.obstacles import ObstacleLayer

    cfg = PipelineConfig().layers.obstacles
    src = open_source(str(shared / "data" / "7scenes-redkitchen"), poses="recording")
    frame = next(iter(src))
    src.close()
    clouds = {}
    for label, f in (("vga", frame), ("hd", upscale_frame(frame))):
        layer = ObstacleLayer(cfg)
        for _ in range(2):  # points are extracted where the weight is above 1
            assert layer.integrate(f)
        clouds[label] = layer.points()[0]
    assert ObstacleLayer(cfg).stride_for(1280) == 4 and ObstacleLayer(cfg).stride_for(640) == cfg.stride == 2
    vga, hd = clouds["vga"], clouds["hd"]
    # the HD view is the middle 640x360 of the 640x480 one: 3/4 of its rows
    assert 0.6 * len(vga) < len(hd) < 1.0 * len(vga), (len(vga), len(hd))
    dist, _ = cKDTree(vga).query(hd)
    assert np.median(dist) < 0.5 * cfg.voxel_size, np.median(dist)
