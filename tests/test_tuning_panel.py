"""The viser tuning panel: generated from the config model, bounded, validated, thread-safe."""
from __future__ import annotations

import threading

import pytest

from semmap_app.param_store import ParamStore, leaf_values
from semmap_app.playback import PlaybackControl
from semmap_app.tuning_panel import TuningPanel, field_spec, iter_fields
from semmap_core.config import PipelineConfig
from semmap_core.errors import ConfigError


@pytest.fixture
def panel():
    store = ParamStore()
    p = TuningPanel(store, PlaybackControl(), port=0)
    yield p
    p.close()


def test_every_config_field_has_a_bounded_control(panel):
    leaves = [path for path, _ in leaf_values(PipelineConfig())]
    assert sorted(panel.handles) == sorted(leaves)
    for path, info, is_section in iter_fields(PipelineConfig):
        if is_section:
            continue
        spec = field_spec(info)
        handle = panel.handles[path]
        if spec["kind"] in ("int", "float") and type(handle).__name__ == "GuiSliderHandle":
            assert handle.min == pytest.approx(spec["min"]) and handle.max == pytest.approx(spec["max"])


def test_panel_binds_loopback_only(panel):
    assert panel.server.get_host() == "127.0.0.1"


def test_control_writes_store_and_out_of_range_is_refused(panel):
    store = panel.store
    panel.handles["segmentation.voxel_size"].value = 0.1
    assert store.config.segmentation.voxel_size == pytest.approx(0.1)
    assert [c.path for c in store.take_changes()] == ["segmentation.voxel_size"]
    panel.handles["tracking.max_age"].value = 1000  # bound is 100
    assert store.config.tracking.max_age == 1
    assert panel.handles["tracking.max_age"].value == 1  # reverted
    assert "refused" in panel.message.content and "max_age" in panel.message.content
    panel.handles["fusion.dynamic_classes"].value = "person, dog"
    assert store.config.fusion.dynamic_classes == ["person", "dog"]


def test_store_changes_are_atomic_under_concurrent_writers():
    store = ParamStore()
    stop = threading.Event()

    def writer(path, values):
        i = 0
        while not stop.is_set():
            store.set(path, values[i % 2])
            i += 1

    threads = [threading.Thread(target=writer, args=("segmentation.voxel_size", (0.05, 0.1))),
               threading.Thread(target=writer, args=("detectors.yolox.confidence", (0.5, 0.7)))]
    for t in threads:
        t.start()
    versions = []
    for _ in range(2000):
        v, cfg = store.snapshot()
        versions.append(v)
        # A snapshot is immutable: reading it twice gives the same values whatever the writers do.
        a = (cfg.segmentation.voxel_size, cfg.detectors.yolox.confidence)
        b = (cfg.segmentation.voxel_size, cfg.detectors.yolox.confidence)
        assert a == b
    stop.set()
    for t in threads:
        t.join()
    assert versions == sorted(versions) and versions[-1] > 0
    with pytest.raises(ConfigError):
        store.set("segmentation.voxel_size", -1.0)


def _click(button) -> None:
    button.value = True  # setting a button's value from Python fires its click callbacks


def test_save_and_load_from_panel(panel, tmp_path):
    path = tmp_path / "tuned.toml"
    panel.handles["association.max_distance"].value = 0.7
    panel.file_handles["path"].value = str(path)
    _click(panel.file_handles["save"])
    assert PipelineConfig.load(path).association.max_distance == pytest.approx(0.7)
    fresh = TuningPanel(ParamStore(), None, port=0)
    try:
        fresh.file_handles["path"].value = str(path)
        _click(fresh.file_handles["load"])
        assert fresh.store.config.association.max_distance == pytest.approx(0.7)
        assert fresh.handles["association.max_distance"].value == pytest.approx(0.7)
        fresh.file_handles["path"].value = str(tmp_path / "missing.toml")
        _click(fresh.file_handles["load"])
        assert "cannot load" in fresh.message.content and "missing.toml" in fresh.message.content
    finally:
        fresh.close()


def test_playback_control_pause_step_seek():
    c = PlaybackControl()
    assert c.next_action(0) == ("play", 0)
    c.pause()
    assert c.next_action(1, timeout=0.01) == ("idle", 1)
    c.step()
    assert c.next_action(1, timeout=0.01) == ("play", 1)
    assert c.next_action(2, timeout=0.01) == ("idle", 2)
    c.replay_from(0)
    assert c.next_action(2, timeout=0.01) == ("seek", 0)
    c.play()
    c.set_loop(3, 5)
    assert c.next_action(4) == ("play", 4)
    assert c.next_action(5) == ("seek", 3)
    c.stop()
    assert c.next_action(3) == ("stop", -1)
