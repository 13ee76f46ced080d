"""Saved map state (map file version 2, ``--load-map``): a loaded map's persistence filters predict
and continue exactly as the live map's, its evidence, points and class state come back, version-1
files still load (fresh filters, one note), bad entries are named, and the voxel-size, transform
and clock rules hold."""
from __future__ import annotations

import copy
import json
import math
from dataclasses import replace

import numpy as np
import pytest
from typer.testing import CliRunner

from semmap_app.cli import cli
from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.errors import SemmapError
from semmap_core.geometry import transform_points, voxel_indices, voxel_keys
from semmap_core.map_io import MapFileError, objects_from_map, read_map, read_transform, saved_states
from semmap_core.mapping import ObjectMap
from semmap_core.persistence import ExponentialPrior, LogUniformPrior, PersistenceFilter
from semmap_core.pipeline import Pipeline
from semmap_core.recording import open_source
from test_persistence import oracle_filter, oracle_step

URI = "sim://office?seed=1&frames=120&size=320x240"
SPLIT = 90  # frames mapped before the save
FUTURE = (0.0, 1 / 30, 1.0, 10.0, 100.0, 1000.0, 1e5)


def _json(state: dict) -> dict:
    """Through the file's encoding: JSON without NaN or infinities."""
    return json.loads(json.dumps(state, allow_nan=False))


# ---- the filter alone ------------------------------------------------------------------------
def test_saved_filter_continues_the_oracle_exactly(shared):
    cases = json.loads((shared / "oracles" / "persistence_filter.json").read_text())["cases"]
    for case in cases:
        pr = case["prior"]
        live = oracle_filter(case)
        half = len(case["stream"]) // 2
        got_live, got_loaded, loaded = [], [], None
        for k, line in enumerate(case["stream"]):
            if k == half:
                loaded = PersistenceFilter.from_state(_json(live.state()))
            for f, out in ((live, got_live), (loaded, got_loaded)):
                if f is not None and (p := oracle_step(f, line)) is not None:
                    out.append(p)
        n = len(got_loaded)
        assert n > 0 and got_loaded == got_live[-n:], pr  # exactly, not approximately
        for a, b in zip(got_loaded, case["predict_cpp"][-n:]):
            assert a == pytest.approx(b, abs=1e-9), pr


def test_filter_state_keeps_zero_probabilities_and_shifts_time():
    f = PersistenceFilter(LogUniformPrior(0.01, 1.0), 0.0, 0.2, init_time=5.0)
    f.update(True, 5.0)  # log L stays -inf (no time has passed), a miss makes log l -inf (P_M = 0)
    f.update(False, 7.0)
    st = _json(f.state())
    assert st["log_l"] is None and st["prior"] == {"kind": "log_uniform", "lower": 0.01, "upper": 1.0}
    g = PersistenceFilter.from_state(st)
    assert [g.predict(t) for t in (7.0, 9.0, 50.0)] == [f.predict(t) for t in (7.0, 9.0, 50.0)]
    h = PersistenceFilter.from_state(st, time_shift=-1000.0)
    assert h.init_time == -995.0 and h.last_time == -993.0
    for t in (7.0, 9.0, 50.0):
        assert h.predict(t - 1000.0) == pytest.approx(f.predict(t), rel=1e-12)


@pytest.mark.parametrize("change,match", [
    ({"prior": {"kind": "gamma"}}, "prior kind"),
    ({"p_miss": 1.5}, r"\[0, 1\]"),
    ({"updates": -1}, "updates"),
    ({"last_time": -1.0}, "before init_time"),
    ({"log_l": 0.5}, "logs of probabilities"),
    ({"log_L": "x"}, "log_L must be a finite number or null"),
])
def test_bad_filter_states_say_what_is_wrong(change, match):
    st = {**PersistenceFilter(ExponentialPrior(0.1), 0.6, 0.1).state(), **change}
    with pytest.raises(ValueError, match=match):
        PersistenceFilter.from_state(st)


# ---- a live map, saved and loaded --------------------------------------------------------------
@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A real map after SPLIT frames of the simulated office (filters, evidence, points, a floor),
    saved to a version-2 file, and the source for the frames after it."""
    cfg = PipelineConfig()
    src = open_source(URI)
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    for i in range(SPLIT):
        pipe.process(src.frame(i))
    path = tmp_path_factory.mktemp("state") / "map.json"
    pipe.export_map(path)
    yield pipe, path, src
    pipe.close()
    src.close()


def _load(doc, path, cfg=None, **kw) -> ObjectMap:
    m = ObjectMap(cfg or PipelineConfig())
    m.load_saved(objects_from_map(doc)[0], saved_states(doc, path), next_id=doc.get("next_id", 0),
                 floor=doc.get("floor"), end_time=doc.get("end_time"), **kw)
    return m


def test_loaded_map_filters_predict_and_continue_as_the_live_map(live):
    pipe, path, _ = live
    doc = read_map(path)
    assert doc["version"] == 2 and doc["end_time"] == pipe.map.last_time and len(doc["objects"]) >= 5
    m = _load(doc, path)
    end = doc["end_time"]
    assert [v.id for v in m.objects()] == [v.id for v in pipe.map.objects()]
    assert m.saved_state()["next_id"] == pipe.map.saved_state()["next_id"]  # new ids continue after the live map's
    for v in pipe.map.objects():
        a, b = pipe.map.get(v.id), m.get(v.id)
        assert [b.filter.predict(end + dt) for dt in FUTURE] == [a.filter.predict(end + dt) for dt in FUTURE]
        assert np.array_equal(a.evidence.keys, b.evidence.keys) and np.array_equal(a.evidence.counts, b.evidence.counts)
        assert np.array_equal(a.points, b.points) and np.array_equal(a.position, b.position)
        assert (a.class_probs is None and b.class_probs is None) or np.array_equal(a.class_probs, b.class_probs)
        assert (a.gamma, a.updates, a.misses, a.missed_views, a.persistence) == \
            (b.gamma, b.updates, b.misses, b.missed_views, b.persistence)
        # ... and they continue alike: the same misses (one of an empty place) and a detection
        fa = copy.deepcopy(a.filter)
        for f in (fa, b.filter):
            f.update(False, end + 1.0)
            f.update(False, end + 2.0, p_miss=0.1)
            f.update(True, end + 40.0)
        assert [b.filter.predict(end + 40 + dt) for dt in FUTURE] == [fa.predict(end + 40 + dt) for dt in FUTURE]


def test_run_continues_with_the_loaded_objects(live):
    pipe, path, src = live
    cont = Pipeline(PipelineConfig(), build_detectors("sim,sim-motion", PipelineConfig()))
    assert cont.load_map(path) == []
    saved = {o["id"] for o in read_map(path)["objects"]}
    res = cont.process(src.frame(SPLIT))
    assert cont.loaded_gap == pytest.approx(1 / 30)
    ids = {o.id for o in res.objects} | {d.object.id for d in res.deleted}
    assert saved <= ids
    for i in range(SPLIT + 1, SPLIT + 20):
        res = cont.process(src.frame(i))
    new = {o.id for o in res.objects} - saved
    assert all(i >= read_map(path)["next_id"] for i in new)
    cont.close()


def _first_frame(src, t: float):
    """A frame at time ``t`` without a pose: the map loads at it and is otherwise not updated."""
    return replace(src.frame(SPLIT), timestamp=t, world_from_camera=None)


@pytest.mark.parametrize("start,age,gap", [
    ("later", None, "clocks"),  # one clock: the gap is the clocks' difference, nothing shifted
    ("earlier", None, 0.0),  # another clock starting before the map's end: gap 0
    ("earlier", 3600.0, 3600.0),  # said: an hour ago
])
def test_time_gap_rule(live, start, age, gap):
    pipe, path, src = live
    end = read_map(path)["end_time"]
    t0 = end + 5.0 if start == "later" else 2.0
    p = Pipeline(PipelineConfig(), None)
    p.load_map(path, map_age=age)
    p.process(_first_frame(src, t0), detections={})
    want = t0 - end if gap == "clocks" else gap
    assert p.loaded_gap == pytest.approx(want, abs=1e-9)
    shift = t0 - want - end  # loaded times = saved times + shift
    for v in pipe.map.objects():
        a, b = pipe.map.get(v.id).filter, p.map.get(v.id).filter
        for dt in FUTURE[2:]:
            assert b.predict(t0 + dt) == pytest.approx(a.predict(t0 + dt - shift), rel=1e-12, abs=1e-300)
        assert p.map.get(v.id).last_seen == pytest.approx(v.last_seen + shift)
    if age == 3600.0:  # an hour of the static prior (0.001 /s) lowers every static object's belief
        static = [v for v in pipe.map.objects() if not v.dynamic]
        assert all(p.map.get(v.id).filter.predict(t0) < pipe.map.get(v.id).filter.predict(end) for v in static)


def test_version1_file_loads_with_fresh_filters_and_one_note(live, tmp_path):
    pipe, path, src = live
    doc = json.loads(path.read_text())
    doc["version"] = 1
    for k in ("end_time", "next_id", "floor"):
        del doc[k]
    for o in doc["objects"]:
        del o["state"]
    v1 = tmp_path / "v1.json"
    v1.write_text(json.dumps(doc))
    assert read_map(v1)["version"] == 1
    p = Pipeline(PipelineConfig(), None)
    notes = p.load_map(v1)
    assert len(notes) == 1 and "version-1" in notes[0] and "fresh filter" in notes[0] and "v1.json" in notes[0]
    t0 = pipe.map.last_time + 1 / 30
    p.process(_first_frame(src, t0), detections={})
    assert [v.id for v in p.map.objects()] == [o["id"] for o in doc["objects"]]
    for o in doc["objects"]:
        m = p.map.get(o["id"])
        # a fresh filter of its type made at its last sighting and seeded with one detection there
        assert m.filter.updates == 1 and m.filter.init_time == o["last_seen"] and m.persistence == 1.0
        assert len(m.evidence) == 0 and len(m.points) == 0 and m.gamma == o["updates"]


def _v2_doc(path):
    return json.loads(path.read_text())


@pytest.mark.parametrize("edit,match", [
    (lambda d: d["objects"][0]["state"].pop("filter"), r"objects\[0\]\.state has no 'filter'"),
    (lambda d: d["objects"][0]["state"]["filter"].update(p_miss=2.0), r"objects\[0\]\.state\.filter: .*\[0, 1\]"),
    (lambda d: d["objects"][0]["state"]["points"].update(base64="!!"), r"objects\[0\]\.state\.points\.base64"),
    (lambda d: d["objects"][0]["state"]["points"].update(shape=[5, 3]), r"objects\[0\]\.state\.points holds"),
    (lambda d: d["objects"][0]["state"]["evidence_counts"].update(shape=[0], base64=""),
     r"objects\[0\]\.state: evidence_keys must be sorted"),
    (lambda d: d["objects"].append(dict(d["objects"][0])), r"objects\[\d+\]\.id \d+ appears twice"),
    (lambda d: d.update(end_time="yesterday"), "end_time must be a finite number"),
    (lambda d: d.update(floor=[0, 0, 1]), "floor must be 4 finite numbers"),
])
def test_bad_state_entries_name_the_file_and_entry(live, tmp_path, edit, match):
    doc = _v2_doc(live[1])
    edit(doc)
    bad = tmp_path / "bad-map.json"
    bad.write_text(json.dumps(doc))
    with pytest.raises(MapFileError, match=match) as err:
        read_map(bad)
    assert "bad-map.json" in str(err.value)


def test_other_voxel_size_warns_and_rebuilds_the_evidence(live):
    pipe, path, _ = live
    cfg = PipelineConfig().with_value("segmentation.voxel_size", 0.1)
    notes = Pipeline(cfg, None).load_map(path)
    assert len(notes) == 1 and "voxel_size 0.05" in notes[0] and "rebuilt at 0.1" in notes[0]
    doc = read_map(path)
    m = _load(doc, path, cfg, voxel_size=0.05)
    for o in doc["objects"]:
        st = saved_states(doc, path)[o["id"]]
        if not len(st["evidence_keys"]):
            continue
        # each old voxel's count goes to the 0.1 m voxel holding its centre, the largest where several meet
        new = voxel_keys((voxel_indices(st["evidence_keys"]) + 0.5) * 0.05, 0.1)
        ev = m.get(o["id"]).evidence
        assert np.array_equal(ev.keys, np.unique(new))
        for k, c in zip(ev.keys[:50], ev.counts[:50]):
            assert c == st["evidence_counts"][new == k].max()
        if not o["dynamic"]:
            assert np.linalg.norm(m.get(o["id"]).position - np.asarray(o["position"])) < 0.15


def test_other_filter_settings_are_a_note(live):
    _, path, _ = live
    notes = Pipeline(PipelineConfig().with_value("persistence.static_rate", 0.01), None).load_map(path)
    assert len(notes) == 1 and "keep their filters' survival prior" in notes[0]
    # settings that loaded objects follow anyway (the deletion threshold, P_M and P_F, read live) are no mismatch
    assert Pipeline(PipelineConfig().with_value("persistence.delete_below", 0.4), None).load_map(path) == []
    assert Pipeline(PipelineConfig().with_value("persistence.p_miss", 0.7), None).load_map(path) == []
    with pytest.raises(ValueError, match="rigid"):
        Pipeline(PipelineConfig(), None).load_map(path, world_from_map=np.full((4, 4), 2.0))


def test_map_from_world_moves_every_object(live, tmp_path):
    pipe, path, _ = live
    c, s = math.cos(0.5), math.sin(0.5)
    T = np.array([[c, -s, 0, 1.0], [s, c, 0, -2.0], [0, 0, 1, 0.25], [0, 0, 0, 1]])
    f = tmp_path / "offset.txt"
    f.write_text("\n".join(" ".join(repr(float(x)) for x in row) for row in T))
    assert np.array_equal(read_transform(str(f)), T)
    assert np.array_equal(read_transform(" ".join(repr(float(x)) for x in T.ravel())), T)
    doc = read_map(path)
    m = _load(doc, path, world_from_map=read_transform(str(f)))
    states = saved_states(doc, path)
    for o in doc["objects"]:
        got = m.get(o["id"])
        assert np.allclose(got.points, transform_points(T, states[o["id"]]["points"]), atol=1e-5)
        # the box comes from the rebuilt (rotated) evidence: it holds the moved points (the saved
        # box's voxel centres) and lies within the axis-aligned box around the rotated saved box
        pts = transform_points(T, states[o["id"]]["points"])
        if not o["dynamic"] and len(pts):
            assert np.all(np.abs(pts - got.position) <= got.size / 2 + 0.05)
        moved = transform_points(T, np.asarray([o["position"]]))[0]
        # a rotated voxel lands in a new voxel (up to one voxel off per side) and the regrouped
        # counts may pass the support threshold one voxel further: two voxels of slack
        half = np.abs(T[:3, :3]) @ np.asarray(o["size"]) / 2 + 0.1
        assert np.all(got.position - got.size / 2 >= moved - half) and np.all(got.position + got.size / 2 <= moved + half)
    n = np.asarray(doc["floor"][:3])
    assert np.allclose(m.store.floor_w[0], T[:3, :3] @ n)


@pytest.mark.parametrize("spec,match", [("1 0 0", "16 finite"), (" ".join(["2"] * 16), "not a rigid")])
def test_bad_transforms_are_errors(tmp_path, spec, match):
    f = tmp_path / "t.txt"
    f.write_text(spec)
    with pytest.raises(MapFileError, match=match) as err:
        read_transform(str(f))
    assert "t.txt" in str(err.value)


def test_cli_run_continues_a_saved_map(tmp_path):
    def semmap(*args):
        res = CliRunner().invoke(cli, [str(a) for a in args])
        assert res.exit_code == 0, (res.output, res.exception)
        return " ".join(res.output.split())

    uri = "sim://office?seed=1&frames=60&size=160x120"
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    semmap("run", uri, "--frames", "0:30", "--export-map", a, "-q")
    out = semmap("run", uri, "--frames", "30:60", "--load-map", a, "--export-map", b)
    assert "continued the map of" in out and "0.03 s before this run's first" in out
    first, second = read_map(a), read_map(b)
    kept = {o["id"] for o in second["objects"]} | {o["id"] for o in second["deleted"]}
    assert {o["id"] for o in first["objects"]} <= kept
    res = CliRunner().invoke(cli, ["run", uri, "--map-age", "5", "-q"])
    assert isinstance(res.exception, SemmapError) and "need --load-map" in str(res.exception)
    (tmp_path / "broken.json").write_text('{"objects": [], "version": 2, "next_id": -3}')
    res = CliRunner().invoke(cli, ["run", uri, "--load-map", tmp_path / "broken.json", "-q"])
    assert isinstance(res.exception, SemmapError) and "broken.json: next_id" in str(res.exception)
