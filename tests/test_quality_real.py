"""Map quality on real frames against a hand-made truth file: the shared 7-Scenes kitchen, frames
0-399, YOLOX-Nano + motion, default config (the short version of ``semmap eval
../shared/data/7scenes-redkitchen --truth .../truth.json``; it is the full run, ~15 s here).

Asserted at the real-quality issue's bars: precision >= 0.95, recall >= 0.85, no true object deleted
during the run (churn 0), no dynamic object left in the final map of this static kitchen, mean
position error <= 0.15 m.
"""
from __future__ import annotations

import pytest

from semmap_app.commands.eval import evaluate_with_truth
from semmap_core.config import PipelineConfig
from semmap_core.truth import load_truth


@pytest.fixture(scope="module")
def kitchen(shared):
    rec = shared / "data/7scenes-redkitchen"
    cfg = PipelineConfig().with_value("detectors.yolox.model", str(shared / "models/yolox-nano/yolox_nano.onnx"))
    return evaluate_with_truth(str(rec), cfg, "yolox,motion", load_truth(rec / "truth.json"))


def test_kitchen_map_meets_the_real_quality_bars(kitchen):
    s = kitchen
    assert s["frames"] == 400
    assert s["precision"] >= 0.95, s["false_positive_ids"]
    assert s["recall"] >= 0.85, s["missed_ids"]
    assert s["churn"] == 0, s["churned"]
    assert s["dynamic_left"] == 0
    assert s["position_error_m"] <= 0.15
