"""SORT against the reference tracker's output on every MOT15 sequence, and the Detection API."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pytest

from semmap_core.config import TrackingConfig
from semmap_core.frame import NO_TRACK, Detection
from semmap_core.errors import RecordingError
from semmap_core.tracking import Sort, read_mot_detections

SEQS = ["ADL-Rundle-6", "ADL-Rundle-8", "ETH-Bahnhof", "ETH-Pedcross2", "ETH-Sunnyday", "KITTI-13",
        "KITTI-17", "PETS09-S2L1", "TUD-Campus", "TUD-Stadtmitte", "Venice-2"]
CASES = [(s, "sort_default", 1, 3) for s in SEQS] + [
    (s, "sort_maxage3_minhits1", 3, 1) for s in ["ETH-Sunnyday", "KITTI-17", "TUD-Campus"]]


def load_frames(shared: Path, seq: str) -> list[np.ndarray]:
    return read_mot_detections(shared / "oracles" / "mot15-detections" / seq / "det.txt")


def assert_same_tracks(mine: np.ndarray, ref: np.ndarray) -> None:
    """Rows frame,id,x,y,w,h: same boxes per frame within 0.01 px, ids equal up to a bijection."""
    assert len(mine) == len(ref)
    mine_to_ref: dict[int, int] = {}
    ref_to_mine: dict[int, int] = {}
    for f in np.unique(ref[:, 0]):
        a = mine[mine[:, 0] == f]
        b = ref[ref[:, 0] == f]
        assert len(a) == len(b), f"frame {f}: {len(a)} tracks, reference {len(b)}"
        dist = np.abs(a[None, :, 2:6] - b[:, None, 2:6]).max(axis=2)  # (ref, mine)
        j = dist.argmin(axis=1)
        assert np.all(dist[np.arange(len(b)), j] <= 0.01 + 1e-9), f"frame {f}: box differs"
        assert len(set(j.tolist())) == len(b), f"frame {f}: ambiguous boxes"
        for mi, ri in zip(a[j, 1].astype(int), b[:, 1].astype(int)):
            assert mine_to_ref.setdefault(mi, ri) == ri, f"frame {f}: id {mi} changed its reference id"
            assert ref_to_mine.setdefault(ri, mi) == mi, f"frame {f}: reference id {ri} split"


@pytest.mark.parametrize("seq,kind,max_age,min_hits", CASES, ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_reproduces_reference_sort(shared, seq, kind, max_age, min_hits):
    tracker = Sort(TrackingConfig(max_age=max_age, min_hits=min_hits, iou_threshold=0.3))
    rows = []
    for f, dets in enumerate(load_frames(shared, seq), start=1):
        for r in tracker.update_arrays(dets):
            rows.append((f, r[4], r[0], r[1], r[2] - r[0], r[3] - r[1]))
    ref = np.loadtxt(shared / "oracles" / "sort" / f"{seq}.{kind}.scipy.txt", delimiter=",", ndmin=2)
    assert len(ref) > 100
    assert_same_tracks(np.array(rows), ref[:, :6])


def _dets(arr: np.ndarray) -> list[Detection]:
    return [Detection(box=r[:4].copy(), score=float(r[4]), class_id=i % 3, source="yolox",
                      dynamic=bool(i % 2), class_scores=np.full(3, 0.1 * i)) for i, r in enumerate(arr)]


def test_detection_api_matches_array_api_and_keeps_fields(shared):
    frames = load_frames(shared, "TUD-Campus")
    a = Sort(TrackingConfig())
    b = Sort(TrackingConfig())
    untracked = 0
    for dets in frames:
        ref_ids = set(a.update_arrays(dets)[:, 4].astype(int).tolist())
        inp = _dets(dets)
        out = b.update(inp)
        assert len(out) == len(inp)
        for d_in, d_out in zip(inp, out):
            assert d_out is not d_in
            assert np.array_equal(d_out.box, d_in.box)
            assert (d_out.score, d_out.class_id, d_out.source, d_out.dynamic) == \
                (d_in.score, d_in.class_id, d_in.source, d_in.dynamic)
            assert d_out.class_scores is d_in.class_scores
        got = [d.track_id for d in out]
        untracked += got.count(NO_TRACK)
        assert set(got) - {NO_TRACK} == ref_ids
        assert len(ref_ids) == len(got) - got.count(NO_TRACK)  # one detection per confirmed track
    assert untracked > 0


def test_new_track_confirmed_after_min_hits():
    t = Sort(TrackingConfig(max_age=1, min_hits=3))
    for _ in range(5):  # get past the first min_hits frames (where everything is output)
        t.update([])
    box = np.array([100.0, 100.0, 150.0, 200.0])
    ids = []
    for k in range(6):
        ids.append(t.update([Detection(box=box + 2.0 * k, score=0.9, class_id=0, source="sim")])[0].track_id)
    assert ids[:3] == [NO_TRACK] * 3  # born, then 2 hits: not yet confirmed
    assert ids[3] != NO_TRACK and len(set(ids[3:])) == 1
    t.update([])
    t.update([])  # unseen for 2 > max_age frames: the track dies
    again = t.update([Detection(box=box + 12.0, score=0.9, class_id=0, source="sim")])[0]
    assert again.track_id == NO_TRACK


def test_bad_boxes_are_untracked_not_fatal():
    t = Sort(TrackingConfig(min_hits=0))
    dets = [Detection(box=np.array([10.0, 10.0, 10.0, 50.0]), score=1, class_id=0, source="x"),
            Detection(box=np.array([np.nan, 1.0, 5.0, 5.0]), score=1, class_id=0, source="x"),
            Detection(box=np.array([10.0, 10.0, 40.0, 50.0]), score=1, class_id=0, source="x")]
    for _ in range(3):
        out = t.update(dets)
        assert [d.track_id for d in out][:2] == [NO_TRACK, NO_TRACK]
        assert out[2].track_id == 1
    assert t.num_tracks == 1



def test_degenerate_boxes_through_the_array_api_leave_the_other_tracks_alone():
    # update_arrays takes raw boxes: a zero-width one gives IoU 0 / 0 and a state whose predicted
    # box is not finite; that track is dropped, the good one keeps its id and follows its box
    t = Sort(TrackingConfig(min_hits=0))
    flat = [100.0, 100.0, 100.0, 140.0, 1.0]
    for k in range(5):
        good = [10.0 + k, 10.0, 40.0 + k, 50.0, 1.0]
        out = t.update_arrays(np.array([good, flat]))
        row = out[out[:, 4] == 1]
        assert len(row) == 1 and np.allclose(row[0, :4], good[:4], atol=1.0)
    assert t.num_tracks == 2  # the good track and this frame's newborn flat one

def test_deepcopy_snapshot_and_reset(shared):
    frames = load_frames(shared, "KITTI-17")
    t = Sort(TrackingConfig())
    for dets in frames[:50]:
        t.update_arrays(dets)
    snap = copy.deepcopy(t)
    first = [t.update_arrays(d) for d in frames[50:80]]
    again = [snap.update_arrays(d) for d in frames[50:80]]
    for x, y in zip(first, again):
        assert np.array_equal(x, y)
    t.reset()
    assert t.num_tracks == 0 and t.frame_count == 0
    assert t.update_arrays(frames[0])[:, 4].min() == 1


def test_read_mot_detections_errors_name_the_file(tmp_path):
    bad = tmp_path / "det.txt"
    bad.write_text("1,-1,2,3\n")
    with pytest.raises(RecordingError, match="det.txt"):
        read_mot_detections(bad)
    gap = tmp_path / "gap.txt"
    gap.write_text("1,-1,0,0,10,20,0.9,-1,-1,-1\n3,-1,5,5,10,10,0.8,-1,-1,-1\n")
    frames = read_mot_detections(gap)
    assert [len(f) for f in frames] == [1, 0, 1]  # the empty frame 2 is kept
    np.testing.assert_array_equal(frames[0], [[0, 0, 10, 20, 0.9]])
