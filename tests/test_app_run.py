"""``semmap run`` / ``semmap demo`` end to end on real and simulated recordings: the .rrd verifies
and holds every stage's entities with the expected types and counts on the ``frame`` timeline,
the map export agrees with the viewer, bad frames are skipped and reported, Ctrl-C still writes
a valid .rrd and the map, and the web viewer binds 127.0.0.1 only."""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from typer.testing import CliRunner

from semmap_app import rerun_logger as L
from semmap_app.cli import cli
from semmap_core.classes import class_name
from rs_record import intrinsics, push, record
from test_app_logger import at_frame, latest, read_rrd, texts, verify

MODEL = "models/yolox-nano/yolox_nano.onnx"


@pytest.fixture(autouse=True)
def _strict():
    rr.set_strict_mode(True)
    yield


def semmap(*args: str) -> str:
    """Run the CLI in-process; fail with its output if it does not exit 0."""
    res = CliRunner().invoke(cli, [str(a) for a in args])
    if res.exit_code != 0:
        raise AssertionError(f"semmap {' '.join(map(str, args))} -> {res.exit_code}\n{res.output}\n{res.exception!r}")
    return " ".join(res.output.split())  # unwrapped: rich wraps at the terminal width


def frames_of(rows: dict, entity: str) -> list[int]:
    return sorted({f for f, _ in rows.get(entity, []) if f is not None})


def check_stages(rows: dict, frames: list[int], detectors: list[str], map_json: dict,
                 depth: str = "EncodedDepthImage:blob", images: list[int] | None = None) -> None:
    """Every stage on its entity with its archetype, once per frame, colour and depth at the
    ``images`` frames (default: every frame); the map at the last frame equals the exported
    map. ``depth``: the depth image's component (PNG, or raw with ``depth_encoding="raw"``)."""
    images = frames if images is None else images
    for entity, comp in ((L.RGB, "EncodedImage:blob"), (L.DEPTH, depth)):
        got = sorted(f for f, c in rows.get(entity, []) if f is not None and comp in c)
        assert got == images, (entity, got)
    per_frame = {L.CAMERA: "Transform3D:translation", L.FUSED: "Boxes2D:half_sizes", L.TRACKED: "Boxes2D:half_sizes", L.CHOSEN: "Points3D:positions",
                 L.REJECTED: "Points3D:positions", L.SEGMENT_BOXES: "Boxes3D:half_sizes",
                 L.OBJECTS: "Boxes3D:centers", L.TRAJECTORIES: "LineStrips3D:strips",
                 "timings/total": "Scalars:scalars", "timings/segmentation": "Scalars:scalars",
                 "timings/map": "Scalars:scalars", "counts/objects": "Scalars:scalars"}
    per_frame.update({f"{L.DETECTIONS}/{d}": "Boxes2D:half_sizes" for d in detectors})
    per_frame.update({f"timings/detect.{d}": "Scalars:scalars" for d in detectors})
    for entity, comp in per_frame.items():
        got = sorted(f for f, c in rows.get(entity, []) if f is not None and comp in c)
        assert got == frames, (entity, got)
    assert latest(rows, L.IMAGE, "Pinhole:image_from_camera", frames[0]) is not None
    assert any("AnnotationContext:context" in c for f, c in rows["world"] if f is None)
    # Logged counts agree with the logged boxes, frame by frame.
    for f in frames:
        for d in detectors:
            n = len(at_frame(rows, f"{L.DETECTIONS}/{d}", "Boxes2D:half_sizes", f))
            assert at_frame(rows, f"counts/detections.{d}", "Scalars:scalars", f) == [n]
        assert at_frame(rows, "counts/objects", "Scalars:scalars", f) == [
            len(at_frame(rows, L.OBJECTS, "Boxes3D:centers", f))]
    # The 3D boxes at the last frame are the exported map's objects: same count, ids, classes.
    last = frames[-1]
    labels = at_frame(rows, L.OBJECTS, "Boxes3D:labels", last)
    details = at_frame(rows, L.OBJECTS, "details", last) or []  # the full text, per instance
    assert len(labels) == len(details) == len(map_json["objects"])
    assert sorted(at_frame(rows, L.OBJECTS, "object_id", last) or []) == sorted(o["id"] for o in map_json["objects"])
    for o in map_json["objects"]:
        want = f"{'dynamic ' if o['dynamic'] else ''}{o['class_name']} #{o['id']} p={o['persistence']:.2f}"
        # the text may go on with the object's top classes: "chair #6 p=1.00 [chair 0.66, bench 0.20]"
        assert any(lbl == want or lbl.startswith(want + " [") for lbl in details), (want, details)
        assert o["class_name"] in labels  # the drawn label: the class only
    centers = np.array(at_frame(rows, L.OBJECTS, "Boxes3D:centers", last)).reshape(-1, 3)
    exported = np.array([o["position"] for o in map_json["objects"]]).reshape(-1, 3)
    assert np.allclose(np.sort(centers, axis=0), np.sort(exported, axis=0), atol=1e-4)


# ---- 7-Scenes with YOLOX + motion --------------------------------------------------------
def test_run_7scenes_yolox_rrd_has_every_stage(shared, tmp_path):
    rrd, out = tmp_path / "kitchen.rrd", tmp_path / "map.json"
    log = semmap("run", shared / "data" / "7scenes-redkitchen", "--model", shared / MODEL, "--frames", "0:6",
                 "--save", rrd, "--export-map", out, "--image-every", "1")
    assert "6 frames" in log and "per-stage time" in log
    verify(rrd)
    rows = read_rrd(rrd)
    m = json.loads(out.read_text())
    assert m["frames"] == 6 and m["objects"]
    check_stages(rows, list(range(6)), ["yolox", "motion"], m)
    # The recording's own JPEG and PNG files are what the viewer gets, byte for byte.
    frames_dir = shared / "data" / "7scenes-redkitchen" / "frames"
    jpeg = np.asarray(at_frame(rows, L.RGB, "EncodedImage:blob", 4)[0], dtype=np.uint8).tobytes()
    assert jpeg == (frames_dir / "frame-000004.color.jpg").read_bytes()
    png = np.asarray(at_frame(rows, L.DEPTH, "EncodedDepthImage:blob", 4)[0], dtype=np.uint8).tobytes()
    assert png == (frames_dir / "frame-000004.depth.png").read_bytes()
    assert at_frame(rows, L.DEPTH, "EncodedDepthImage:meter", 4) == [1000.0]
    # Frame 0 (shared README): dining table 0.838, chair 0.741, cup 0.667, chair 0.530.
    yolox0 = at_frame(rows, f"{L.DETECTIONS}/yolox", "Boxes2D:labels", 0)
    assert sorted(lbl.rsplit(" ", 1)[0] for lbl in yolox0) == ["chair", "chair", "cup", "dining table"]
    # Camera pose = the recording's pose file.
    pose5 = np.loadtxt(shared / "data" / "7scenes-redkitchen" / "frames" / "frame-000005.pose.txt")
    assert np.allclose(at_frame(rows, L.CAMERA, "Transform3D:translation", 5)[0], pose5[:3, 3], atol=1e-5)
    # Tracked boxes carry SORT ids once confirmed (min_hits 3: from the 3rd frame on, or at once).
    assert any(lbl.startswith("#") for lbl in at_frame(rows, L.TRACKED, "Boxes2D:labels", 5))
    # Static kitchen: static objects in class colours, no dynamic ones.
    assert all(not o["dynamic"] for o in m["objects"])
    assert {class_name(o["class_id"]) for o in m["objects"]} <= {"chair", "cup", "dining table", "tv", "book",
                                                                  "bottle", "bowl", "potted plant", "oven",
                                                                  "microwave", "sink", "refrigerator", "vase"}


# ---- demo --------------------------------------------------------------------------------
def test_demo_save_needs_no_network_and_no_model(tmp_path, monkeypatch):
    monkeypatch.setenv("SEMMAP_CACHE", str(tmp_path / "empty-cache"))  # no model anywhere

    def no_network(self, address):
        raise OSError(f"network disabled in this test (connect to {address})")

    monkeypatch.setattr(socket.socket, "connect", no_network)
    rrd, out = tmp_path / "demo.rrd", tmp_path / "demo.json"
    semmap("demo", "--save", rrd, "--frames", "0:4", "--export-map", out)
    verify(rrd)
    rows = read_rrd(rrd)
    m = json.loads(out.read_text())
    check_stages(rows, list(range(4)), ["sim", "sim-motion"], m, images=[0])  # --image-every 4 by default


# The bar: `semmap demo --save` (900 frames) writes at most 150 MB. The demo's first 60 frames
# weigh less a frame than the whole run (fewer objects and segments in view: measured 105 KB
# against 125 KB, x1.19), so a 60-frame run must stay under the bar's share divided by 1.2.
DEMO_BAR_BYTES_PER_FRAME = 150e6 / 900 / 1.2


def test_demo_recording_size_is_under_the_bar_and_shows_every_stage(tmp_path):
    rrd, out = tmp_path / "demo.rrd", tmp_path / "demo.json"
    n = 60
    log = semmap("demo", "--save", rrd, "--frames", f"0:{n}", "--export-map", out)
    verify(rrd)
    size = rrd.stat().st_size
    assert size / n < DEMO_BAR_BYTES_PER_FRAME, f"{size / n / 1e3:.0f} KB per frame"
    # `semmap run` / `demo` say what the file weighs once it is closed.
    assert f"recording written to {rrd}: {size / 1e6:.1f} MB, {size / 1e3 / n:.0f} KB per frame ({n} frames)" in log
    rows = read_rrd(rrd)
    # Colour and depth (the simulator's noisy depth as 16-bit PNG, lossless to the mm) every 4th
    # frame, boxes, segments and the map every frame.
    check_stages(rows, list(range(n)), ["sim", "sim-motion"], json.loads(out.read_text()), images=list(range(0, n, 4)))
    assert at_frame(rows, L.DEPTH, "EncodedDepthImage:media_type", 8) == ["image/png"]
    assert len(at_frame(rows, L.CHOSEN, "Points3D:positions", n - 1)) > 100
    assert len(at_frame(rows, L.OBJECTS, "Boxes3D:centers", n - 1)) >= 3


# ---- a RealSense recording written here --------------------------------------------------
def _write_realsense_db3(path: Path, kitchen: Path, n: int) -> None:
    """7-Scenes frames (half size) recorded through a librealsense software device (no poses:
    the run gets them from RGB-D odometry)."""
    import cv2

    rs = pytest.importorskip("pyrealsense2")
    W, H = 320, 240
    sd = rs.software_device()
    ds, cs = sd.add_sensor("Stereo Module"), sd.add_sensor("RGB Camera")
    intr = intrinsics(W, H, 292.5, 292.5, 160.0, 120.0)
    profiles = []
    for sensor, kind, fmt, bpp, uid in ((ds, rs.stream.depth, rs.format.z16, 2, 0), (cs, rs.stream.color, rs.format.rgb8, 3, 1)):
        v = rs.video_stream()
        v.type, v.index, v.uid, v.width, v.height, v.fps, v.bpp, v.fmt = kind, 0, uid, W, H, 30, bpp, fmt
        v.intrinsics = intr
        profiles.append(sensor.add_video_stream(v))
    ds.add_read_only_option(rs.option.depth_units, 0.001)
    keep = []

    def frame(i):
        bgr = cv2.imread(str(kitchen / "frames" / f"frame-{i:06d}.color.jpg"))
        depth = cv2.imread(str(kitchen / "frames" / f"frame-{i:06d}.depth.png"), cv2.IMREAD_UNCHANGED)
        rgb = np.ascontiguousarray(cv2.resize(bgr, (W, H))[:, :, ::-1])
        depth = np.ascontiguousarray(cv2.resize(depth, (W, H), interpolation=cv2.INTER_NEAREST))
        keep.extend([rgb, depth])  # kept alive: the software frames point at these arrays
        push(ds, profiles[0], depth, 2, i)
        push(cs, profiles[1], rgb, 3, i)

    record(path, sd, n, frame)


def test_run_on_a_realsense_recording(shared, tmp_path):
    db3 = tmp_path / "kitchen.db3"
    _write_realsense_db3(db3, shared / "data" / "7scenes-redkitchen", 6)
    assert db3.is_file()
    rrd, out = tmp_path / "rs.rrd", tmp_path / "rs.json"
    semmap("run", db3, "--model", shared / MODEL, "--save", rrd, "--export-map", out, "--image-every", "1")
    verify(rrd)
    rows = read_rrd(rrd)
    frames = frames_of(rows, L.RGB)
    assert len(frames) >= 5  # every recorded frame (librealsense may hold back the last one)
    m = json.loads(out.read_text())
    check_stages(rows, frames, ["yolox", "motion"], m)
    assert latest(rows, L.IMAGE, "Pinhole:resolution", frames[0])[0] == pytest.approx([320, 240])


# ---- IST lab: people walking through --------------------------------------------------------
def test_run_ist_lab_dynamic_persons_have_trajectories(shared, tmp_path):
    from test_sources_manifest import write_ist_manifest

    manifest = write_ist_manifest(shared / "data" / "ist-lab-people", tmp_path)
    # The manifest says 1 frame per second (no timestamps); at the paper's dynamic survival rate
    # of 1.5 /s a person seen in every frame would still fall below 0.5 between two frames, so
    # this run gives dynamic objects a longer life. (--config is exercised on the way.)
    cfg = tmp_path / "ist.toml"
    cfg.write_text("[persistence]\ndynamic_rate = 0.1\n")
    rrd, out = tmp_path / "ist.rrd", tmp_path / "ist.json"
    semmap("run", manifest, "--model", shared / MODEL, "--config", cfg, "--frames", "30:38", "--save", rrd,
           "--export-map", out)
    verify(rrd)
    rows = read_rrd(rrd)
    m = json.loads(out.read_text())
    check_stages(rows, list(range(30, 38)), ["yolox", "motion"], m, images=[30, 34])
    persons = [o for o in m["objects"] + m["deleted"] if o["class_name"] == "person" and o["dynamic"]]
    assert persons and max(len(o["trajectory"]) for o in persons) >= 3
    # The viewer draws their trajectories (red), one strip per dynamic object with >= 2 points.
    strips = at_frame(rows, L.TRAJECTORIES, "LineStrips3D:strips", 37)
    moving = [o for o in m["objects"] if o["dynamic"] and len(o["trajectory"]) >= 2]
    assert len(strips) == len(moving) >= 1
    assert at_frame(rows, "counts/dynamic", "Scalars:scalars", 37) == [sum(o["dynamic"] for o in m["objects"])]
    assert "dynamic person" in " ".join(at_frame(rows, L.OBJECTS, "details", 37))


# ---- bad frames --------------------------------------------------------------------------
def test_run_with_bad_frames_skips_reports_and_writes_the_map(shared, tmp_path):
    kitchen = shared / "data" / "7scenes-redkitchen"
    root = tmp_path / "broken"
    (root / "frames").mkdir(parents=True)
    shutil.copy(kitchen / "camera-intrinsics.txt", root)
    for i in range(6):
        for ext in ("color.jpg", "depth.png", "pose.txt"):
            shutil.copy(kitchen / "frames" / f"frame-{i:06d}.{ext}", root / "frames")
    jpg = root / "frames" / "frame-000002.color.jpg"
    jpg.write_bytes(jpg.read_bytes()[:4000])  # truncated
    (root / "frames" / "frame-000004.depth.png").write_bytes(b"not a png")
    rrd, out = tmp_path / "bad.rrd", tmp_path / "bad.json"
    log = semmap("run", root, "--detectors", "motion", "--save", rrd, "--export-map", out, "--image-every", "1")
    assert "2 frames skipped" in log
    verify(rrd)
    rows = read_rrd(rrd)
    assert frames_of(rows, L.RGB) == [0, 1, 3, 5]
    warnings = texts(rows, L.WARNINGS)
    assert any("skipped frame 2" in w and "frame-000002.color.jpg" in w for w in warnings)
    assert any("skipped frame 4" in w and "frame-000004.depth.png" in w for w in warnings)
    assert at_frame(rows, "counts/skipped", "Scalars:scalars", 5) == [2.0]
    m = json.loads(out.read_text())
    assert m["frames"] == 4 and sorted(s["frame"] for s in m["skipped_frames"]) == [2, 4]


# ---- Ctrl-C and --serve (subprocesses: real signals, real ports) ----------------------------
def _spawn(*args: str) -> subprocess.Popen:
    env = dict(os.environ, PYTHONUNBUFFERED="1", COLUMNS="200")
    return subprocess.Popen([sys.executable, "-c", "from semmap_app.cli import main; main()", *map(str, args)],
                            stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)


def test_ctrl_c_stops_cleanly_and_still_writes_map_and_rrd(tmp_path):
    """A real SIGINT to this process while `semmap run` is mapping (sent once frames are in the
    .rrd, i.e. once the runner's handler is installed)."""
    import threading

    rrd, out = tmp_path / "int.rrd", tmp_path / "int.json"

    def interrupt():
        deadline = time.time() + 120
        while time.time() < deadline and (not rrd.exists() or rrd.stat().st_size < 100_000):
            time.sleep(0.1)
        os.kill(os.getpid(), signal.SIGINT)

    t = threading.Thread(target=interrupt, daemon=True)
    t.start()
    res = CliRunner().invoke(cli, ["run", "sim://office?size=80x60&frames=3000", "--save", str(rrd),
                                   "--export-map", str(out)])
    t.join()
    assert res.exit_code == 130, res.output
    assert "interrupted" in res.output
    verify(rrd)
    m = json.loads(out.read_text())
    assert m["interrupted"] is True and 0 < m["frames"] < 3000
    rows = read_rrd(rrd)
    assert len(frames_of(rows, L.OBJECTS)) == m["frames"]  # every processed frame was logged


def test_serve_binds_loopback_only_and_prints_the_url(tmp_path):
    p = _spawn("run", "sim://office?size=80x60&frames=2", "--serve", "--quiet")
    try:
        url, lines, deadline = None, [], time.time() + 120
        while time.time() < deadline and url is None and p.poll() is None:
            line = p.stdout.readline()
            lines.append(line)
            m = re.search(r"(http://127\.0\.0\.1:\d+/\?url=\S+)", line)
            url = m.group(1) if m else None
        assert url, "".join(lines)
        web_port = int(re.search(r":(\d+)/", url).group(1))
        grpc_port = int(re.search(r"127\.0\.0\.1%3A(\d+)", url).group(1))
        time.sleep(1.0)
        listening = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout
        for port in (web_port, grpc_port):
            addrs = [ln.split()[3] for ln in listening.splitlines() if ln.split()[3].endswith(f":{port}")]
            assert addrs and all(a.startswith("127.0.0.1:") for a in addrs), (port, addrs)
        with urllib.request.urlopen(url.split("?")[0], timeout=10) as r:  # the viewer's page
            assert r.status == 200
        p.send_signal(signal.SIGINT)
        p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode in (0, 130)
    time.sleep(0.5)
    listening = subprocess.run(["ss", "-ltnH"], capture_output=True, text=True).stdout
    assert not [ln for ln in listening.splitlines() if ln.split()[3].endswith(f":{web_port}")]  # viewer gone too


def test_bad_options_are_clear_errors(shared, tmp_path):
    from semmap_core.errors import SemmapError

    kitchen = str(shared / "data" / "7scenes-redkitchen")
    for args, message in ((["--frames", "9:3"], "--frames '9:3'"),
                          (["--connect", "127.0.0.1:1"], "no Rerun viewer listening at 127.0.0.1:1"),
                          (["--model", str(tmp_path / "none.onnx")], "none.onnx: no such file")):
        res = CliRunner().invoke(cli, ["run", kitchen, "--detectors", "motion", *args])
        assert isinstance(res.exception, SemmapError) and message in str(res.exception), (args, res.output)
    res = CliRunner().invoke(cli, ["run", str(tmp_path / "missing")])
    assert isinstance(res.exception, SemmapError) and "missing" in str(res.exception)
