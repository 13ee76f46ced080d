"""What a user sees in Rerun (issue 34): the 3D view opens level (the map frame turned so that
the floor's normal is the view's up axis), labels stay readable (one text per map object in
3D, the rest in components and a hidden debug layer), and each object has its inspector
series under its own path."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import rerun as rr
from typer.testing import CliRunner

from semmap_app import rerun_logger as L
from semmap_app.blueprint import default_blueprint
from semmap_app.cli import cli
from semmap_core.classes import CLASS_NAMES
from test_app_logger import _result, at_frame, latest, read_rrd

KITCHEN = "data/7scenes-redkitchen"
MODEL = "models/yolox-nano/yolox_nano.onnx"
# ViewCoordinates codes (Up=1, Down=2, Right=3, Left=4, Forward=5, Back=6).
UP = 1


def _rotation(axis, deg) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    t = np.radians(deg)
    return np.eye(3) + np.sin(t) * k + (1 - np.cos(t)) * k @ k


def _level(rows: dict, frame: int) -> tuple[np.ndarray, np.ndarray]:
    """The level_from_world (R, t) Rerun shows at ``frame``: the row of the latest frame at or
    before it, of those the last logged (the logger rewrites the first frame's); a Mat3x3 is
    stored column-major."""
    best = None
    for k, (f, c) in enumerate(rows.get("world", [])):
        if f is not None and f <= frame and "Transform3D:mat3x3" in c and (best is None or (f, k) >= best[0]):
            best = ((f, k), c)
    assert best is not None, "no level transform logged on world"
    c = best[1]
    return (np.asarray(c["Transform3D:mat3x3"][0], float).reshape(3, 3, order="F"),
            np.asarray(c["Transform3D:translation"][0], float))


def _view_up(rows: dict) -> np.ndarray:
    """The 3D view's up axis from the root's static ViewCoordinates."""
    static = [c["ViewCoordinates:xyz"] for f, c in rows.get("", []) if f is None and "ViewCoordinates:xyz" in c]
    assert static, "no ViewCoordinates on the root"
    codes = list(np.asarray(static[-1][0]).ravel())
    up = np.zeros(3)
    up[codes.index(UP)] = 1.0
    return up


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def _log(tmp_path: Path, results, **kw) -> dict:
    rr.set_strict_mode(True)
    path = tmp_path / "view.rrd"
    rec = rr.RecordingStream("semmap", recording_id="view-test")
    rec.save(path, default_blueprint=default_blueprint())
    logger = L.RerunLogger(rec, series_every=2, **kw)
    for r in results:
        logger.log(r)
    logger.flush()
    rec.flush()
    rec.disconnect()
    return read_rrd(path)


# ---- upright -------------------------------------------------------------------------------
def test_a_tilted_map_frame_opens_level_with_the_first_camera_at_the_origin(tmp_path):
    # The map frame is the first camera's (as in 7-Scenes): the true up is some tilted vector.
    tilt = _rotation([1.0, 0.3, 0.0], 37.0)  # world_from_gravity
    up_world = tilt @ np.array([0.0, 0.0, 1.0])
    results = []
    for i in range(4):
        r = _result(i)
        pose = np.eye(4)
        # A camera 1.4 m above a floor through the world origin, looking horizontally.
        cam_in_gravity = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # optical axes in a z-up frame
        pose[:3, :3] = tilt @ cam_in_gravity
        pose[:3, 3] = tilt @ np.array([0.1 * i, 0.0, 1.4])
        r.frame.world_from_camera = pose
        n_cam = pose[:3, :3].T @ -up_world  # the segmenter's floor: camera frame, n down
        r.floor = None if i == 0 else (n_cam, float(n_cam @ (pose[:3, :3].T @ -pose[:3, 3])))
        results.append(r)
    rows = _log(tmp_path, results)
    R, t = _level(rows, 3)
    assert _angle(R @ up_world, _view_up(rows)) < 0.5
    # Logged from the first frame on (the floor was first seen at frame 1), once (it did not move).
    assert at_frame(rows, "world", "Transform3D:mat3x3", 0) is not None
    assert sum(1 for f, c in rows["world"] if "Transform3D:mat3x3" in c) == 2  # frame 0 and frame 1
    # The first camera stands at the origin, 1.4 m above the floor (z = 0), looking along +x.
    p0 = R @ results[0].frame.world_from_camera[:3, 3] + t
    assert p0 == pytest.approx([0.0, 0.0, 1.4], abs=1e-6)
    assert (R @ results[0].frame.world_from_camera[:3, 2]) == pytest.approx([1.0, 0.0, 0.0], abs=1e-6)


def test_a_known_up_axis_is_used_from_the_first_frame_without_a_floor(tmp_path):
    from semmap_core.recording import open_source

    results = [_result(i) for i in range(3)]
    for r in results:
        r.floor = None
        pose = np.eye(4)
        pose[:3, :3] = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], float)  # z-up world, camera level
        pose[:3, 3] = [2.0, 1.0, 1.2]
        r.frame.world_from_camera = pose
    rows = _log(tmp_path, results, world_up="+z")
    R, t = _level(rows, 0)
    assert R[2] == pytest.approx([0.0, 0.0, 1.0])  # the world's z is the view's up
    assert t[2] == 0.0  # no floor fitted: the world's own heights
    with open_source("sim://office?frames=3") as sim:
        assert L.known_up(sim) == "+z"


def test_known_up_per_reader(shared):
    from semmap_core.recording import open_source

    with open_source(shared / KITCHEN) as kitchen:
        assert L.known_up(kitchen) is None  # 7-Scenes: the world is a camera's frame


@pytest.fixture(scope="module")
def kitchen_rrd(tmp_path_factory, shared):
    """``semmap run`` on the shared kitchen (YOLOX, 40 frames), as a user would, logged by the
    logger process; and the floor planes a fresh segmenter finds on the same frames."""
    rr.set_strict_mode(True)
    out = tmp_path_factory.mktemp("kitchen") / "kitchen.rrd"
    res = CliRunner().invoke(cli, ["run", str(shared / KITCHEN), "--model", str(shared / MODEL), "--frames", "0:40",
                                   "--save", str(out), "--quiet", "--inspect", "1"])
    assert res.exit_code == 0, res.output
    from semmap_core.config import PipelineConfig
    from semmap_core.geometry import backproject
    from semmap_core.segmentation import Segmenter
    from semmap_core.recording import open_source

    seg = Segmenter(PipelineConfig().segmentation)
    floors = []  # (frame, normal pointing up in the map frame, plane inliers in the map frame)
    # (its first 16 frames' plane is 33 deg off the floor; from frame 16 on it tracks the floor)
    with open_source(shared / KITCHEN) as src:
        for frame in src:
            if frame.index >= 40:
                break
            g = seg.ground_plane(frame)
            if g is None:
                continue
            R, tr = frame.world_from_camera[:3, :3], frame.world_from_camera[:3, 3]
            pts, _ = backproject(frame.depth, frame.intrinsics, stride=4)
            pts = pts[np.abs(pts @ g[0] - g[1]) < 0.02]
            floors.append((frame.index, -(R @ g[0]), pts @ R.T + tr))
    return read_rrd(out), floors


def test_the_kitchen_opens_with_its_floor_normal_on_the_view_up_axis(kitchen_rrd, shared):
    from semmap_core.truth import load_truth

    rows, floors = kitchen_rrd
    assert len(floors) >= 20
    up = _view_up(rows)
    last = max(f for f, _ in rows[L.CAMERA] if f is not None)
    _, floor_up, floor_pts = floors[-1]  # the segmenter's floor at the end (it tracks and corrects it)
    chairs = [t.position for t in load_truth(shared / KITCHEN / "truth.json").objects if t.class_name == "chair"]
    for frame in (0, last):  # the view opens level, and stays so
        R, t = _level(rows, frame)
        angle = _angle(R @ floor_up, up)
        print(f"frame {frame}: the segmenter's floor normal vs the view's up axis: {angle:.2f} deg")
        assert angle < 10.0
        # The floor's points lie level at z = 0 of the view, and the four true chairs at one height.
        z = (floor_pts @ R.T + t)[:, 2]
        assert abs(float(np.median(z))) < 0.05 and float(np.std(z)) < 0.05
        heights = [(R @ p + t)[2] for p in chairs]
        assert len(heights) == 4 and max(heights) - min(heights) < 0.2 and 0.1 < np.mean(heights) < 1.0


# ---- labels and the inspector ---------------------------------------------------------------
def _labels_in_3d(rows: dict, frame: int) -> dict[str, list[str]]:
    """Entity -> the text the default blueprint's 3D view draws at ``frame``: entities in its
    contents, not under a subtree it hides, with labels not switched off (``show_labels``)."""
    bp = default_blueprint()
    view = bp.root_container.contents[0]
    assert type(view).__name__ == "Spatial3DView"
    include = [c[2:].strip("/").removesuffix("/**") for c in view.contents if c.startswith("+")]
    exclude = [c[2:].strip("/").removesuffix("/**") for c in view.contents if c.startswith("-")]
    hidden = [p.strip("/") for p, b in view.visualizer_overrides.items()
              if "visible=[False]" in repr(b)]
    out = {}
    for entity in rows:
        under = lambda roots: any(entity == r or entity.startswith(r + "/") for r in roots)  # noqa: E731
        if not under(include) or under(exclude) or under(hidden):
            continue
        for comp in ("Boxes3D:labels", "Points3D:labels", "LineStrips3D:labels"):
            labels = latest(rows, entity, comp, frame)
            show = latest(rows, entity, comp.split(":")[0] + ":show_labels", frame)
            if labels and not (show is not None and not show[0]):
                out[entity] = list(labels)
    return out


def test_the_default_blueprint_draws_one_text_per_map_object_in_3d(tmp_path):
    rows = _log(tmp_path, [_result(i) for i in range(3)])  # segments, a trajectory, a departed path
    for frame in range(3):
        drawn = _labels_in_3d(rows, frame)
        n_objects = len(at_frame(rows, L.OBJECTS, "Boxes3D:centers", frame))
        assert sum(map(len, drawn.values())) <= n_objects
        assert drawn == {L.OBJECTS: at_frame(rows, L.OBJECTS, "Boxes3D:labels", frame)}
    # The segments' text is logged, in the debug layer the blueprint hides.
    assert at_frame(rows, L.SEGMENT_TEXT, "Points3D:labels", 0) == ["#5 chair (3 clusters, score 0.90)"]
    view = default_blueprint().root_container.contents[0]
    assert "visible=[False]" in repr(view.visualizer_overrides[L.DEBUG])


def test_the_kitchen_draws_one_text_per_map_object(kitchen_rrd):
    rows, _ = kitchen_rrd
    for frame in (10, 25, 39):
        drawn = _labels_in_3d(rows, frame)
        objects = at_frame(rows, L.OBJECTS, "Boxes3D:labels", frame) or []
        assert sum(map(len, drawn.values())) <= len(objects)
        assert all(" " not in lbl or lbl.replace(" ", "").isalpha() for lbl in objects)  # class names only
        assert set(objects) <= set(CLASS_NAMES), objects  # ... and each one a class of the label set
    assert at_frame(rows, L.OBJECTS, "Boxes3D:labels", 39)  # the map is not empty at the end


def test_each_object_has_its_inspector_series_under_its_path(kitchen_rrd):
    rows, _ = kitchen_rrd
    ids = set()
    for f, c in rows[L.OBJECTS]:
        ids.update(c.get("object_id", []))
    assert ids
    for oid in sorted(ids)[:5]:
        base = f"{L.OBJECTS}/{oid}"
        p = [v for _, c in rows[f"{base}/persistence"] for v in c.get("Scalars:scalars", [])]
        assert p and all(0.0 <= v <= 1.0 for v in p)
        sizes = [c["Scalars:scalars"] for _, c in rows[f"{base}/size"] if "Scalars:scalars" in c]
        assert sizes and len(sizes[0]) == 3
        assert [c for _, c in rows[f"{base}/points"] if "Scalars:scalars" in c]
        classes = [e for e in rows if e.startswith(f"{base}/class/")]
        assert 1 <= len(classes)
        events = [c["Scalars:scalars"][0] for _, c in rows.get(f"{base}/event", []) if "Scalars:scalars" in c]
        assert events and set(events) <= {0.0, 1.0} and 1.0 in events
    # --inspect 1: that object's update/miss lines as text under its path.
    lines = [t for _, c in rows.get(f"{L.OBJECTS}/1/log", []) for t in c.get("TextLog:text", [])]
    assert lines and all(t.startswith(("updated", "missed", "deleted")) for t in lines)


def test_inspect_pins_the_object_in_a_tab_of_the_default_blueprint():
    from test_app_logger import _views

    plain = [v.name for v in _views(default_blueprint().root_container)]
    pinned = {v.name: v for v in _views(default_blueprint(7).root_container) if v.name not in plain}
    assert {str(v.origin) for v in pinned.values()} == {f"{L.OBJECTS}/7"}
    series = {type(v).__name__ == "TimeSeriesView" for v in pinned.values()}
    assert series == {True, False}  # the series (probabilities, size and points apart: one scale each) and the log
    contents = [c for v in pinned.values() if type(v).__name__ == "TimeSeriesView" for c in v.contents]
    for part in ("persistence", "class/**", "event", "size", "points"):
        assert f"+ $origin/{part}" in contents
