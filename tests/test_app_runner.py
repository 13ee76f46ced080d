"""The runner's threading on a scripted source and pipeline: order, skips, dropping the oldest
frames when behind real time, config snapshots applied between frames only, replay from a
snapshot, stopping cleanly, and a failing frame counted instead of crashing the run."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from semmap_app.param_store import ParamStore
from semmap_app.playback import PlaybackControl
from semmap_app.runner import FrameRange, Runner
from semmap_core.errors import SemmapError
from semmap_core.frame import Frame, Intrinsics, SkipRecord
from semmap_core.results import FrameResult

K = Intrinsics(8, 6, 5.0, 5.0, 4.0, 3.0)


class ScriptedSource:
    """Frames 0..n-1 at ``rate`` Hz; indices in ``bad`` are skipped like a reader does."""

    uri = "scripted://"
    is_live = False

    def __init__(self, n: int, rate: float = 30.0, bad: tuple[int, ...] = ()):
        self.n, self.rate, self.bad = n, rate, set(bad)
        self.skipped: list[SkipRecord] = []
        self.opened = 0

    def __len__(self) -> int:
        return self.n

    def __iter__(self):
        self.opened += 1
        for i in range(self.n):
            if i in self.bad:
                self.skipped.append(SkipRecord(i, f"f{i}.png", "truncated"))
                continue
            yield Frame(i, i / self.rate, np.zeros((6, 8, 3), np.uint8), np.ones((6, 8), np.float32), K, np.eye(4))

    def close(self) -> None:
        pass


class ScriptedPipeline:
    """Records what it processed and with which config; ``state`` stands for the map."""

    def __init__(self, delay: float = 0.0, fail_at: int | None = None):
        self.delay, self.fail_at = delay, fail_at
        self.processed: list[tuple[int, float]] = []  # (frame, voxel size used)
        self.state: list[int] = []
        self.voxel = 0.05
        self.in_process = False
        self.config_during_process = 0

    def set_config(self, cfg) -> None:
        if self.in_process:
            self.config_during_process += 1
        self.voxel = cfg.segmentation.voxel_size

    def snapshot(self):
        return list(self.state)

    def restore(self, snap) -> None:
        self.state = list(snap)

    def process(self, frame: Frame) -> FrameResult:
        self.in_process = True
        try:
            voxel = self.voxel
            if self.delay:
                time.sleep(self.delay)
            if frame.index == self.fail_at:
                raise ValueError("stage broke")
            assert voxel == self.voxel  # nothing changed the config under this frame
            self.processed.append((frame.index, voxel))
            self.state.append(frame.index)
            return FrameResult(frame, {}, [], [], [], [], [], {"total": 1.0, "map": 0.5})
        finally:
            self.in_process = False


def test_frame_range_parse():
    assert FrameRange.parse("10:20") == FrameRange(10, 20)
    assert FrameRange.parse("5:") == FrameRange(5, None)
    assert FrameRange.parse(":7") == FrameRange(0, 7)
    assert FrameRange.parse("3") == FrameRange(3, 4)
    assert 5 in FrameRange(5, 6) and 6 not in FrameRange(5, 6)
    for bad in ("a:b", "5:5", "9:2", "-1:3"):
        with pytest.raises(SemmapError, match="--frames"):
            FrameRange.parse(bad)


def test_frames_in_order_with_range_and_skips():
    src, pipe, got, texts = ScriptedSource(20, bad=(4, 12, 19)), ScriptedPipeline(), [], []
    r = Runner(src, pipe, frames=FrameRange(2, 19), sinks=[got.append],
               text_sink=lambda *a: texts.append(a))
    stats = r.run(handle_sigint=False)
    expected = [i for i in range(2, 19) if i not in (4, 12)]
    assert [res.frame.index for res in got] == expected
    assert stats.frames == len(expected) and stats.dropped == 0
    # Skips ride on the next result; the one outside the range (19) is not reported.
    assert sorted(s.frame for s in stats.skipped) == [4, 12]
    assert [s.frame for s in got[expected.index(5)].skipped] == [4]
    assert r.last_result is got[-1]
    assert stats.stage_ms()["total"]["median"] == pytest.approx(1.0)


def test_thread_cpu_is_counted_per_runner_thread():
    """A sink burning ~5 ms of CPU a frame shows as the sink thread's CPU; the sleeping
    pipeline's time does not (sleep is no CPU)."""
    def busy_sink(_result):
        t = time.thread_time()
        while time.thread_time() - t < 0.005:
            pass

    stats = Runner(ScriptedSource(20), ScriptedPipeline(delay=0.005), sinks=[busy_sink]).run(handle_sigint=False)
    cpu = stats.cpu_ms_per_frame()
    assert set(cpu) == {"reader", "pipeline", "sinks"}
    assert 5.0 <= cpu["sinks"] < 15.0
    assert cpu["pipeline"] < 3.0


def test_realtime_drops_oldest_and_keeps_newest():
    # 60 frames at 200 Hz (0.3 s) through a pipeline taking 30 ms a frame: it cannot keep up.
    src, pipe, got = ScriptedSource(60, rate=200.0), ScriptedPipeline(delay=0.03), []
    texts = []
    stats = Runner(src, pipe, sinks=[got.append], realtime=True,
                   text_sink=lambda m, lvl, f, t: texts.append((m, lvl))).run(handle_sigint=False)
    idx = [res.frame.index for res in got]
    assert idx == sorted(idx) and idx[-1] == 59  # the newest frame is never the one dropped
    assert stats.dropped > 20 and stats.frames + stats.dropped == 60
    assert any("dropped" in m and lvl == "WARN" for m, lvl in texts)


def test_fast_playback_never_drops():
    src, pipe = ScriptedSource(30, rate=1000.0), ScriptedPipeline(delay=0.005)
    stats = Runner(src, pipe).run(handle_sigint=False)
    assert stats.frames == 30 and stats.dropped == 0


def test_config_changes_apply_between_frames_only():
    store = ParamStore()
    src, pipe, texts = ScriptedSource(80), ScriptedPipeline(delay=0.004), []
    stop = threading.Event()

    def writer():
        i = 0
        while not stop.is_set():
            store.set("segmentation.voxel_size", (0.05, 0.1)[i % 2])
            i += 1
            time.sleep(0.003)

    t = threading.Thread(target=writer)
    t.start()
    try:
        Runner(src, pipe, store=store, text_sink=lambda m, lvl, f, ts: texts.append((m, f))).run(handle_sigint=False)
    finally:
        stop.set()
        t.join()
    assert pipe.config_during_process == 0
    assert len({v for _, v in pipe.processed}) == 2  # both values were used, each for whole frames
    changes = [(m, f) for m, f in texts if m.startswith("config segmentation.voxel_size")]
    assert changes and all(f"from frame {f}" in m for m, f in changes)


@pytest.mark.parametrize("cache", [4, 40])
def test_replay_from_a_snapshot_reproduces_the_state(cache):
    src, pipe = ScriptedSource(30), ScriptedPipeline()
    control = PlaybackControl()
    seen = []

    def sink(res):
        seen.append(res.frame.index)
        if res.frame.index == 25 and seen.count(25) == 1:
            control.replay_from(13)  # snapshots every 5 frames: restores the one before frame 10
        replayed = any(b < a for a, b in zip(seen, seen[1:]))
        if replayed and res.frame.index == 29:
            control.stop()

    Runner(src, pipe, reopen=lambda: src, sinks=[sink], playback=control, snapshot_every=5,
           cache_frames=cache, hold_at_end=True).run(handle_sigint=False)
    # Results already in the queue (frames after 25) arrive before the replay starts.
    back = next(i for i in range(1, len(seen)) if seen[i] < seen[i - 1])
    first, second = seen[:back], seen[back:]
    assert second == list(range(10, 30))
    # After the replay the map state is exactly what an uninterrupted run gives.
    assert pipe.state == list(range(30))
    assert first[:10] == list(range(10))
    # A small cache re-reads the recording; a big one replays from memory.
    assert src.opened == (2 if cache == 4 else 1)


def test_stop_finishes_the_current_frame_and_keeps_results():
    src, pipe, got = ScriptedSource(500), ScriptedPipeline(delay=0.005), []
    r = Runner(src, pipe, sinks=[got.append])
    threading.Timer(0.2, r.stop).start()
    stats = r.run(handle_sigint=False)
    assert stats.interrupted and 0 < stats.frames < 500
    # Every frame the pipeline processed reached the sinks (nothing lost in the queues).
    assert [res.frame.index for res in got] == [i for i, _ in pipe.processed]


def test_a_failing_frame_is_counted_and_the_run_goes_on():
    src, pipe, texts = ScriptedSource(10), ScriptedPipeline(fail_at=3), []
    stats = Runner(src, pipe, text_sink=lambda m, lvl, f, t: texts.append((m, lvl))).run(handle_sigint=False)
    assert stats.frames == 9
    assert [s.frame for s in stats.skipped] == [3] and "stage broke" in stats.skipped[0].reason
    assert any(lvl == "ERROR" and "frame 3" in m for m, lvl in texts)


def test_a_failing_sink_stops_the_run_with_its_error():
    def bad_sink(res):
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        Runner(ScriptedSource(100), ScriptedPipeline(), sinks=[bad_sink]).run(handle_sigint=False)


def test_detector_config_change_applies_from_the_logged_frame():
    """Real pipeline and simulated detectors: switching the sim detector off (miss rate 1, no
    false boxes) mid-run takes effect on one frame for the detector stage and is logged there."""
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors import build_detectors
    from semmap_core.pipeline import Pipeline
    from semmap_core.recording import open_source

    from semmap_core.detectors.simulated import with_old_models

    # The old detector: miss_rate 0 / 1 switches every box on / off.
    cfg = with_old_models(PipelineConfig()).with_value("detectors.sim.miss_rate", 0.0)
    store = ParamStore(cfg)
    src = open_source("sim://office?frames=10&size=80x60&persons=0&layout=fixed")

    class Switching:  # flips the config while the reader yields frame 4 (the reader runs ahead)
        uri, is_live, skipped = src.uri, False, src.skipped

        def __len__(self):
            return len(src)

        def __iter__(self):
            for f in src:
                if f.index == 4:
                    store.set("detectors.sim.false_positives", 0.0)
                    store.set("detectors.sim.miss_rate", 1.0)
                yield f

        def close(self):
            src.close()

    got, texts = [], []
    pipe = Pipeline(cfg, build_detectors("sim", cfg))
    try:
        Runner(Switching(), pipe, sinks=[got.append], store=store,
               text_sink=lambda m, lvl, f, t: texts.append((m, f))).run(handle_sigint=False)
    finally:
        pipe.close()
    counts = [len(r.detections["sim"]) for r in got]
    first_off = [f for m, f in texts if m.startswith("config detectors.sim.miss_rate")]
    # The reader runs ahead by up to the queue depth, so the change may reach the pipeline at
    # any frame from 0 (nothing processed yet) to 4; what matters is that it applies from one
    # frame on, consistently, and is logged with that frame.
    assert len(first_off) == 1 and 0 <= first_off[0] <= 4
    k = [r.frame.index for r in got].index(first_off[0])
    assert all(c > 0 for c in counts[:k]) and all(c == 0 for c in counts[k:]), (counts, first_off)
    assert pipe.detectors is not None  # handed back to the pipeline after the run
