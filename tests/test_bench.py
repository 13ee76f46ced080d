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
    # The step audit's rows and the bench's "paper's steps only" figure: every switch names a
    # config field whose help says the step is not the main paper's (or is the second paper's
    # merger, eqs. 5-8), and its off value validates.
    from semmap_app.benchmarks.mapping import PAPER_STEPS_ONLY, STEPS
    from semmap_core.config import PipelineConfig

    base = PipelineConfig()
    assert {key for key, _, _ in STEPS.values()} <= set(PAPER_STEPS_ONLY)
    for key, off, on in STEPS.values():
        assert off != on and PipelineConfig().with_value(key, on)  # both ends validate
        section, leaf = key.split(".")
        # every audited step is on by default (those found off were removed): "paper" differs
        assert getattr(getattr(base, section), leaf) == on, key
    for key, value in PAPER_STEPS_ONLY.items():
        section, leaf = key.split(".")
        field = type(getattr(base, section)).model_fields[leaf]
        assert "paper" in field.description or "eqs. 5-8" in field.description, key
        assert getattr(getattr(base.with_value(key, value), section), leaf) == value


def test_soak_growth_is_the_slope_after_warm_up_and_frames_reach_the_run(monkeypatch):
    import numpy as np

    from semmap_app.benchmarks import soak

    frames = np.arange(0, 2000, 100)
    rss = np.where(frames < 500, 0, 2**20 * 3 * frames / 1000)  # a warm-up step, then 3 MiB / 1000 frames
    assert soak.growth_per_1000(frames, rss, warm_up=500) == pytest.approx(3.0)
    asked = {}
    monkeypatch.setattr(soak, "soak", lambda n, **kw: asked.setdefault("n", n) and {
        "frames": n, "seconds": 1.0, "dropped": 0, "skipped": 0, "samples": [], "rrd_bytes": 10 * n,
        "uri": "sim://x", "period": 0.5})
    figs = {f.name: f.value for f in run_area("soak", quick=True, frames=40)}
    assert asked["n"] == 40 and figs[".rrd size"] == pytest.approx(0.01)


def test_bench_area_alias_runs_its_area(monkeypatch):
    # 'semmap bench detector-realism' is the realism area under the name issue 30 gives it.
    from typer.testing import CliRunner

    import semmap_app.commands.bench as bench_cmd
    from semmap_app.benchmarks import ALIASES, Figure
    from semmap_app.cli import cli

    assert all(a in areas() for a in ALIASES.values())
    ran = []
    monkeypatch.setattr(bench_cmd, "run_area", lambda area, quick, frames=None: ran.append(area) or
                        [Figure(area, "x", 1.0, "")])
    res = CliRunner().invoke(cli, ["bench", "detector-realism", "--quick"])
    assert res.exit_code == 0, res.output
    assert ran == ["realism"]
