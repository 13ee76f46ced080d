"""``semmap batch`` (every recording x parameter set as a Ray task, results table and plots) and
``semmap sweep`` (Ray Tune search for the best F1); the work is in ``semmap_app.batch``."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from semmap_app import source_options as so
from semmap_app.benchmarks import fmt
from semmap_app.cli import cli
from semmap_app.param_store import value_at
from semmap_core.config import PipelineConfig
from semmap_core.errors import SemmapError

_RAY = "Ray"


def _base_config(config: Path | None, model: Path | None) -> tuple[PipelineConfig, str]:
    cfg = PipelineConfig.load(config) if config else PipelineConfig()
    text = Path(config).read_text(encoding="utf-8") if config else ""
    if model is not None:
        if not model.is_file():
            raise SemmapError(f"--model {model}: no such file")
        cfg = cfg.with_value("detectors.yolox.model", str(model.resolve()))
        text += f"\nmodel={model.resolve()}"
    return cfg, text


def _uri(recording: str) -> str:
    """Paths as absolute paths (workers share the file system); URIs as they are."""
    return recording if "://" in recording else str(Path(recording).resolve())


def _truths(recordings: list[str], truth: list[Path]) -> list[tuple]:
    """(truth object, truth file) per recording: one --truth per recording in order ('-' for none),
    or a single one for every recording that is not sim://."""
    from semmap_core.truth import load_truth

    if truth and len(truth) not in (1, len(recordings)):
        raise SemmapError(f"--truth given {len(truth)} times for {len(recordings)} recordings: give one per "
                          "recording (in order, '-' for none) or one for all")
    out = []
    for i, rec in enumerate(recordings):
        t = None if not truth else (truth[0] if len(truth) == 1 else truth[i])
        if t is None or str(t) == "-" or (len(truth) == 1 and len(recordings) > 1 and rec.startswith("sim://")):
            out.append((None, None))
        else:
            out.append((load_truth(t), str(Path(t).resolve())))
    return out


def _fmt(v) -> str:
    return fmt(v, ".3f")


def summary_table(rows: list[dict], title: str) -> Table:
    t = Table(title=title)
    for col in ("recording", "parameters", "status", "f1", "precision", "recall", "pos err m", "frames", "frames/s",
                "wall s", "host"):
        t.add_column(col, justify="right" if col not in ("recording", "parameters", "status", "host") else "left")
    for r in rows:
        params = ", ".join(f"{k}={v}" for k, v in json.loads(r.get("params") or "{}").items()) or "-"
        err = str(r.get("error") or "")
        status = r["status"] if r["status"] == "ok" else f"[red]error[/]: {err[:120] + ('…' if len(err) > 120 else '')}"
        t.add_row(Path(r["recording"]).name if "://" not in r["recording"] else r["recording"], params, status,
                  _fmt(r.get("f1")), _fmt(r.get("precision")), _fmt(r.get("recall")), _fmt(r.get("position_error_m")),
                  _fmt(r.get("frames")), _fmt(r.get("fps")), _fmt(r.get("wall_s")), _fmt(r.get("host")))
    return t


@cli.command(rich_help_panel="Measure")
def batch(
    recordings: list[str] = typer.Argument(..., help="Recordings (paths every Ray worker can read, or sim://...)"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="Base pipeline config (.toml/.yaml/.json)"),
    truth: list[Path] = typer.Option([], "--truth", help="Truth file: one per recording in order ('-' for none), "
                                                          "or one for every recording that is not sim://"),
    sweep: list[str] = typer.Option([], "--sweep", help="NAME=V1,V2,... : every value of a config field "
                                                         "(repeat for a grid), e.g. tracking.min_hits=1,3,5"),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster: 'auto' or ray://HOST:10001 "
                                                                  "(default: a local Ray on this machine)",
                                          rich_help_panel=_RAY),
    cpus: Optional[int] = typer.Option(None, "--cpus", min=1, help="CPUs of the local Ray (default: all)",
                                       rich_help_panel=_RAY),
    out: Path = typer.Option(Path("semmap-batch"), "--out", help="Output folder (re-running skips its finished rows)"),
    detectors: Optional[str] = typer.Option(None, "--detectors", help="Detectors (default: sim,sim-motion for "
                                                                      "sim://, else yolox,motion)"),
    model: Optional[Path] = typer.Option(None, "--model", help="YOLOX ONNX model (a path every worker can read)"),
    frames: Optional[int] = typer.Option(None, "--frames", min=1, help="Only the first N frames of each recording"),
    redo: bool = typer.Option(False, "--redo", help="Run every row again, also the finished ones"),
    color_topic: Optional[str] = so.color_topic_option(),
    depth_topic: Optional[str] = so.depth_topic_option(),
    info_topic: Optional[str] = so.info_topic_option(),
    pose_frame: Optional[str] = so.pose_frame_option(),
) -> None:
    """Run every (recording x parameter set) as a Ray task; write each map, its metrics, a results table
    (Parquet + CSV) and plots of each metric against each swept parameter."""
    from semmap_app import batch as b
    from semmap_app.session import default_detectors

    console = Console()
    base, base_text = _base_config(config, model)
    sweeps = [b.parse_sweep(s) for s in sweep]
    sets = b.parameter_sets(sweeps)
    for params in sets:  # a bad name or value stops the batch before any run
        b.apply_params(base, params)
    uris = [_uri(r) for r in recordings]
    truths = _truths(uris, truth)
    src_opts = so.source_options(color_topic, depth_topic, info_topic, pose_frame)
    specs = [b.RunSpec(uri, params, b.apply_params(base, params), detectors or default_detectors(uri), t, tf, frames,
                       base_text, src_opts) for uri, (t, tf) in zip(uris, truths) for params in sets]
    started = b.connect(address, cpus)
    try:
        def progress(row: dict, done: int, total: int) -> None:
            what = "ok" if row["status"] == "ok" else f"error: {row['error']}"
            console.print(f"[{done}/{total}] {row['recording']} {row['params']}: {what}", highlight=False)

        res = b.run_batch(specs, out, on_row=progress, redo=redo)
    finally:
        if started:
            b._ray().shutdown()
    plots = b.write_plots(res.rows, out)
    console.print(summary_table(res.rows, f"semmap batch: {len(res.rows)} runs ({res.ran} run now, "
                                          f"{res.skipped} finished before)"))
    failed = sum(r["status"] != "ok" for r in res.rows)
    console.print(f"results: {out / 'results.parquet'}, {out / 'results.csv'}; maps in {out / 'maps'}; "
                  f"{len(plots)} plots in {out / 'plots'}" + (f"; [red]{failed} runs failed[/]" if failed else ""),
                  highlight=False)


@cli.command(rich_help_panel="Measure")
def sweep(
    recordings: list[str] = typer.Argument(..., help="Recordings with truth: sim://... or paths with --truth"),
    param: list[str] = typer.Option(..., "--param", help="NAME=uniform(LO,HI) | loguniform(LO,HI) | randint(LO,HI) | "
                                                          "choice(V1,V2) | V1,V2 (a grid); repeat for more"),
    samples: int = typer.Option(8, "--samples", min=1, help="Trials drawn (a grid is repeated this many times)"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="Base pipeline config"),
    truth: list[Path] = typer.Option([], "--truth", help="Truth file per recording (as for batch)"),
    address: Optional[str] = typer.Option(None, "--address", help="Ray cluster: 'auto' or ray://HOST:10001",
                                          rich_help_panel=_RAY),
    cpus: Optional[int] = typer.Option(None, "--cpus", min=1, help="CPUs of the local Ray", rich_help_panel=_RAY),
    out: Path = typer.Option(Path("semmap-sweep"), "--out", help="Output folder: trials.csv, best.toml, tune/"),
    detectors: Optional[str] = typer.Option(None, "--detectors", help="Detectors (default as for run)"),
    model: Optional[Path] = typer.Option(None, "--model", help="YOLOX ONNX model"),
    frames: Optional[int] = typer.Option(None, "--frames", min=1, help="Only the first N frames of each recording"),
) -> None:
    """Search config parameters with Ray Tune for the best mean F1 over recordings with truth."""
    from semmap_app import batch as b
    from semmap_app.session import default_detectors

    console = Console()
    base, _ = _base_config(config, model)
    uris = [_uri(r) for r in recordings]
    truths = _truths(uris, truth)
    for uri, (t, _) in zip(uris, truths):
        if t is None and not uri.startswith("sim://"):
            raise SemmapError(f"{uri}: a sweep scores F1 against truth: give --truth for it (or use sim://)")
    space = dict(b.parse_space(p) for p in param)
    for name in space:  # an unknown field stops before any trial
        b.apply_params(base, {name: value_at(base, name)})
    started = b.connect(address, cpus)
    try:
        recs = [(u, t, tf) for u, (t, tf) in zip(uris, truths)]
        grid = b.run_sweep(space, base=base, recordings=recs, detectors={u: detectors or default_detectors(u) for u in uris},
                           frames=frames, samples=samples, out=out)
        df = grid.get_dataframe()
        try:
            best = grid.get_best_result(metric="f1", mode="max")
        except RuntimeError:  # no trial reported an F1
            best = None
        errors = [str(e).strip().splitlines()[-1] for e in grid.errors]
    finally:
        if started:
            b._ray().shutdown()
    out.mkdir(parents=True, exist_ok=True)
    cols = [c for c in df.columns if c.startswith("config/")] + [c for c in ("f1", "precision", "recall",
                                                                            "position_error_m", "error") if c in df]
    df[cols].to_csv(out / "trials.csv", index=False)
    if best is None or not best.metrics or best.metrics.get("f1") is None:
        raise SemmapError(f"no trial finished; first error: {errors[0] if errors else 'none reported'}")
    b.apply_params(base, best.config).save(out / "best.toml")
    t = Table(title=f"semmap sweep: {len(df)} trials, best mean F1 {best.metrics['f1']:.3f}")
    t.add_column("parameter")
    t.add_column("best value", justify="right")
    for k, v in best.config.items():
        t.add_row(k, _fmt(v))
    for m in ("precision", "recall", "position_error_m"):
        t.add_row(f"({m})", _fmt(best.metrics.get(m)))
    console.print(t)
    console.print(f"trials: {out / 'trials.csv'}; best config: {out / 'best.toml'} "
                  f"(semmap run … --config {out / 'best.toml'})", highlight=False)
