"""Reduced version of the issue-8 comparison (the full one, 3 seeds x 300+ frames at 640x480, is
in the closing report): with 20 % class confusion in the simulated detector, the semantic
association rule must leave fewer duplicates of one true object than the classes-equal rule,
without losing precision or recall. Both maps see the same frames and the same detections.
One seed, 200 frames at 320x240 (the detector's and evaluation's thresholds are image fractions)."""
from __future__ import annotations

import pytest

pytest.importorskip("semmap_core.pipeline")
pytest.importorskip("semmap_core.evaluation")

from semmap_core.config import PipelineConfig  # noqa: E402


def _cfg(rule: str) -> PipelineConfig:
    from semmap_core.detectors.simulated import with_old_models

    # The old simulated detectors on the original office: what this test measured.
    cfg = with_old_models(PipelineConfig()).with_value("detectors.sim.confusion", 0.2).with_value("detectors.sim.seed", 1)
    return cfg.with_value("association.class_rule", rule).with_value("semantics.merge_enabled", False)


@pytest.mark.timeout(180)
def test_semantic_rule_removes_confusion_duplicates():
    from semmap_core.detectors import build_detectors
    from semmap_core.evaluation import Evaluator
    from semmap_core.pipeline import Pipeline
    from semmap_core.recording import open_source

    rules = ("equal", "semantic")
    pipes = {r: Pipeline(_cfg(r), build_detectors("sim,sim-motion", _cfg(r))) for r in rules}
    evs = {r: Evaluator() for r in rules}
    src = open_source("sim://office?parts=1&seed=1&frames=200&size=320x240&layout=fixed")
    try:
        for frame in src:
            for r in rules:
                evs[r].add(pipes[r].process(frame))
    finally:
        src.close()
        for p in pipes.values():
            p.close()
    eq, sem = evs["equal"].summary(), evs["semantic"].summary()
    assert eq["duplicates"] > 0  # the confusion does produce duplicates under the old rule
    assert sem["duplicates"] < eq["duplicates"], (eq, sem)
    assert sem["precision"] >= eq["precision"], (eq, sem)
    # Joining confusable classes may cost a true object that sits right next to a confusable one
    # (a bench by a chair); over ~11 true objects allow one, not more.
    assert sem["recall"] >= eq["recall"] - 1.0 / max(eq["true_objects"], 1) - 1e-9, (eq, sem)
