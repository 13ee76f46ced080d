"""Short versions of the warehouse quality bars on ``sim://warehouse`` (the full runs, >= 3 seeds,
are ``python -m semmap_app.benchmarks.layers --seeds 1 2 3 --frames 400``), and the layers
benchmark run once with ``quick=True`` so it cannot rot (its figures are not asserted)."""
from __future__ import annotations

import math

import pytest

pytest.importorskip("open3d")


def test_short_warehouse_quality():
    from semmap_app.benchmarks.layers import quality
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors.simulated import with_old_models

    # The old simulated CNN detector: what these bars measured.
    q = quality(seed=4, frames=50, every=2, cfg=with_old_models(PipelineConfig()))
    assert q["objects_in_view"] >= 30
    assert q["detection_rate"] >= 0.85, q
    assert q["grid_cells"] >= 40
    assert q["grid_accuracy_after"] >= 0.97, q
    assert q["grid_accuracy_after"] >= q["grid_accuracy_before"], q
    rack = q["per_class"]["rack"]
    assert rack["detected"] > 0 and not math.isnan(rack["class_acc_fused"])


def test_layers_benchmark_runs():
    from semmap_app.benchmarks import layers

    figs = layers.run(quick=True)
    names = {f.name for f in figs}
    assert "grid update + warehouse detector median" in names and "TSDF integration median" in names
    assert all(f.value >= 0 and f.unit == "ms" for f in figs)
