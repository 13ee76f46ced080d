"""Live tuning while frames run: atomic config snapshots, replay, saved configs, a real browser."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from conftest import CHROMIUM, CHROMIUM_ARGS
from semmap_app.param_store import ParamStore
from semmap_app.playback import PlaybackControl
from semmap_app.runner import FrameRange, Runner
from semmap_app.tuning_panel import TuningPanel
from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.pipeline import Pipeline
from semmap_core.recording import open_source

# A small, fast simulated recording: the sim detectors are deterministic per frame, so two
# passes over the same frames with the same parameters must give the same map.
URI = "sim://office?seed=5&frames=60&size=320x240"


class RecordingPipeline(Pipeline):
    """Records, for each frame, the config object the stages saw at the start and in the middle."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.seen: list[tuple[int, PipelineConfig, PipelineConfig]] = []
        update = self.map.update

        def map_update(segments, frame, *rest, **kw):  # the middle of a frame
            self._mid = self._config
            time.sleep(0.002)  # give a concurrent writer every chance to interfere
            return update(segments, frame, *rest, **kw)

        self.map.update = map_update

    def process(self, frame, detections=None):
        result = super().process(frame, detections)
        self.seen.append((frame.index, self._mid, self._config))
        return result

    def restore(self, snap):
        super().restore(snap)
        self.map.update = self.map.update  # restore replaced the map: re-wrap it
        update = self.map.update

        def map_update(segments, frame, *rest, **kw):
            self._mid = self._config
            return update(segments, frame, *rest, **kw)

        self.map.update = map_update


def make_runner(store, control=None, frames=None, sinks=None, hold=False, pipeline_cls=Pipeline):
    cfg = store.config
    pipe = pipeline_cls(cfg, build_detectors("sim,sim-motion", cfg))
    return Runner(open_source(URI), pipe, reopen=lambda: open_source(URI), frames=frames or FrameRange(),
                  sinks=sinks or [], store=store, playback=control, hold_at_end=hold, snapshot_every=5)


def map_signature(objects):
    return sorted((o.class_id, o.dynamic, o.updates, tuple(np.round(o.position, 6)), tuple(np.round(o.size, 6)))
                  for o in objects)


def run_in_thread(runner):
    t = threading.Thread(target=runner.run, kwargs={"handle_sigint": False}, daemon=True)
    t.start()
    return t


def wait_for(cond, timeout=60.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.01)
    return False


def test_changes_from_another_thread_apply_between_frames_only():
    store = ParamStore()
    panel = TuningPanel(store, None, port=0)
    try:
        runner = make_runner(store, frames=FrameRange(0, 40), pipeline_cls=RecordingPipeline)
        stop = threading.Event()

        def writer():  # the panel's callbacks run on other threads; hammer two controls
            i = 0
            while not stop.is_set():
                panel.handles["segmentation.voxel_size"].value = (0.05, 0.08)[i % 2]
                panel.handles["association.max_distance"].value = (1.0, 0.8)[i % 2]
                i += 1
                time.sleep(0.001)

        w = threading.Thread(target=writer, daemon=True)
        w.start()
        runner.run(handle_sigint=False)
        stop.set()
        w.join()
        seen = runner.pipeline.seen
        assert len(seen) == 40
        versions = {id(c) for _, _, c in seen}
        assert len(versions) > 1, "the writer's changes never reached the pipeline"
        for index, mid, end in seen:
            assert mid is end, f"frame {index}: the config changed in the middle of the frame"
    finally:
        panel.close()


def test_a_change_takes_effect_on_the_next_frame():
    store, control = ParamStore(), PlaybackControl()
    control.pause()
    results = []
    runner = make_runner(store, control, frames=FrameRange(0, 10), sinks=[results.append],
                         pipeline_cls=RecordingPipeline)
    t = run_in_thread(runner)
    try:
        control.step()
        assert wait_for(lambda: len(results) == 1)
        store.set("segmentation.voxel_size", 0.1)
        control.step()
        assert wait_for(lambda: len(results) == 2)
        seen = runner.pipeline.seen
        assert seen[0][2].segmentation.voxel_size == pytest.approx(0.05)
        assert seen[1][2].segmentation.voxel_size == pytest.approx(0.1)
    finally:
        control.stop()
        t.join(timeout=30)


def test_replay_with_unchanged_parameters_reproduces_the_map():
    store, control = ParamStore(), PlaybackControl()
    finals = []
    done = threading.Event()

    def sink(result):
        if result.frame.index == 39:
            finals.append(map_signature(result.objects))
            done.set()

    runner = make_runner(store, control, frames=FrameRange(0, 40), sinks=[sink], hold=True)
    t = run_in_thread(runner)
    try:
        assert done.wait(120)
        done.clear()
        control.replay_from(17)  # restores the snapshot at frame 15 and runs on from there
        assert done.wait(120)
        assert len(finals) == 2 and finals[0] and finals[0] == finals[1]
    finally:
        control.stop()
        t.join(timeout=30)


def test_saved_config_reproduces_the_map(tmp_path):
    store = ParamStore()
    panel = TuningPanel(store, None, port=0, save_path=tmp_path / "tuned.toml")
    try:
        panel.handles["segmentation.voxel_size"].value = 0.08
        panel.handles["association.max_distance"].value = 0.7
        panel.handles["persistence.p_miss"].value = 0.5
        panel.file_handles["save"].value = True  # click
    finally:
        panel.close()
    tuned = []
    r1 = make_runner(store, frames=FrameRange(0, 40), sinks=[lambda r: tuned.append(map_signature(r.objects))])
    r1.run(handle_sigint=False)
    reloaded = ParamStore(PipelineConfig.load(tmp_path / "tuned.toml"))
    again = []
    r2 = make_runner(reloaded, frames=FrameRange(0, 40), sinks=[lambda r: again.append(map_signature(r.objects))])
    r2.run(handle_sigint=False)
    default = []
    r3 = make_runner(ParamStore(), frames=FrameRange(0, 40), sinks=[lambda r: default.append(map_signature(r.objects))])
    r3.run(handle_sigint=False)
    assert tuned[-1] == again[-1]
    assert tuned[-1] != default[-1], "the tuned parameters should change the map"


@pytest.mark.skipif(CHROMIUM is None, reason="Debian chromium is not installed (apt-get install chromium)")
def test_browser_moves_voxel_slider_and_the_output_changes():
    sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
    store, control = ParamStore(), PlaybackControl()
    control.pause()
    results = []
    panel = TuningPanel(store, control, port=0)
    runner = make_runner(store, control, frames=FrameRange(0, 30), sinks=[results.append], hold=True)
    panel.attach(runner)
    t = run_in_thread(runner)

    def points_per_segment(rs):
        n = [len(s.points) for r in rs for s in r.segments]
        return np.mean(n) if n else 0.0

    try:
        for _ in range(6):
            control.step()
        assert wait_for(lambda: len(results) == 6)
        before = points_per_segment(results)
        with sync_api.sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
            try:
                page = browser.new_page()
                page.goto(panel.url)
                label = page.locator("label", has_text="voxel_size [m]").first
                label.wait_for(timeout=60000)
                thumb = page.locator(f'[id="{label.get_attribute("for")}"] [role="slider"]')
                thumb.focus()
                for _ in range(30):  # 30 steps of 0.005 m: 0.05 -> 0.2 m
                    thumb.press("ArrowRight")
                assert wait_for(lambda: store.config.segmentation.voxel_size > 0.19, 30)
                assert page.get_by_text("frame 5").count() > 0  # the status line follows the run
                page.get_by_role("button", name="replay from frame N").click()
            finally:
                browser.close()
        assert wait_for(lambda: runner.stats.frames >= 6)
        for _ in range(6):  # paused: the replay waits for steps
            control.step()
        assert wait_for(lambda: len(results) == 12)
        replayed = results[6:]
        assert [r.frame.index for r in replayed] == list(range(6))
        after = points_per_segment(replayed)
        assert after < 0.5 * before, (before, after)
    finally:
        control.stop()
        t.join(timeout=30)
        panel.close()
