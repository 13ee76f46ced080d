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
