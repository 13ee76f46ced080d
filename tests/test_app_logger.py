"""The Rerun logger on hand-built FrameResults: every stage lands on its entity with the right
archetype, counts and labels on the ``frame`` timeline, and the file verifies.

``read_rrd`` / ``latest`` are also used by the other app tests."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import rerun as rr

from semmap_app import rerun_logger as L
from semmap_app.blueprint import default_blueprint
from semmap_core.classes import class_color, class_id
from semmap_core.frame import NO_TRACK, Detection, Frame, Intrinsics, Segment, SkipRecord
from semmap_core.results import DeletedObject, FrameResult, ObjectView


# ---- reading .rrd files back --------------------------------------------------------------
def read_rrd(path: Path) -> dict[str, list[tuple[int | None, dict]]]:
    """entity path -> rows (frame or None for static, {component: value}) in logging order."""
    from rerun.chunk import RrdReader

    out: dict[str, list] = {}
    for chunk in RrdReader(path).stream():
        d = chunk.to_record_batch().to_pydict()
        ids = d["rerun.controls.RowId"]
        comps = [k for k in d if not k.startswith("rerun.controls") and k not in ("frame", "time", "log_time")]
        rows = out.setdefault(chunk.entity_path.lstrip("/"), [])
        for i in range(len(ids)):
            frame = d["frame"][i] if "frame" in d else None
            rows.append((ids[i], frame, {c: d[c][i] for c in comps if d[c][i] is not None}))
    # Row ids are time-ordered (their bytes sort by creation): sort back into logging order.
    return {e: [(f, c) for _, f, c in sorted(rows, key=lambda r: r[0])] for e, rows in out.items()}


def latest(rows: dict, entity: str, component: str, frame: int):
    """Latest-at value of ``component`` of ``entity`` at ``frame`` (None if absent or cleared)."""
    best = None
    for f, comps in rows.get(entity, []):
        if f is None or f > frame:
            continue
        if "Clear:is_recursive" in comps:
            best = None
        if component in comps:
            best = comps[component]
    return best


def at_frame(rows: dict, entity: str, component: str, frame: int):
    """Value logged at exactly ``frame`` (the last one logged there), or None."""
    vals = [c[component] for f, c in rows.get(entity, []) if f == frame and component in c]
    return vals[-1] if vals else None


def texts(rows: dict, entity: str, frame: int | None = None) -> list[str]:
    """Every TextLog line of an entity (at one frame, or all)."""
    return [t for f, c in rows.get(entity, []) if frame is None or f == frame for t in c.get("TextLog:text", [])]


def verify(path: Path) -> None:
    out = subprocess.run([sys.executable, "-m", "rerun", "rrd", "verify", str(path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout + out.stderr


# ---- hand-built results -------------------------------------------------------------------
K = Intrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)


def _frame(i: int) -> Frame:
    rgb = np.full((48, 64, 3), 40 * i, dtype=np.uint8)
    depth = np.full((48, 64), 1.5, dtype=np.float32)
    depth[0, 0] = 0.0
    pose = np.eye(4)
    pose[:3, 3] = [0.1 * i, 0.0, 0.0]
    return Frame(index=i, timestamp=i / 30.0, rgb=rgb, depth=depth, intrinsics=K, world_from_camera=pose)


def _det(box, cls="chair", src="yolox", score=0.8, track=NO_TRACK, dynamic=False) -> Detection:
    return Detection(np.array(box, dtype=float), score, class_id(cls), src, dynamic=dynamic, track_id=track)


def _obj(oid, cls, dynamic=False, traj=0) -> ObjectView:
    t = np.array([[k / 30.0, 0.1 * k, 0.0, 2.0] for k in range(traj)]).reshape(-1, 4)
    return ObjectView(id=oid, class_id=class_id(cls), dynamic=dynamic, track_id=NO_TRACK,
                      position=np.array([oid, 0.0, 2.0]), size=np.array([0.5, 0.6, 0.7]), updates=3,
                      persistence=0.875, first_seen=0.0, last_seen=0.1, trajectory=t)


def _result(i: int) -> FrameResult:
    yolox = [_det([1, 2, 20, 30]), _det([30, 5, 60, 40], "person", score=0.9)]
    motion = [] if i == 2 else [_det([29, 4, 61, 41], "moving object", "motion", 1.0, dynamic=True)]
    fused = [_det([1, 2, 20, 30], src="fused"), _det([30, 5, 60, 40], "person", "fused", dynamic=True)]
    tracked = [_det([1, 2, 20, 30], src="fused", track=5), _det([30, 5, 60, 40], "person", "fused")]
    clusters = [np.zeros((10, 3)) + [0, 0, 1.5], np.zeros((4, 3)) + [0.3, 0, 1.6], np.zeros((2, 3)) + [0, 0.3, 3]]
    seg = Segment(tracked[0], center=np.array([0, 0, 1.5]), box_min=np.array([-0.1, -0.1, 1.4]),
                  box_max=np.array([0.1, 0.1, 1.6]), points=clusters[0], clusters=clusters,
                  scores=[0.9, 0.3, 0.1], chosen=0)
    objects = [_obj(1, "chair"), _obj(2, "tv"), _obj(3, "person", dynamic=True, traj=i + 2)]
    deleted = [DeletedObject(_obj(9, "person", dynamic=True, traj=5), frame=i, time=i / 30)] if i == 1 else []
    skipped = [SkipRecord(i - 1, "/rec/frame-bad.png", "truncated PNG")] if i == 2 else []
    return FrameResult(frame=_frame(i), detections={"yolox": yolox, "motion": motion}, fused=fused,
                       tracked=tracked, segments=[seg], objects=objects if i else objects[:2], deleted=deleted,
                       timings_ms={"detect.yolox": 20.0 + i, "detect": 21.0, "map": 3.0, "total": 30.0},
                       skipped=skipped)


@pytest.fixture
def logged(tmp_path):
    rr.set_strict_mode(True)
    path = tmp_path / "unit.rrd"
    rec = rr.RecordingStream("semmap", recording_id="unit-test")
    rec.save(path, default_blueprint=default_blueprint())
    logger = L.RerunLogger(rec, series_every=2)  # 3 frames: one batch of series sent, one at flush()
    for i in range(3):
        logger.log(_result(i))
    logger.text("dropped 2 frame(s)", level="WARN", frame=2, time_s=2 / 30)
    logger.flush()
    rec.flush()
    rec.disconnect()
    return path, read_rrd(path)


def test_every_stage_is_logged_with_its_archetype(logged):
    path, rows = logged
    verify(path)
    for entity, comp in [(L.CAMERA, "Transform3D:translation"), (L.IMAGE, "Pinhole:image_from_camera"),
                         (L.RGB, "EncodedImage:blob"), (L.DEPTH, "EncodedDepthImage:blob"),
                         (f"{L.DETECTIONS}/yolox", "Boxes2D:half_sizes"), (f"{L.DETECTIONS}/motion", "Boxes2D:half_sizes"),
                         (L.FUSED, "Boxes2D:half_sizes"), (L.TRACKED, "Boxes2D:labels"),
                         (L.CHOSEN, "Points3D:positions"), (L.REJECTED, "Points3D:positions"),
                         (L.SEGMENT_BOXES, "Boxes3D:half_sizes"), (L.OBJECTS, "Boxes3D:centers"),
                         (L.TRAJECTORIES, "LineStrips3D:strips"), ("timings/detect.yolox", "Scalars:scalars"),
                         ("counts/objects", "Scalars:scalars"), (L.WARNINGS, "TextLog:text")]:
        assert latest(rows, entity, comp, 2) is not None, (entity, comp)
    static = [c for f, c in rows["world"] if f is None]
    assert any("AnnotationContext:context" in c for c in static)


def test_counts_labels_and_colours(logged):
    _, rows = logged
    # Pose and pinhole.
    assert latest(rows, L.CAMERA, "Transform3D:translation", 2)[0] == pytest.approx([0.2, 0.0, 0.0])
    assert latest(rows, L.IMAGE, "Pinhole:resolution", 2)[0] == pytest.approx([64, 48])
    # Raw boxes per detector; an empty frame is logged as empty, not left to latest-at.
    assert len(at_frame(rows, f"{L.DETECTIONS}/yolox", "Boxes2D:half_sizes", 1)) == 2
    assert len(at_frame(rows, f"{L.DETECTIONS}/motion", "Boxes2D:half_sizes", 1)) == 1
    assert len(at_frame(rows, f"{L.DETECTIONS}/motion", "Boxes2D:half_sizes", 2)) == 0
    assert at_frame(rows, f"{L.DETECTIONS}/yolox", "Boxes2D:centers", 0)[0] == pytest.approx([10.5, 16.0])
    # Track ids on the tracked boxes; the unconfirmed one says so.
    assert at_frame(rows, L.TRACKED, "Boxes2D:labels", 0) == ["#5 chair", "? person"]
    # Clusters: chosen (10 points) vs rejected (4 + 2), same hue but different colours.
    chosen = at_frame(rows, L.CHOSEN, "Points3D:positions", 0)
    rejected = at_frame(rows, L.REJECTED, "Points3D:positions", 0)
    assert (len(chosen), len(rejected)) == (10, 6)
    assert at_frame(rows, L.CHOSEN, "Points3D:colors", 0)[0] != at_frame(rows, L.REJECTED, "Points3D:colors", 0)[0]
    # Map: one box per object labelled with its class only; id, persistence and the full text per
    # instance in components (the selection panel); dynamic red, static class colour.
    assert at_frame(rows, L.OBJECTS, "Boxes3D:labels", 1) == ["chair", "tv", "person"]
    assert at_frame(rows, L.OBJECTS, "details", 1) == ["chair #1 p=0.88", "tv #2 p=0.88", "dynamic person #3 p=0.88"]
    assert at_frame(rows, L.OBJECTS, "object_id", 1) == [1, 2, 3]
    assert at_frame(rows, L.OBJECTS, "persistence", 1) == pytest.approx([0.875] * 3)
    assert len(at_frame(rows, L.OBJECTS, "Boxes3D:centers", 0)) == 2
    colors = at_frame(rows, L.OBJECTS, "Boxes3D:colors", 1)
    rgba = lambda c: ((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255)  # noqa: E731
    assert rgba(colors[2]) == L.DYNAMIC_COLOR and rgba(colors[0]) == class_color(class_id("chair"))
    # Trajectory of the dynamic object; the deleted person's path stays as a departed entity.
    strips = at_frame(rows, L.TRAJECTORIES, "LineStrips3D:strips", 2)
    assert len(strips) == 1 and len(strips[0]) == 4
    assert latest(rows, f"{L.DEPARTED}/9", "LineStrips3D:strips", 2) is not None
    assert any("deleted dynamic person #9" in t for t in texts(rows, L.EVENTS))
    # Camera path grows frame by frame.
    assert len(latest(rows, f"{L.CAMERA_PATH}/00000", "LineStrips3D:strips", 2)[0]) == 3
    # Time series (sent as columns in batches) on every frame, and the text log.
    assert [at_frame(rows, "timings/detect.yolox", "Scalars:scalars", f) for f in range(3)] == [[20.0], [21.0], [22.0]]
    assert [at_frame(rows, "counts/dynamic", "Scalars:scalars", f) for f in range(3)] == [[0.0], [1.0], [1.0]]
    assert at_frame(rows, "counts/skipped", "Scalars:scalars", 2) == [1.0]
    warn = texts(rows, L.WARNINGS, 2)
    assert any("skipped frame 1" in w and "truncated PNG" in w for w in warn)
    assert any("dropped 2" in w for w in warn)


def _decoded_depth(rows: dict, frame: int) -> np.ndarray:
    """The logged depth image at ``frame`` in millimetres, whichever way it was encoded."""
    import cv2

    png = at_frame(rows, L.DEPTH, "EncodedDepthImage:blob", frame)
    if png is not None:
        return cv2.imdecode(np.asarray(png, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    fmt = at_frame(rows, L.DEPTH, "DepthImage:format", frame)[0]
    buf = np.asarray(at_frame(rows, L.DEPTH, "DepthImage:buffer", frame)[0], dtype=np.uint8)
    return buf.view(np.uint16).reshape(fmt["height"], fmt["width"])


@pytest.mark.parametrize("encoding", ["raw", "png"])
def test_depth_is_logged_as_uint16_millimetres(tmp_path, encoding):
    rr.set_strict_mode(True)
    path = tmp_path / f"depth-{encoding}.rrd"
    rec = rr.RecordingStream("semmap", recording_id=f"depth-{encoding}")
    rec.save(path)
    res = _result(0)
    d = np.linspace(0.0, 4.0, 48 * 64, dtype=np.float32).reshape(48, 64)
    d[0, :3] = [0.0, 70.0, 1.2344]  # invalid, beyond uint16 mm, rounds down
    res.frame = Frame(index=0, timestamp=0.0, rgb=res.frame.rgb, depth=d, intrinsics=K)
    logger = L.RerunLogger(rec, depth_encoding=encoding)
    logger.log(res)
    logger.flush()
    rec.flush()
    rec.disconnect()
    verify(path)
    rows = read_rrd(path)
    got = _decoded_depth(rows, 0)
    assert got.dtype == np.uint16 and got.shape == (48, 64)
    assert list(got[0, :3]) == [0, 65535, 1234]
    assert np.abs(got[1:] - d[1:].astype(np.float64) * 1000).max() <= 0.5 + 1e-3  # lossless to the mm
    meter = at_frame(rows, L.DEPTH, "EncodedDepthImage:meter" if encoding == "png" else "DepthImage:meter", 0)
    assert meter == [1000.0]


def test_depth_mm_rounds_and_clamps():
    d = np.array([[0.0, np.nan, 0.0004, 0.0005, 1.0, 65.5349, 65.6, -1.0]], dtype=np.float32)
    assert L.depth_mm(d).tolist() == [[0, 0, 0, 1, 1000, 65535, 65535, 0]]
    with pytest.raises(ValueError):
        L.RerunLogger(rr.RecordingStream("x"), depth_encoding="tiff")


def test_image_stride_keeps_the_spacing_by_frame_index():
    s = L.ImageStride(3)
    taken = [i for i in (0, 1, 2, 3, 4, 5, 6, 10, 11, 12, 13, 2, 3, 4, 5) if s.take(i)]
    # a jump (dropped frames) logs at once; so does a seek backwards (a replay from frame 2)
    assert taken == [0, 3, 6, 10, 13, 2, 5]
    assert all(L.ImageStride(1).take(i) for i in range(5))
    with pytest.raises(ValueError):
        L.ImageStride(0)


def test_images_every_n_frames_and_everything_else_every_frame(tmp_path):
    rr.set_strict_mode(True)
    path = tmp_path / "stride.rrd"
    rec = rr.RecordingStream("semmap", recording_id="stride")
    rec.save(path)
    logger = L.RerunLogger(rec, image_every=2)
    for i in range(5):
        logger.log(_result(i))
    res = _result(5)  # no arrays and no file bytes (a frame the logger process stripped): no image
    res.frame.rgb = res.frame.depth = np.zeros((0, 0), np.uint8)
    logger.log(res)
    logger.flush()
    rec.flush()
    rec.disconnect()
    verify(path)
    rows = read_rrd(path)

    def frames(entity, comp):
        return sorted(f for f, c in rows.get(entity, []) if f is not None and comp in c)

    assert frames(L.RGB, "EncodedImage:blob") == [0, 2, 4]
    assert frames(L.DEPTH, "EncodedDepthImage:blob") == [0, 2, 4]
    for entity, comp in ((L.CAMERA, "Transform3D:translation"), (L.TRACKED, "Boxes2D:half_sizes"),
                         (L.CHOSEN, "Points3D:positions"), (L.SEGMENT_BOXES, "Boxes3D:half_sizes"),
                         (L.OBJECTS, "Boxes3D:centers")):
        assert frames(entity, comp) == list(range(6)), entity


def _views(container):
    for c in container.contents:
        if hasattr(c, "origin"):
            yield c
        else:
            yield from _views(c)


def test_blueprint_has_map_camera_depth_and_timings():
    bp = default_blueprint()
    views = {type(v).__name__ + ":" + str(v.origin): v for v in _views(bp.root_container)}
    map_view = views["Spatial3DView:/"]
    assert f"- /{L.DEPTH}" in map_view.contents  # no wall of depth points in 3D
    assert "Spatial2DView:" + L.IMAGE in views and "TimeSeriesView:" + L.TIMINGS in views
    depth = [v for v in views.values() if v.name == "Depth"][0]
    assert depth.contents == [f"+ /{L.DEPTH}"]
    assert bp.time_panel.timeline is not None


def test_map_layers_are_logged_when_present(tmp_path):
    rr.set_strict_mode(True)
    path = tmp_path / "layers.rrd"
    rec = rr.RecordingStream("semmap", recording_id="layers")
    rec.save(path)
    res = _result(0)
    res.layers = {"obstacles": {"points": np.zeros((5, 3), np.float32), "colors": np.zeros((5, 3), np.uint8)},
                  "grid": {"image": np.zeros((4, 6, 3), np.uint8), "cell_centers": np.zeros((3, 3)),
                           "cell_colors": np.zeros((3, 3), np.uint8), "resolution": 0.2},
                  "timings_ms": {"obstacles": 3.0}}
    logger = L.RerunLogger(rec)
    logger.log(res)
    logger.flush()
    rec.flush()
    rec.disconnect()
    rows = read_rrd(path)
    assert len(at_frame(rows, L.LAYER_OBSTACLES, "Points3D:positions", 0)) == 5
    assert len(at_frame(rows, L.LAYER_GRID, "Points3D:positions", 0)) == 3
    assert at_frame(rows, L.LAYER_GRID_IMAGE, "Image:format", 0) is not None
    assert at_frame(rows, "timings/layers.obstacles", "Scalars:scalars", 0) == [3.0]


def test_object_label_shows_top_classes_of_the_fused_distribution():
    from semmap_app.rerun_logger import object_label
    from semmap_core.classes import NUM_CLASSES, class_id
    from semmap_core.results import ObjectView

    p = np.zeros(NUM_CLASSES)
    p[class_id("chair")], p[class_id("bench")], p[class_id("couch")] = 0.78, 0.2, 0.02
    o = ObjectView(3, class_id("chair"), False, -1, np.zeros(3), np.ones(3), 4, 0.9, 0.0, 1.0,
                   np.zeros((0, 4)), class_probs=p)
    assert object_label(o) == "chair #3 p=0.90 [chair 0.78, bench 0.20]"
    o.class_probs = None
    assert object_label(o) == "chair #3 p=0.90"
