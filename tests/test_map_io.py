"""Map file: round trip, class_probs top-k, clear errors naming the file."""
from __future__ import annotations

import json

import numpy as np
import pytest

from semmap_core.classes import NUM_CLASSES, class_id
from semmap_core.config import PipelineConfig
from semmap_core.map_io import MapFileError, objects_from_map, read_map, write_map
from semmap_core.results import DeletedObject, ObjectView


def _objs():
    probs = np.zeros(NUM_CLASSES)
    probs[[class_id("chair"), class_id("bench"), class_id("couch")]] = [0.7, 0.2, 0.1]
    a = ObjectView(1, class_id("chair"), False, -1, np.array([1.0, 2.0, 0.5]), np.array([0.5, 0.5, 0.9]), 12,
                   0.97, 0.5, 9.0, np.zeros((0, 4)), probs)
    b = ObjectView(2, class_id("person"), True, 7, np.array([0.0, 1.0, 0.9]), np.array([0.5, 0.4, 1.7]), 30,
                   0.8, 1.0, 2.0, np.array([[1.0, 0.0, 1.0, 0.9], [2.0, 0.1, 1.1, 0.9]]))
    return a, b


def test_round_trip(tmp_path):
    a, b = _objs()
    p = tmp_path / "map.json"
    write_map(p, [a], [DeletedObject(b, 60, 2.0)], 90, PipelineConfig(), {"recording": "sim://office"})
    doc = read_map(p)
    assert doc["frames"] == 90 and doc["recording"] == "sim://office"
    assert doc["config"]["segmentation"]["voxel_size"] == 0.05
    o = doc["objects"][0]
    for key in ("id", "class_id", "class_name", "dynamic", "track_id", "position", "size", "updates", "persistence",
                "first_seen", "last_seen", "trajectory", "class_probs"):
        assert key in o
    assert o["class_name"] == "chair" and o["class_probs"] == {"chair": 0.7, "bench": 0.2, "couch": 0.1}
    d = doc["deleted"][0]
    assert d["deleted_frame"] == 60 and d["trajectory"] == [[1.0, 0.0, 1.0, 0.9], [2.0, 0.1, 1.1, 0.9]]
    objs, dels = objects_from_map(doc)
    assert np.allclose(objs[0].position, a.position) and objs[0].class_probs[class_id("bench")] == 0.2
    assert dels[0].object.dynamic and dels[0].frame == 60 and dels[0].object.trajectory.shape == (2, 4)
    assert [f.name for f in tmp_path.iterdir()] == ["map.json"]  # no temporary file left


@pytest.mark.parametrize("content,match", [
    (None, "not found"),
    ("{nope", "not a JSON file"),
    ('{"objects": 3}', "needs an 'objects' list"),
    ('{"objects": [{"id": 1}]}', r"objects\[0\] has no 'class_id'"),
    ('{"objects": [{"id": 1, "class_id": 56, "dynamic": false, "position": [0, 0], "size": [1, 1, 1]}]}',
     r"objects\[0\]\.position must be 3 finite numbers"),
    ('{"objects": [{"id": 1, "class_id": 999, "dynamic": false, "position": [0, 0, 0], "size": [1, 1, 1]}]}',
     "not a registered class"),
    ('{"objects": [], "format": "other"}', "format"),
])
def test_bad_files_name_the_file(tmp_path, content, match):
    p = tmp_path / "bad.json"
    if content is not None:
        p.write_text(content)
    with pytest.raises(MapFileError, match=match) as err:
        read_map(p)
    assert "bad.json" in str(err.value)


def test_write_map_refuses_nan_and_accepts_plain_dict_config(tmp_path):
    a, _ = _objs()
    write_map(tmp_path / "m.json", [a], [], 1, {"note": "plain"})
    assert json.loads((tmp_path / "m.json").read_text())["config"] == {"note": "plain"}
    a.position = np.array([np.nan, 0, 0])
    with pytest.raises(ValueError):
        write_map(tmp_path / "n.json", [a], [], 1, {})
    assert not (tmp_path / "n.json").exists()


def test_saved_states_reuse_what_read_map_decoded_once(tmp_path, monkeypatch):
    """read_map decodes every object's state to validate it; the first saved_states call takes
    those (each state decoded once), later calls decode afresh (the caller may change the arrays)."""
    import semmap_core.map_io as mio
    from semmap_core.persistence import make_filter

    a, _ = _objs()
    st = {"filter": make_filter(PipelineConfig().persistence, False, 0.0).state(),
          "points": np.array([[1.0, 2.0, 0.5], [1.1, 2.0, 0.6]]), "evidence_keys": np.array([3, 9]),
          "evidence_counts": np.array([2, 1]), "class_probs": a.class_probs, "gamma": 0.5, "misses": 1}
    p = tmp_path / "map.json"
    write_map(p, [a], [], 10, PipelineConfig(), state={"objects": {a.id: st}, "next_id": 2, "end_time": 1.0})
    calls = []
    decode = mio._decode_state
    monkeypatch.setattr(mio, "_decode_state", lambda *args: calls.append(args[1]) or decode(*args))
    doc = read_map(p)
    first = mio.saved_states(doc, p)
    assert calls == ["objects[0].state"]
    assert np.array_equal(first[a.id]["evidence_keys"], [3, 9]) and first[a.id]["misses"] == 1
    first[a.id]["points"][:] = 0.0  # a caller moving the points does not change what the next call gets
    again = mio.saved_states(doc, p)
    assert len(calls) == 2 and np.allclose(again[a.id]["points"], st["points"], atol=1e-6)
    assert json.loads(json.dumps(doc)) == json.loads(p.read_text())  # still the file's plain JSON
