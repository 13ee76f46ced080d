"""A bad-input corpus: one generated fault at a time (empty, truncated, random bytes, wrong size,
NaN / garbage pose, wrong-type manifest value, unwritable outputs, out-of-range frames) in small
7-Scenes, TUM and manifest recordings, plus broken RealSense files. Each case ends in one of two
outcomes: exit code 2 with the file named, or a counted skip naming the file and the frame; never
a traceback, and never an empty map written over a good one."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

import gen_recordings as g
from conftest import run_main
from semmap_core.recording import open_source

READERS = ("7scenes", "tum", "manifest")
BAD = 2  # the frame broken in the frame-level cases
GOOD_MAP = '{"objects": [], "frames": 99, "good": true}'


def make(reader: str, root: Path) -> Path:
    if reader == "7scenes":
        return g.sevenscenes(root, n=6)
    if reader == "tum":
        return g.tum(root, n=6)
    return g.manifest(root, n=6)


def image_file(reader: str, rec: Path, i: int, kind: str) -> Path:
    if reader == "7scenes":
        return g.seven_file(rec, i, "color.jpg" if kind == "color" else "depth.png")
    if reader == "tum":
        return g.tum_file(rec, i, "rgb" if kind == "color" else "depth")
    return rec.parent / "frames" / (f"c{i:04d}.jpg" if kind == "color" else f"d{i:04d}.png")


def pose_file(reader: str, rec: Path) -> Path:
    return {"7scenes": g.seven_file(rec, BAD, "pose.txt"), "tum": rec / "groundtruth.txt",
            "manifest": rec.parent / "poses.txt"}[reader]


def _wrong_size(p: Path) -> None:
    bgr, depth = g.image_pair(0, 32, 24)
    img = bgr if p.suffix == ".jpg" or "color" in p.name or p.parent.name == "rgb" else depth
    ok, buf = cv2.imencode(p.suffix, img)
    p.write_bytes(buf.tobytes())


FILE_FAULTS = {
    "empty": lambda p: p.write_bytes(b""),
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "random bytes": lambda p: p.write_bytes(np.random.default_rng(7).integers(0, 256, 600, np.uint8).tobytes()),
    "wrong size": _wrong_size,
}


def semmap(monkeypatch, capsys, *args) -> tuple[int, str]:
    code, out, err = run_main(monkeypatch, capsys, args, columns=500)
    text = " ".join((out + err).split())
    assert "Traceback" not in text, text
    return code, text


def assert_exit_2_naming(monkeypatch, capsys, path: Path, *args) -> str:
    code, text = semmap(monkeypatch, capsys, *args)
    assert code == 2 and str(path) in text, text
    return text


# ---- a bad frame inside a good recording: skipped, counted, file and frame named -------------
@pytest.mark.parametrize("fault", list(FILE_FAULTS))
@pytest.mark.parametrize("kind", ["color", "depth"])
@pytest.mark.parametrize("reader", READERS)
def test_bad_image_is_a_counted_skip_naming_file_and_frame(tmp_path, monkeypatch, capsys, reader, kind, fault):
    rec = make(reader, tmp_path / "rec")
    bad = image_file(reader, rec, BAD, kind)
    FILE_FAULTS[fault](bad)
    src = open_source(rec)
    frames = [f.index for f in src]
    assert frames == [i for i in range(6) if i != BAD]
    assert [(s.frame, s.path) for s in src.skipped] == [(BAD, str(bad))]
    code, text = semmap(monkeypatch, capsys, "info", rec, "--json")
    assert code == 0
    skipped = json.loads(text[text.index("{"):])["skipped"]
    assert [(s["frame"], s["path"]) for s in skipped] == [(BAD, str(bad))]


@pytest.mark.parametrize("reader", READERS)
def test_a_run_over_a_bad_frame_counts_it_and_writes_the_map(tmp_path, monkeypatch, capsys, reader):
    rec = make(reader, tmp_path / "rec")
    bad = image_file(reader, rec, BAD, "color")
    FILE_FAULTS["random bytes"](bad)
    out = tmp_path / "map.json"
    code, text = semmap(monkeypatch, capsys, "run", rec, "-d", "motion", "--export-map", out)
    assert code == 0 and "5 frames in" in text and "1 frames skipped" in text
    m = json.loads(out.read_text())
    assert m["frames"] == 5 and [(s["frame"], s["path"]) for s in m["skipped_frames"]] == [(BAD, str(bad))]


@pytest.mark.parametrize("reader", READERS)
def test_every_image_bad_is_exit_2_naming_the_first(tmp_path, monkeypatch, capsys, reader):
    rec = make(reader, tmp_path / "rec")
    for i in range(6):
        image_file(reader, rec, i, "color").write_bytes(b"")
    out = tmp_path / "map.json"
    out.write_text(GOOD_MAP)
    assert_exit_2_naming(monkeypatch, capsys, image_file(reader, rec, 0, "color"), "run", rec, "-d", "motion",
                         "--export-map", out)
    assert json.loads(out.read_text())["good"] is True


# ---- poses ----------------------------------------------------------------------------------
POSE_FAULTS = {
    "NaN": lambda text: text.replace("0.00000000", "nan", 1) if "0.00000000" in text else
    text.replace(" 0 0 0 0 1", " nan 0 0 0 1", 1),
    "garbage": lambda text: "this is not a pose\n" + text[len(text) // 3:],
    "empty": lambda text: "",
}


@pytest.mark.parametrize("fault", list(POSE_FAULTS))
@pytest.mark.parametrize("reader", READERS)
def test_bad_pose(tmp_path, monkeypatch, capsys, reader, fault):
    """7-Scenes has a pose file per frame: a bad one is a skip. TUM's ground truth and a
    manifest's pose file hold every frame's pose: a bad one refuses the recording."""
    rec = make(reader, tmp_path / "rec")
    p = pose_file(reader, rec)
    p.write_text(POSE_FAULTS[fault](p.read_text()))
    if reader == "7scenes":
        src = open_source(rec)
        assert [f.index for f in src] == [i for i in range(6) if i != BAD]
        assert [(s.frame, s.path) for s in src.skipped] == [(BAD, str(p))]
    else:
        text = assert_exit_2_naming(monkeypatch, capsys, p, "info", rec)
        assert "pose" in text or "line" in text


def test_a_frame_without_a_pose_in_the_manifest_pose_file_is_skipped(tmp_path):
    rec = make("manifest", tmp_path / "rec")
    p = pose_file("manifest", rec)
    p.write_text("\n".join(line for line in p.read_text().splitlines() if not line.startswith(f"{BAD} ")))
    src = open_source(rec)
    assert [f.index for f in src] == [0, 1, 3, 4, 5]
    assert [(s.frame, s.path) for s in src.skipped] == [(BAD, str(p.resolve()))]


# ---- the recording's own description files ----------------------------------------------------
def _description_files(reader: str, rec: Path) -> list[Path]:
    if reader == "7scenes":
        return [rec / "camera-intrinsics.txt"]
    if reader == "tum":
        return [rec / "rgb.txt", rec / "depth.txt"]
    return [rec]  # the manifest itself


@pytest.mark.parametrize("fault", ["empty", "random bytes", "truncated"])
@pytest.mark.parametrize("reader", READERS)
def test_bad_description_file_is_exit_2_naming_it(tmp_path, monkeypatch, capsys, reader, fault):
    rec = make(reader, tmp_path / "rec")
    for p in _description_files(reader, rec):
        original = p.read_bytes()
        FILE_FAULTS[fault](p)
        if reader == "manifest" and fault == "truncated":
            p.write_bytes(original[: original.index(b"[color_intrinsics]")] + b"[color_intr")
        if reader == "tum" and fault == "truncated":
            # a list cut mid-line: the frames before it read, the cut line's file is a named skip
            code, text = semmap(monkeypatch, capsys, "info", rec, "--json")
            data = json.loads(text[text.index("{"):])
            assert code == 0 and data["frames"] == 3
            assert [s["frame"] for s in data["skipped"]] == [2] and "file not found" in data["skipped"][0]["reason"]
        else:
            assert_exit_2_naming(monkeypatch, capsys, p, "info", rec)
        p.write_bytes(original)


@pytest.mark.parametrize("key,value", [("depth_scale", '"abc"'), ("frame_rate", '"fast"'), ("folder", "3"),
                                       ("poses", "5"), ("first", '"x"'), ("static_camera", '"false"'),
                                       ("depth_invalid", "[1]"), ("last", "true")])
def test_wrong_type_manifest_value_is_exit_2_naming_manifest_and_key(tmp_path, monkeypatch, capsys, key, value):
    rec = g.manifest(tmp_path / "rec", keys={key: value})
    text = assert_exit_2_naming(monkeypatch, capsys, rec, "info", rec)
    assert key in text


# ---- RealSense and robot-log files (whichever reader takes them) ---------------------------------
@pytest.mark.parametrize("fault", ["empty", "random bytes", "truncated"])
@pytest.mark.parametrize("ext", [".bag", ".db3", ".mcap"])
def test_bad_bag_file_is_exit_2_naming_it(shared, tmp_path, monkeypatch, capsys, fault, ext):
    p = tmp_path / f"broken{ext}"
    if fault == "truncated":
        if ext != ".bag":
            pytest.skip(f"no {ext} in the shared data to cut")
        data = (shared / "data" / "realsense" / "redkitchen-30f-pose.bag").read_bytes()
        p.write_bytes(data[: len(data) // 2])
    else:
        p.write_bytes(b"")
        FILE_FAULTS[fault](p)
    assert_exit_2_naming(monkeypatch, capsys, p, "info", p)


# ---- outputs and frame ranges: refused before the first frame, the good map kept -----------------
@pytest.mark.parametrize("reader", READERS)
def test_unwritable_outputs_and_out_of_range_frames(tmp_path, monkeypatch, capsys, reader):
    rec = make(reader, tmp_path / "rec")
    good = tmp_path / "good.json"
    good.write_text(GOOD_MAP)
    (tmp_path / "a_dir").mkdir()
    (tmp_path / "a_file").write_text("x")
    cases = [
        (tmp_path / "a_dir", ["--export-map", tmp_path / "a_dir"]),
        (tmp_path / "a_file" / "m.json", ["--export-map", tmp_path / "a_file" / "m.json"]),
        (tmp_path / "missing" / "r.rrd", ["--save", tmp_path / "missing" / "r.rrd", "--export-map", good]),
        (tmp_path / "a_dir", ["--export-mesh", tmp_path / "a_dir", "--export-map", good]),
    ]
    for path, args in cases:
        text = assert_exit_2_naming(monkeypatch, capsys, path, "run", rec, "-d", "motion", *args)
        assert "frames in" not in text  # before the first frame
    for frames in ("6:9", "100:200"):
        text = assert_exit_2_naming(monkeypatch, capsys, rec, "run", rec, "-d", "motion", "--frames", frames,
                                    "--export-map", good)
        assert "numbered 0 to 5" in text
    assert json.loads(good.read_text())["good"] is True


def test_manifest_first_last_outside_the_frames_names_them(tmp_path, monkeypatch, capsys):
    rec = g.manifest(tmp_path / "rec", keys={"first": "10", "last": "20"})
    text = assert_exit_2_naming(monkeypatch, capsys, rec, "info", rec)
    assert "first = 10" in text and "numbered 0 to 5" in text


# ---- robot logs (ROS .bag / .mcap, semmap_core/sources/rosbag/) ---------------------------------
ROBOT_LOG_FAULTS = {  # a whole-log fault: exit 2, the file and the fault named
    "unknown colour encoding": (dict(color="yuv422"), "yuv422"),
    "missing CameraInfo": (dict(info=False), "CameraInfo"),
    "depth not registered to colour": (dict(depth="32x24"), "registered to colour"),
}


@pytest.mark.parametrize("fault", list(ROBOT_LOG_FAULTS))
@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_bad_robot_log_is_exit_2_naming_it(tmp_path, monkeypatch, capsys, kind, fault):
    gr = pytest.importorskip("gen_rosbags")
    spec, words = ROBOT_LOG_FAULTS[fault]
    log = gr.write(tmp_path / ("log.bag" if kind == "ros1" else "log"), kind, gr.Log(**spec))
    text = assert_exit_2_naming(monkeypatch, capsys, log, "info", log)
    assert words in text


@pytest.mark.parametrize("fault", ["empty", "random bytes", "truncated"])
@pytest.mark.parametrize("name", ["log.bag", "log.mcap"])
def test_broken_robot_log_file_is_exit_2_naming_it(tmp_path, monkeypatch, capsys, fault, name):
    gr = pytest.importorskip("gen_rosbags")
    p = gr.write(tmp_path / name, "ros1" if name.endswith(".bag") else "bare-mcap")
    FILE_FAULTS[fault](p)
    assert_exit_2_naming(monkeypatch, capsys, p, "info", p)


def test_a_broken_chunk_in_a_robot_log_is_a_counted_skip(tmp_path, monkeypatch, capsys):
    gr = pytest.importorskip("gen_rosbags")
    log = gr.write(tmp_path / "log.bag", "ros1", gr.Log(n=8, chunk_bytes=2000))
    gr.break_chunk(log, BAD)
    src = open_source(log)
    assert len(src) == 8 and [f.index for f in src] == [i for i in range(8) if i != BAD]
    assert [(s.frame, s.path) for s in src.skipped] == [(BAD, str(log))]
    out = tmp_path / "map.json"
    code, text = semmap(monkeypatch, capsys, "run", log, "-d", "motion", "--export-map", out)
    assert code == 0 and "7 frames in" in text and "1 frames skipped" in text
    assert [(s["frame"], s["path"]) for s in json.loads(out.read_text())["skipped_frames"]] == [(BAD, str(log))]


@pytest.mark.parametrize("bad", ["not a rotation", "NaN translation"])
def test_bad_pose_stream_sample_is_a_counted_skip(shared, monkeypatch, bad):
    """A RealSense pose-stream sample that is no pose (zero or NaN quaternion, NaN position): the
    frame is skipped and named, the others read (as a bad pose file is in the file readers)."""
    pytest.importorskip("pyrealsense2")
    from semmap_core.sources import realsense

    bag = shared / "data" / "realsense" / "redkitchen-30f-pose.bag"
    real = realsense.RealSenseRecording._pose_at

    def broken(poses, t):
        if abs(t - 3 / 30) > 1e-3:
            return real(poses, t)
        if bad == "not a rotation":
            raise ValueError("quaternion has zero or non-finite norm")
        T = real(poses, t)
        T[0, 3] = np.nan
        return T

    monkeypatch.setattr(realsense.RealSenseRecording, "_pose_at", staticmethod(broken))
    src = open_source(bag)
    frames = [f.index for f in src]
    assert len(frames) == 29 and 3 not in frames
    (skip,) = src.skipped
    assert skip.frame == 3 and skip.path == str(bag) and "pose" in skip.reason
