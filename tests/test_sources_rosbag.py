"""Robot-log reader (semmap_core/sources/rosbag/): the shared ROS2 .mcap and ROS1 .bag logs of
the kitchen give the 7-Scenes frames and map; small logs written here with rosbags' writers cover
the containers, encodings, pose sources and topic choice (bad logs: tests/test_bad_inputs.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

pytest.importorskip("rosbags")

import gen_recordings as g  # noqa: E402
import gen_rosbags as gr  # noqa: E402
from conftest import run_main  # noqa: E402
from semmap_core.errors import RecordingError  # noqa: E402
from semmap_core.recording import open_source  # noqa: E402
from semmap_core.sources.rosbag import RosbagSource, is_realsense_log  # noqa: E402

MODEL = "models/yolox-nano/yolox_nano.onnx"


def semmap(monkeypatch, capsys, *args) -> tuple[int, str]:
    code, out, err = run_main(monkeypatch, capsys, args, columns=500)
    return code, out + err


# ---- the shared kitchen logs -------------------------------------------------------------------
def _map(frames, shared) -> list[tuple[str, np.ndarray]]:
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors import build_detectors
    from semmap_core.pipeline import Pipeline

    cfg = PipelineConfig().with_value("detectors.yolox.model", str(shared / MODEL))
    pipe = Pipeline(cfg, build_detectors("yolox,motion", cfg))
    try:
        for f in frames:
            pipe.process(f)
        return sorted(((o.class_name, np.asarray(o.position, float)) for o in pipe.map.objects()),
                      key=lambda o: (o[0], *o[1]))
    finally:
        pipe.close()


@pytest.mark.parametrize("log,first", [("kitchen-ros2", 0), ("kitchen-ros1.bag", 30)])
def test_shared_log_gives_the_7scenes_frames_and_map(shared, log, first):
    from semmap_core.sources.sevenscenes import SevenScenesSource

    # The log keeps no frame numbers: the ROS1 log (7-Scenes frames 30-59) is numbered from 0 and
    # still maps exactly as those frames do (nothing in the mapping depends on the numbering).
    src = open_source(shared / "data" / "robot-logs" / log)
    assert isinstance(src, RosbagSource) and src.pose_source == "tf"
    assert src.picked["color"].startswith("/camera/color/image_raw/compressed ")
    assert src.picked["depth"].startswith("/camera/aligned_depth_to_color/image_raw ")
    assert src.picked["info"].startswith("/camera/color/camera_info ")
    assert "odom -> camera_color_optical_frame" in src.picked["poses"]
    ref = [f for f in SevenScenesSource(str(shared / "data" / "7scenes-redkitchen"), frames=first + 30)
           if f.index >= first]
    frames = list(src)
    assert len(frames) == 30 and not src.skipped and src.intrinsics == ref[0].intrinsics
    for f, r in zip(frames, ref):
        assert f.index == r.index - first and f.timestamp == pytest.approx(r.timestamp - first / 30, abs=1e-6)
        assert f.rgb_jpeg == r.rgb_jpeg and np.array_equal(f.rgb, r.rgb)  # the original JPEG, passed on
        assert np.array_equal(f.depth, r.depth)
        assert np.abs(f.world_from_camera - r.world_from_camera).max() < 1e-4  # the quaternion round trip
    a, b = _map(frames, shared), _map(ref, shared)
    assert [c for c, _ in a] == [c for c, _ in b] and a  # a map to compare: not empty
    assert max(np.abs(p - q).max() for (_, p), (_, q) in zip(a, b)) < 0.01


@pytest.mark.parametrize("kind,color", [("db3", "rgb8"), ("mcap", "jpeg"), ("ros1", "bgr8")])
def test_held_out_kitchen_frames_written_here_map_as_7scenes(shared, tmp_path, kind, color):
    """Other frames (60-79) in other containers and encodings, through odom -> base_link -> camera."""
    from semmap_core.sources.sevenscenes import SevenScenesSource

    ref = [f for f in SevenScenesSource(str(shared / "data" / "7scenes-redkitchen"), frames=80) if f.index >= 60]
    frames = [(np.ascontiguousarray(f.rgb[:, :, ::-1]), np.rint(f.depth * 1000).astype(np.uint16), f.world_from_camera,
               f.rgb_jpeg) for f in ref]
    k = ref[0].intrinsics
    log = gr.write(tmp_path / ("log.bag" if kind == "ros1" else "log"), kind,
                   gr.Log(frames=frames, K=(k.fx, k.fy, k.cx, k.cy), color=color))
    src = open_source(log, first_frame=60)
    got = list(src)
    assert [f.index for f in got] == [f.index for f in ref] and src.intrinsics == k
    for f, r in zip(got, ref):
        assert np.array_equal(f.rgb, r.rgb) and np.array_equal(f.depth, r.depth)
        assert (f.rgb_jpeg == r.rgb_jpeg) if color == "jpeg" else f.rgb_jpeg is None
        assert np.abs(f.world_from_camera - r.world_from_camera).max() < 1e-4
    a, b = _map(got, shared), _map(ref, shared)
    assert [c for c, _ in a] == [c for c, _ in b] and a
    assert max(np.abs(p - q).max() for (_, p), (_, q) in zip(a, b)) < 0.01


def test_info_lists_topics_and_what_it_picked(shared, monkeypatch, capsys):
    code, text = semmap(monkeypatch, capsys, "info", shared / "data" / "robot-logs" / "kitchen-ros2", "--json")
    assert code == 0
    data = json.loads(text[text.index("{"):])
    assert data["reader"] == "RosbagSource" and data["frames"] == 30 and data["poses"]
    assert "/tf: tf2_msgs/msg/TFMessage, 30 messages" in data["topics"]
    assert "/camera/color/image_raw/compressed: sensor_msgs/msg/CompressedImage, 30 messages, jpeg" in data["topics"]
    assert any(p.startswith("color: /camera/color/image_raw/compressed (the only colour image topic)")
               for p in data["picked"])


def test_a_realsense_bag_still_goes_to_its_own_reader(shared):
    bag = shared / "data" / "realsense" / "redkitchen-30f-pose.bag"
    assert is_realsense_log(bag)
    pytest.importorskip("pyrealsense2")
    assert type(open_source(bag)).__name__ == "RealSenseRecording"


# ---- generated logs -------------------------------------------------------------------------------
@pytest.mark.parametrize("kind,name", [("ros1", "log.bag"), ("db3", "log"), ("mcap", "log"), ("bare-mcap", "log.mcap")])
def test_containers_give_frames_poses_through_a_static_tf(tmp_path, kind, name):
    src = open_source(gr.write(tmp_path / name, kind))
    assert isinstance(src, RosbagSource) and len(src) == 6 and src.frame_span() == (0, 5)
    assert src.picked["poses"].startswith("/tf chain odom -> base_link -> camera_color_optical_frame")
    assert src.intrinsics.as_dict() == {"width": g.W, "height": g.H, "fx": g.K[0], "fy": g.K[1], "cx": g.K[2], "cy": g.K[3]}
    frames = list(src)
    assert [f.index for f in frames] == list(range(6)) and not src.skipped
    for f in frames:
        bgr, mm = g.image_pair(f.index)
        assert f.timestamp == pytest.approx(f.index / gr.RATE, abs=1e-6)
        assert f.rgb_jpeg == g.jpeg(bgr)
        assert np.array_equal(f.depth, mm.astype(np.float32) / 1000)
        assert np.allclose(f.world_from_camera, gr.cam_pose(f.index), atol=1e-9)


@pytest.mark.parametrize("color", ["rgb8", "bgr8", "mono8", "png"])
def test_colour_encodings(tmp_path, color):
    src = open_source(gr.write(tmp_path / "log", "mcap", gr.Log(color=color)))
    f = next(iter(src))
    bgr, _ = g.image_pair(0)
    want = bgr[:, :, ::-1] if color != "mono8" else np.repeat(
        __import__("cv2").cvtColor(bgr, __import__("cv2").COLOR_BGR2GRAY)[:, :, None], 3, axis=2)
    assert np.array_equal(f.rgb, want) and f.rgb_jpeg is None  # only an unmodified JPEG is passed on


@pytest.mark.parametrize("depth", ["32FC1", "compressedDepth", "compressedDepth32"])
def test_depth_encodings(tmp_path, depth):
    src = open_source(gr.write(tmp_path / "log.bag", "ros1", gr.Log(depth=depth)))
    f = next(iter(src))
    _, mm = g.image_pair(0)
    atol = 2e-3 if depth == "compressedDepth32" else 1e-6  # the inverse-depth quantisation: ~0.4 mm at 2 m
    assert np.allclose(f.depth, mm / 1000.0, atol=atol) and f.depth.dtype == np.float32


@pytest.mark.parametrize("poses,frame", [("odometry", "odom"), ("odometry-base", "odom"), ("posestamped", "map")])
def test_pose_topics(tmp_path, poses, frame):
    src = open_source(gr.write(tmp_path / "log", "db3", gr.Log(poses=poses)))
    assert src.pose_source == "pose topic" and src.pose_frame == frame
    assert ("then /tf base_link -> camera_color_optical_frame" in src.picked["poses"]) == (poses == "odometry-base")
    for f in src:
        assert np.allclose(f.world_from_camera, gr.cam_pose(f.index), atol=1e-9)


def test_pose_frame_option_and_no_poses(tmp_path):
    log = gr.write(tmp_path / "log.bag", "ros1")
    src = open_source(log, pose_frame="base_link")
    f = next(iter(src))
    assert np.allclose(f.world_from_camera[:3, 3], [0.1, 0.0, 0.3])  # the static base_link -> camera transform
    with pytest.raises(RecordingError, match="--pose-frame map: /tf has no chain.*base_link, odom"):
        open_source(log, pose_frame="map")
    bare = gr.write(tmp_path / "none.bag", "ros1", gr.Log(poses="none"))
    assert not open_source(bare, poses="recording").has_poses
    assert type(open_source(bare)).__name__ == "OdometrySource"  # no poses: odometry, as for other readers


def test_topic_choice(tmp_path):
    two = gr.write(tmp_path / "two.bag", "ros1", gr.Log(extra=[("/camera/left/image_raw/compressed", "color")]))
    with pytest.raises(RecordingError) as exc:
        open_source(two)
    msg = str(exc.value)
    assert str(two) in msg and "--color-topic" in msg
    assert "/camera/color/image_raw/compressed" in msg and "/camera/left/image_raw/compressed" in msg
    src = open_source(two, color_topic="/camera/left/image_raw/compressed")
    assert src.picked["color"] == "/camera/left/image_raw/compressed (given)" and len(list(src)) == 6
    with pytest.raises(RecordingError, match="--color-topic /nope: no such topic"):
        open_source(two, color_topic="/nope")
    # raw and compressed of one stream: the raw one
    both = gr.write(tmp_path / "both.bag", "ros1", gr.Log(color="rgb8", extra=[(gr.COLOR + "/compressed", "jpeg")]))
    assert open_source(both).picked["color"].startswith(gr.COLOR + " (raw and compressed")
    depths = gr.write(tmp_path / "depths.bag", "ros1", gr.Log(extra=[("/camera/depth/image_rect_raw", "depth")]))
    assert open_source(depths).picked["depth"] == f"{gr.DEPTH} (the only depth topic aligned to colour)"
    depths = gr.write(tmp_path / "aligned2.bag", "ros1", gr.Log(extra=[("/camera/aligned_depth_to_infra1/image_raw", "depth")]))
    with pytest.raises(RecordingError, match="several depth image topics, choose one with --depth-topic"):
        open_source(depths)
    assert open_source(depths, depth_topic=gr.DEPTH).picked["depth"] == f"{gr.DEPTH} (given)"


def test_cli_passes_the_topic_options(tmp_path, monkeypatch, capsys):
    two = gr.write(tmp_path / "two.bag", "ros1", gr.Log(extra=[("/camera/left/image_raw/compressed", "color")]))
    code, text = semmap(monkeypatch, capsys, "info", two)
    assert code == 2 and "--color-topic" in text
    code, text = semmap(monkeypatch, capsys, "info", two, "--json", "--color-topic", "/camera/left/image_raw/compressed")
    assert code == 0 and json.loads(text[text.index("{"):])["frames"] == 6
    out = tmp_path / "map.json"
    code, text = semmap(monkeypatch, capsys, "run", two, "-d", "motion", "--color-topic",
                        "/camera/left/image_raw/compressed", "--export-map", out)
    assert code == 0 and json.loads(out.read_text())["frames"] == 6


def test_manifest_keys_choose_the_topics(tmp_path):
    gr.write(tmp_path / "two.bag", "ros1", gr.Log(extra=[("/camera/left/image_raw/compressed", "color")]))
    m = tmp_path / "robot.manifest.toml"
    m.write_text('bag = "two.bag"\ncolor_topic = "/camera/left/image_raw/compressed"\nfirst_frame = 100\n')
    src = open_source(m)  # the bag's path is relative to the manifest
    assert isinstance(src, RosbagSource) and src.frame_span() == (100, 105)
    assert src.picked["color"] == "/camera/left/image_raw/compressed (given)" and [f.index for f in src] == list(range(100, 106))
    m.write_text('bag = "two.bag"\ncolor_topic = 3\n')
    with pytest.raises(RecordingError, match="key 'color_topic' must be a string"):
        open_source(m)


def test_eval_of_the_ros2_log_scores_as_the_7scenes_frames(shared, tmp_path, monkeypatch, capsys):
    kitchen = shared / "data" / "7scenes-redkitchen"
    common = ["--truth", kitchen / "truth.json", "--model", shared / MODEL]
    code, text = semmap(monkeypatch, capsys, "eval", shared / "data" / "robot-logs" / "kitchen-ros2", *common,
                        "--color-topic", "/camera/color/image_raw/compressed", "--json", tmp_path / "log.json")
    assert code == 0, text
    code, text = semmap(monkeypatch, capsys, "eval", kitchen, "--frames", "30", *common, "--json", tmp_path / "ref.json")
    assert code == 0, text
    got, ref = (json.loads((tmp_path / f"{n}.json").read_text()) for n in ("log", "ref"))
    assert got["frames"] == ref["frames"] == 30
    for k in ("precision", "recall", "f1", "matched", "map_objects"):
        assert got[k] == pytest.approx(ref[k], abs=1e-9), k
    assert got["position_error_m"] == pytest.approx(ref["position_error_m"], abs=0.01)


def test_info_reads_frames_without_counting_their_skips(tmp_path):
    """info() decodes the first frames for its depth statistics; a bad one among them is a skip
    only when the frames are read, not a side effect of asking for the info."""
    log = gr.write(tmp_path / "log.bag", "ros1", gr.Log(n=8, chunk_bytes=2000))
    gr.break_chunk(log, 2)
    src = open_source(log, poses="recording")
    info = src.info()
    assert info["frames"] == 8 and info["depth_sampled_frames"] == 7  # read past the broken part
    assert not src.skipped
    assert [f.index for f in src] == [0, 1, 3, 4, 5, 6, 7]
    assert [s.frame for s in src.skipped] == [2]
