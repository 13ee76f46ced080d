"""Every benchmark area runs in its quick form and prints finite figures, so `semmap bench`
cannot rot. The figures themselves are never asserted (these machines are noisy)."""
from __future__ import annotations

import math

import pytest

from semmap_app.benchmarks import areas, run_area


@pytest.mark.parametrize("area", areas())
def test_benchmark_area_runs_quick(area, shared, monkeypatch):
    monkeypatch.setenv("SEMMAP_SHARED", str(shared))
    figures = run_area(area, quick=True)
    assert figures, f"benchmark {area} printed no figures"
    for f in figures:
        assert f.area == area and f.name and f.unit is not None
        assert math.isfinite(f.value), f"{area}: {f.name} = {f.value}"


def test_paper_steps_only_switches_off_real_additions():
    # The bench's "paper's steps only" figure: every switch names a config field, differs from
    # its default, and the field's help says the step is not the main paper's (or is the second
    # paper's merger, eqs. 5-8).
    from semmap_app.benchmarks.mapping import PAPER_STEPS_ONLY
    from semmap_core.config import PipelineConfig

    base = PipelineConfig()
    for key, value in PAPER_STEPS_ONLY.items():
        section, leaf = key.split(".")
        field = type(getattr(base, section)).model_fields[leaf]
        assert getattr(getattr(base, section), leaf) != value, f"{key} is already {value!r} by default"
        assert "paper" in field.description or "eqs. 5-8" in field.description, key
        assert getattr(getattr(base.with_value(key, value), section), leaf) == value
