"""Map quality on the simulator with the calibrated detectors (the default ``sim`` + ``sim-motion``,
varied office layout): the short version of ``semmap eval sim://office?seed=N`` and of the held-out
report in the closing notes (seeds 1000-1019 at 900 frames, ``python tools/ab.py --sim-seeds ...``).

Two tuning seeds (below 1000), 300 frames at 320x240 so that rendering stays cheap. The bars are
set a little below what the default config reaches on them (a regression guard, not the issue's
bars, which the held-out report measures): precision, recall, position error, no ghosts, no static
object lost while out of view.
"""
from __future__ import annotations

import pytest

from semmap_core.config import PipelineConfig
from semmap_core.detectors import build_detectors
from semmap_core.evaluation import Evaluator
from semmap_core.pipeline import Pipeline
from semmap_core.recording import open_source

SEEDS = (7, 8)
# Reached on these runs with the default config: precision 1.00 / 1.00, recall 0.875 / 0.69,
# position error 0.128 / 0.105 m.
PRECISION, RECALL, POSITION = 0.90, 0.65, 0.15


def _evaluate(seed: int) -> dict:
    cfg = PipelineConfig()
    src = open_source(f"sim://office?seed={seed}&frames=300&size=320x240")
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    ev = Evaluator()
    for frame in src:
        ev.add(pipe.process(frame))
    pipe.close()
    src.close()
    return ev.summary()


@pytest.fixture(scope="module")
def runs():
    return {seed: _evaluate(seed) for seed in SEEDS}


def test_calibrated_simulator_map_quality(runs):
    for seed, s in runs.items():
        brief = {k: s[k] for k in ("precision", "recall", "position_error_m", "ghosts", "static_lost_out_of_view")}
        assert s["precision"] >= PRECISION, (seed, brief)
        assert s["recall"] >= RECALL, (seed, brief)
        assert s["position_error_m"] <= POSITION, (seed, brief)
        assert s["ghosts"] == 0 and s["static_lost_out_of_view"] == 0, (seed, brief)
