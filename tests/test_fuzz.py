"""Property-based fuzzing (hypothesis) of the object map (positions, sizes, persistence,
trajectories and class probabilities finite and in range), the persistence filter, SORT, the map
file and the pipeline's snapshot/restore on random detection streams.

Fixed seed (``derandomize=True``: the same examples every run, in CI too), at least 200 random
streams per property, all of them within 2 minutes on 2 cores."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, example, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from semmap_core.classes import class_id  # noqa: E402
from semmap_core.config import PipelineConfig  # noqa: E402
from semmap_core.frame import NO_TRACK, Detection, Frame, Intrinsics, Segment  # noqa: E402
from semmap_core.map_io import objects_from_map, read_map, write_map  # noqa: E402
from semmap_core.mapping import ObjectMap  # noqa: E402
from semmap_core.persistence import make_filter  # noqa: E402
from semmap_core.tracking import _ID, Sort  # noqa: E402

FUZZ = settings(max_examples=200, derandomize=True, deadline=None, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.function_scoped_fixture])
INTR = Intrinsics(160, 120, 100.0, 100.0, 80.0, 60.0)
CLASSES = [class_id(n) for n in ("chair", "person", "tv", "cup", "couch", "moving object")]

# ---- random detection streams for the object map -------------------------------------------
finite = dict(allow_nan=False, allow_infinity=False)
segment_st = st.fixed_dictionaries({
    "at": st.tuples(st.floats(-1.5, 1.5, **finite), st.floats(-1.0, 1.0, **finite), st.floats(0.4, 6.0, **finite)),
    "size": st.tuples(*[st.floats(0.0, 2.0, **finite)] * 3),
    "cls": st.sampled_from(CLASSES),
    "dynamic": st.booleans(),
    "track": st.sampled_from([NO_TRACK, 1, 2, 3, 4]),
    "score": st.floats(0.05, 1.0, **finite),
    "n": st.integers(1, 4),
})
frame_st = st.fixed_dictionaries({
    "move": st.tuples(st.floats(-0.3, 0.3, **finite), st.floats(-0.3, 0.3, **finite), st.floats(-0.4, 0.4, **finite)),
    "dt": st.floats(0.0, 2.0, **finite),
    "depth": st.one_of(st.floats(0.3, 8.0, **finite), st.just(0.0)),
    "pose": st.sampled_from(["ok"] * 8 + ["none", "nan"]),
    "segments": st.lists(segment_st, max_size=4),
})
stream_st = st.lists(frame_st, min_size=1, max_size=12)


def _pose(x: float, z: float, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]
    T[:3, 3] = (x, 0.0, z)
    return T


def _segment(spec: dict, T: np.ndarray) -> Segment:
    """A box of points at ``at`` (camera frame) of ``size``, with its detection's image box."""
    n = spec["n"]
    g = np.stack(np.meshgrid(*[np.linspace(-0.5, 0.5, n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    centre = np.asarray(spec["at"], float)
    pc = centre + g * np.asarray(spec["size"], float)
    z = np.maximum(pc[:, 2], 0.05)  # a detector's box is finite even when points reach behind the camera
    u, v = INTR.fx * pc[:, 0] / z + INTR.cx, INTR.fy * pc[:, 1] / z + INTR.cy
    box = np.array([u.min(), v.min(), max(u.max(), u.min() + 1), max(v.max(), v.min() + 1)])
    det = Detection(box, spec["score"], spec["cls"], "sim", dynamic=spec["dynamic"], track_id=spec["track"])
    return Segment(det, centre, pc.min(0), pc.max(0), pc.astype(np.float32))


def _frames(stream: list[dict]):
    """(Frame, segments) per element of a generated stream."""
    x = z = yaw = t = 0.0
    for i, f in enumerate(stream):
        dx, dz, dyaw = f["move"]
        x, z, yaw, t = x + dx, z + dz, yaw + dyaw, t + f["dt"]
        T = _pose(x, z, yaw)
        segs = [_segment(s, T) for s in f["segments"]]
        pose = {"ok": T, "none": None, "nan": np.full((4, 4), np.nan)}[f["pose"]]
        depth = np.full((INTR.height, INTR.width), f["depth"], np.float32)
        yield Frame(i, t, np.zeros((INTR.height, INTR.width, 3), np.uint8), depth, INTR,
                    world_from_camera=pose), segs


def _map_cfg() -> PipelineConfig:
    c = PipelineConfig()
    c.persistence.confirm_updates = 2  # short streams: confirm (report) objects early
    return c


MAP_CFG = _map_cfg()


def _check_object(o, where: str) -> None:
    assert np.all(np.isfinite(o.position)) and np.shape(o.position) == (3,), (where, o.position)
    assert np.all(np.isfinite(o.size)) and np.all(np.asarray(o.size) >= 0), (where, o.size)
    assert 0.0 <= o.persistence <= 1.0 and math.isfinite(o.persistence), (where, o.persistence)
    traj = o.trajectory.array() if hasattr(o.trajectory, "array") else np.asarray(o.trajectory)
    assert np.all(np.isfinite(traj)), (where, "trajectory")
    if o.class_probs is not None:
        p = np.asarray(o.class_probs)
        assert np.all(np.isfinite(p)) and np.all(p >= 0) and np.all(p <= 1 + 1e-9), (where, "class_probs")


def run_map(stream: list[dict]) -> tuple[ObjectMap, list, list]:
    """Run the map over a stream checking the invariants after every frame; returns the map,
    its last views and every deleted object."""
    m = ObjectMap(MAP_CFG)
    ever: set[int] = set()  # every id the map has held
    gone: set[int] = set()  # ids deleted (or merged away): never seen again
    all_deleted, views = [], []
    for frame, segs in _frames(stream):
        before = {oid: (o.updates, o.last_seen) for oid, o in m.store.objects.items()}
        views, deleted = m.update(segs, frame)
        held = set(m.store.objects)
        ids = [v.id for v in views]
        assert len(ids) == len(set(ids)) and set(ids) <= held
        for o in m.store.objects.values():
            _check_object(o, f"frame {frame.index}")
        for v in views:
            _check_object(v, f"view, frame {frame.index}")
        assert not (held & gone), f"frame {frame.index}: ids {held & gone} came back"
        new = held - set(before)
        assert not (new & ever), f"frame {frame.index}: ids {new & ever} reused"
        for d in deleted:
            assert d.object.id not in held and d.frame == frame.index
        gone |= set(before) - held
        ever |= held
        all_deleted += deleted
    return m, views, all_deleted


@FUZZ
@given(stream_st)
def test_object_map_invariants_on_random_streams(stream):
    run_map(stream)


@FUZZ
@given(stream_st)
def test_a_deleted_object_is_never_updated_again(stream):
    m = ObjectMap(MAP_CFG)
    deleted_objects = {}  # id -> the MapObject as it was when the map let it go
    for frame, segs in _frames(stream):
        held = dict(m.store.objects)
        m.update(segs, frame)
        for oid, o in held.items():
            if oid not in m.store.objects:
                deleted_objects[oid] = (o, o.updates, o.last_seen, o.position.copy())
        for oid, (o, updates, last_seen, pos) in deleted_objects.items():
            assert oid not in m.store.objects
            # the object itself is not touched after it left the map
            assert o.updates == updates and o.last_seen == last_seen and np.array_equal(o.position, pos)


@FUZZ
@given(stream=stream_st)
def test_the_map_file_round_trips(tmp_path_factory, stream):
    m, views, deleted = run_map(stream)
    path = tmp_path_factory.mktemp("map") / "map.json"
    write_map(path, views, deleted, m.frames, MAP_CFG)
    objs, dels = objects_from_map(read_map(path))
    for got, want in ((objs, views), ([d.object for d in dels], [d.object for d in deleted])):
        assert [o.id for o in got] == [o.id for o in want]
        for a, b in zip(got, want):
            assert (a.class_id, a.dynamic, a.track_id, a.updates) == (b.class_id, b.dynamic, b.track_id, b.updates)
            assert np.array_equal(a.position, b.position) and np.array_equal(a.size, b.size)
            assert (a.persistence, a.first_seen, a.last_seen) == (b.persistence, b.first_seen, b.last_seen)
            assert np.array_equal(np.asarray(a.trajectory).reshape(-1, 4), np.asarray(b.trajectory).reshape(-1, 4))
    assert [(d.frame, d.time) for d in dels] == [(d.frame, d.time) for d in deleted]


# ---- the persistence filter ------------------------------------------------------------------
filter_st = st.fixed_dictionaries({
    "dynamic": st.booleans(),
    "prior": st.sampled_from(["exponential", "log_uniform"]),
    "p_miss": st.floats(0.0, 1.0, **finite),
    "p_false_alarm": st.floats(0.0, 1.0, **finite),
    "obs": st.lists(st.tuples(st.booleans(), st.floats(-0.5, 30.0, **finite)), max_size=40),
})


@FUZZ
@given(filter_st)
# found by the object map's fuzzing: two frames 4e-235 s apart made log1p(-1) raise
@example({"dynamic": False, "prior": "exponential", "p_miss": 0.3, "p_false_alarm": 0.1,
          "obs": [(True, 0.0), (False, 4.374726386036237e-235)]})
def test_persistence_stays_a_probability(spec):
    cfg = PipelineConfig().persistence.model_copy(update={"prior": spec["prior"]})
    f = make_filter(cfg, spec["dynamic"], 0.0)
    t = 0.0
    for detected, dt in spec["obs"]:
        t += dt  # dt < 0: a jittered timestamp, read as the last one
        f.update(detected, t, p_miss=spec["p_miss"], p_false_alarm=spec["p_false_alarm"])
        p = f.predict(t)
        assert math.isfinite(p) and 0.0 <= p <= 1.0, (p, t)
        # with no new observation, belief in the object does not grow with time
        later = [f.predict(t + h) for h in (0.0, 0.5, 5.0, 500.0)]
        assert all(0.0 <= q <= 1.0 for q in later)
        assert all(b <= a + 1e-12 for a, b in zip(later, later[1:])), later


# ---- SORT --------------------------------------------------------------------------------------
box_st = st.tuples(st.floats(-50, 600, **finite), st.floats(-50, 450, **finite),
                   st.floats(0.0, 200.0, **finite), st.floats(0.0, 200.0, **finite), st.floats(0.0, 1.0, **finite))
sort_st = st.fixed_dictionaries({
    "max_age": st.integers(0, 5), "min_hits": st.integers(0, 4), "iou": st.floats(0.0, 0.9, **finite),
    "frames": st.lists(st.lists(st.one_of(box_st, st.just((math.nan, 0.0, 10.0, 10.0, 0.5))), max_size=6),
                       min_size=1, max_size=30),
})


@FUZZ
@given(sort_st)
def test_sort_ids_unique_and_never_reused(spec):
    cfg = PipelineConfig().tracking.model_copy(update={"max_age": spec["max_age"], "min_hits": spec["min_hits"],
                                                       "iou_threshold": spec["iou"]})
    tracker = Sort(cfg)
    alive_before: set[int] = set()
    dead: set[int] = set()
    for k, boxes in enumerate(spec["frames"]):
        dets = [Detection(np.array([x, y, x + w, y + h]), s, 0, "sim") for x, y, w, h, s in boxes]
        out = tracker.update(dets)
        assert len(out) == len(dets)
        assert [np.array_equal(a.box, b.box, equal_nan=True) for a, b in zip(out, dets)] == [True] * len(dets)
        ids = [d.track_id for d in out if d.track_id != NO_TRACK]
        assert len(ids) == len(set(ids)), f"frame {k}: one track for two detections {ids}"
        alive = [int(i) for i in tracker._m[:, _ID]]
        assert len(alive) == len(set(alive)) and all(i >= 1 for i in alive)
        assert not (set(alive) & dead), f"frame {k}: track ids {set(alive) & dead} reused"
        assert set(ids) <= set(alive) | alive_before
        assert np.all(np.isfinite(tracker._x)), f"frame {k}: a track's state is not finite"
        dead |= alive_before - set(alive)
        alive_before = set(alive)


# ---- the pipeline's snapshot and restore ---------------------------------------------------------
N_FRAMES = 24


def _digest(result) -> tuple:
    objs = tuple(sorted((o.id, o.class_id, o.dynamic, o.track_id, o.position.tobytes(), o.size.tobytes(),
                         o.persistence, o.updates) for o in result.objects))
    tracked = tuple((d.box.tobytes(), d.track_id, d.class_id) for d in result.tracked)
    segs = tuple((s.center.tobytes(), len(s.points)) for s in result.segments)
    return objs, tracked, segs, tuple(d.object.id for d in result.deleted)


@pytest.fixture(scope="module")
def recorded():
    """Simulated frames, the pipeline run over them, a snapshot before every frame and every
    frame's result."""
    from semmap_core.detectors import build_detectors
    from semmap_core.pipeline import Pipeline
    from semmap_core.recording import open_source

    cfg = PipelineConfig()
    frames = list(open_source(f"sim://office?size=80x60&frames={N_FRAMES}&persons=1"))
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    snaps, digests = [], []
    for f in frames:
        snaps.append(pipe.snapshot())
        digests.append(_digest(pipe.process(f)))
    yield frames, pipe, snaps, digests, cfg
    pipe.close()


@FUZZ
@given(st.data())
def test_snapshot_restore_reproduces_the_next_frames(recorded, data):
    frames, pipe, snaps, digests, cfg = recorded
    s = data.draw(st.integers(0, N_FRAMES - 1), label="snapshot before frame")
    k = data.draw(st.integers(1, min(6, N_FRAMES - s)), label="frames replayed")
    # restore into the pipeline that has gone on (or been restored elsewhere) since
    pipe.restore(snaps[s])
    assert [_digest(pipe.process(f)) for f in frames[s:s + k]] == digests[s:s + k]
    # and the snapshot is still as it was: restoring it again gives the same frames
    if data.draw(st.booleans(), label="again"):
        pipe.restore(copy.deepcopy(snaps[s]))
        assert _digest(pipe.process(frames[s])) == digests[s]
