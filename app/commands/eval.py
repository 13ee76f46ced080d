"""``semmap eval RECORDING``: run the mapper on a recording and score it against its truth: the
simulator's own (``sim://``) or a truth file (``--truth``, format in ``semmap_core.truth``); with
``--map``, score a saved map file instead of running the mapper."""
from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from semmap_app import source_options as so
from semmap_app.cli import cli
from semmap_app.commands.map_options import map_age_option, map_from_world_option
from semmap_core.config import PipelineConfig
from semmap_core.errors import SemmapError

TRUTH_KEYS = ("precision", "recall", "f1", "position_error_m", "matched", "required", "map_objects", "duplicates",
              "false_positives", "churn", "dynamic_left", "missed_ids", "false_positive_ids", "frames")
KEYS = ("precision", "recall", "f1", "position_error_m", "size_error_m", "ghosts", "ghosts_ever", "dynamic_ghosts_ever",
        "static_lost", "static_lost_out_of_view", "id_switches", "dynamic_coverage", "trajectory_error_m", "duplicates",
        "parts_merged", "matched", "map_objects", "true_objects", "frames")


def evaluate_recording(uri: str, config: PipelineConfig, detectors: str, max_frames: int | None = None,
                       export_map: Path | None = None, progress=None, source_options: dict | None = None,
                       load_map: Path | None = None, map_age: float | None = None, map_from_world=None,
                       on_frame=None) -> dict:
    """Mapper + evaluator over a ``sim://`` recording; returns the summary (+ per-frame scores).
    ``on_frame(result)``: called with every FrameResult (``--report``'s collector).
    ``load_map`` (+ ``map_age``, ``map_from_world``): start from a saved map (``Pipeline.load_map``;
    its notes in ``load_map_notes``)."""
    from semmap_core.detectors import build_detectors
    from semmap_core.evaluation import Evaluator
    from semmap_core.pipeline import Pipeline
    from semmap_core.recording import open_source

    src = open_source(uri, **(source_options or {}))
    pipe = None
    ev = Evaluator()
    render_ms, total_ms = [], []
    try:
        n = len(src) if max_frames is None else min(len(src), max_frames)
        pipe = Pipeline(config, build_detectors(detectors, config))
        notes = pipe.load_map(load_map, map_age, map_from_world) if load_map is not None else []
        it = iter(src)
        for i in range(n):
            t0 = time.perf_counter()
            frame = next(it)
            t1 = time.perf_counter()
            result = pipe.process(frame)
            ev.add(result)
            if on_frame is not None:
                on_frame(result)
            render_ms.append((t1 - t0) * 1e3)
            total_ms.append(result.timings_ms.get("total", 0.0))
            if progress is not None:
                progress(i + 1, n)
        if export_map is not None:
            pipe.export_map(export_map, {"recording": uri})
    finally:
        if pipe is not None:
            pipe.close()
        src.close()
    out = ev.summary()
    out["per_frame"] = ev.per_frame
    if load_map is not None:
        out["load_map_notes"] = notes
    out["render_ms_median"] = float(sorted(render_ms)[len(render_ms) // 2]) if render_ms else None
    out["pipeline_ms_median"] = float(sorted(total_ms)[len(total_ms) // 2]) if total_ms else None
    return out


def evaluate_with_truth(uri: str, config: PipelineConfig, detectors: str, truth, max_frames: int | None = None,
                        export_map: Path | None = None, progress=None, detections: list | None = None,
                        source_options: dict | None = None, load_map: Path | None = None,
                        map_age: float | None = None, map_from_world=None, on_frame=None) -> dict:
    """Mapper over any recording, its final map and deletions scored against a truth file
    (``semmap_core.truth.RecordingTruth``). ``detections`` (one per-detector dict per frame)
    replaces the detectors, so configuration variants can be compared on the same boxes."""
    from semmap_core.detectors import build_detectors
    from semmap_core.pipeline import Pipeline
    from semmap_core.recording import open_source
    from semmap_core.truth import score_against_truth

    src = open_source(uri, **(source_options or {}))
    pipe = None
    total_ms, skipped, done = [], 0, 0
    try:
        n = len(src) if max_frames is None else min(len(src), max_frames)
        if n == 0:
            raise SemmapError(f"{uri}: the recording has no frames to evaluate")
        pipe = Pipeline(config, None if detections is not None else build_detectors(detectors, config))
        notes = pipe.load_map(load_map, map_age, map_from_world) if load_map is not None else []
        it = iter(src)
        for i in range(n):
            try:
                frame = next(it)
            except StopIteration:
                break
            result = pipe.process(frame, None if detections is None else detections[i])
            if on_frame is not None:
                on_frame(result)
            skipped += len(result.skipped)
            done += 1
            total_ms.append(result.timings_ms.get("total", 0.0))
            if progress is not None:
                progress(i + 1, n)
        if export_map is not None:
            pipe.export_map(export_map, {"recording": uri})
        out = score_against_truth(pipe.map.objects(), pipe.deleted, truth)
    finally:
        if pipe is not None:
            pipe.close()
        src.close()
    out["frames"] = done
    out["map_skipped_frames"] = skipped
    if load_map is not None:
        out["load_map_notes"] = notes
    out["pipeline_ms_median"] = float(sorted(total_ms)[len(total_ms) // 2]) if total_ms else None
    return out


def score_saved_map_with_truth(map_path: Path, truth) -> dict:
    """Score a saved map file (its objects and its deleted list) against a truth file."""
    from semmap_core.map_io import objects_from_map, read_map
    from semmap_core.truth import score_against_truth

    doc = read_map(map_path)
    objects, deleted = objects_from_map(doc)
    out = score_against_truth(objects, deleted, truth)
    out["frames"] = int(doc.get("frames") or 0)
    return out


def score_saved_map(uri: str, map_path: Path) -> dict:
    """Score a map file against the truth of the recording it was made from."""
    from semmap_core.evaluation import score_map
    from semmap_core.map_io import read_map
    from semmap_core.sim import Simulator
    from semmap_core.sources.simulated import parse_sim_uri

    doc = read_map(map_path)
    kw = parse_sim_uri(uri)
    # The observation history only needs the instance image: render it small (the evaluation's
    # thresholds are fractions of the image, so they do not depend on the size).
    kw.update(width=160, height=120, noise=False)
    sim = Simulator(**kw)
    frames = int(doc.get("frames") or len(sim)) or len(sim)
    truths = [sim.render(i).truth for i in range(min(frames, len(sim)))]
    return score_map(doc, truths, observed_all=False)


def object_table(summary: dict) -> Table:
    """The evaluator's per-object report: what is wrong first, then matches by error."""
    order = {"false positive": 0, "wrong class": 1, "duplicate": 2, "matched": 3}
    rows = sorted(summary.get("objects", []), key=lambda o: (order[o["kind"]], -(o["error_m"] or 0.0)))
    table = Table(title="map objects at the last frame (error: to the true object it belongs to)")
    for col in ("kind", "id", "class", "updates", "true object", "error m"):
        table.add_column(col, justify="right" if col in ("id", "updates", "error m") else "left")
    for o in rows:
        truth = "-" if o["truth_id"] is None else f'{o["truth_class"]} #{o["truth_id"]}'
        err = "-" if o["error_m"] is None else f'{o["error_m"]:.3f}'
        table.add_row(o["kind"], str(o["id"]), o["class"], str(o["updates"]), truth, err)
    for o in summary.get("missed", []):
        table.add_row("missed", "-", "-", "-", f'{o["class"]} #{o["truth_id"]}', "-")
    for o in summary.get("churned", []):
        table.add_row("churned", str(o["id"]), o["class"], "-", f'{o["class"]} #{o["truth_id"]}', f'frame {o["frame"]}')
    return table


@cli.command("eval", rich_help_panel="Measure")
def eval_cmd(
    recording: str = typer.Argument("sim://office", help="A recording: sim://office?seed=3&frames=900 (scored "
                                                         "against the simulator's truth) or any recording with --truth"),
    truth_file: Optional[Path] = typer.Option(None, "--truth", help="Truth file of a real recording "
                                                                    "(format semmap-truth, see semmap_core/truth.py)"),
    model: Optional[Path] = typer.Option(None, "--model", help="YOLOX ONNX model file (default: the model cache)"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Write the metrics (and per-frame scores) here"),
    map_file: Optional[Path] = typer.Option(None, "--map", help="Score this saved map (JSON) instead of running the mapper"),
    config_file: Optional[Path] = typer.Option(None, "--config", help="Pipeline config (.toml/.yaml/.json)"),
    detectors: Optional[str] = typer.Option(None, "--detectors", help="Detectors the mapper runs (default: sim,sim-motion "
                                                                      "for sim://, else yolox,motion)"),
    frames: Optional[int] = typer.Option(None, "--frames", min=1, help="Evaluate only the first N frames"),
    export_map: Optional[Path] = typer.Option(None, "--export-map", help="Also save the final map (JSON)"),
    load_map: Optional[Path] = typer.Option(None, "--load-map", help="Start the mapper from this saved map (as "
                                                                   "semmap run --load-map)"),
    map_age: Optional[float] = map_age_option(),
    map_from_world: Optional[str] = map_from_world_option(),
    objects: bool = typer.Option(False, "--objects", help="Also list the map's objects at the end: false positives, "
                                                          "duplicates, wrong classes, position errors, missed objects"),
    report: Optional[Path] = typer.Option(None, "--report", metavar="DIR",
                                          help="Write DIR/index.html: summary, precision/recall/F1 over time, per-class "
                                               "table, top-down map vs truth, stage timings (self-contained)"),
    report_every: int = typer.Option(10, "--report-every", min=1, metavar="N",
                                     help="With --truth: score the map every N frames for --report's curves"),
    color_topic: Optional[str] = so.color_topic_option(),
    depth_topic: Optional[str] = so.depth_topic_option(),
    info_topic: Optional[str] = so.info_topic_option(),
    pose_frame: Optional[str] = so.pose_frame_option(),
) -> None:
    """Score the object map against the recording's truth (the simulator's, or --truth FILE) and print the metrics."""
    from semmap_app.session import default_detectors

    truth = None
    if truth_file is not None:
        from semmap_core.truth import load_truth

        truth = load_truth(truth_file)
    elif not recording.startswith("sim://"):
        raise SemmapError(f"{recording}: evaluation needs ground truth: a simulated recording (sim://...) "
                          "or a truth file (--truth FILE)")
    console = Console()
    src_opts = so.source_options(color_topic, depth_topic, info_topic, pose_frame)
    map_transform = None
    if load_map is None and (map_age is not None or map_from_world is not None):
        raise SemmapError("--map-age and --map-from-world need --load-map")
    if load_map is not None:
        from semmap_core.map_io import read_map, read_transform

        if map_file is not None:
            raise SemmapError("--load-map continues a map with the mapper; --map scores a saved map without it")
        read_map(load_map)  # a bad file fails before the run
        map_transform = read_transform(map_from_world) if map_from_world is not None else None
    loaded = {"load_map": load_map, "map_age": map_age, "map_from_world": map_transform}
    if report is not None and map_file is not None:
        raise SemmapError("--report plots the run frame by frame: it needs the mapper (not --map)")
    collector = None
    if report is not None:
        from semmap_app.report import ReportCollector

        if report.exists() and not report.is_dir():  # found before the run, not after it
            raise SemmapError(f"--report {report}: is a file (give a folder for index.html)")

        collector = ReportCollector(truth, every=report_every,
                                    known_up="+z" if recording.startswith("sim://") else None)
        loaded["on_frame"] = collector.on_frame
    if map_file is not None:
        summary = score_saved_map_with_truth(map_file, truth) if truth else score_saved_map(recording, map_file)
    else:
        cfg = PipelineConfig.load(config_file) if config_file else PipelineConfig()
        if model is not None:
            if not model.is_file():
                raise SemmapError(f"--model {model}: no such file")
            cfg = cfg.with_value("detectors.yolox.model", str(model))
        names = detectors or default_detectors(recording)
        with Progress(TextColumn("eval"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                      console=console, transient=True) as prog:
            task = prog.add_task("eval", total=None)
            step = lambda i, n: prog.update(task, completed=i, total=n)  # noqa: E731
            if truth is not None:
                summary = evaluate_with_truth(recording, cfg, names, truth, frames, export_map, step,
                                              source_options=src_opts, **loaded)
            else:
                summary = evaluate_recording(recording, cfg, names, frames, export_map, step, source_options=src_opts,
                                             **loaded)
        for line in summary.get("load_map_notes", []):
            console.print(line, style="yellow", highlight=False)
    title = f"semmap eval {recording}" + (f" --truth {truth_file}" if truth_file else "") + \
        (f" --map {map_file}" if map_file else "")
    table = Table(title=title)
    table.add_column("metric")
    table.add_column("value", justify="right")
    for k in (TRUTH_KEYS if truth is not None else KEYS):
        v = summary.get(k)
        if isinstance(v, list):
            v = ", ".join(str(x) for x in v) or "-"
        table.add_row(k, "n/a" if v is None else (f"{v:.3f}" if isinstance(v, float) else str(v)))
    console.print(table)
    if objects:
        console.print(object_table(summary))
    if collector is not None:
        from semmap_app.report import write_report

        page = write_report(report, summary, collector, title=title, keys=TRUTH_KEYS if truth is not None else KEYS)
        console.print(f"report written to {page}")
    if json_out is not None:
        from semmap_core.io_utils import atomic_write_text

        atomic_write_text(json_out, json.dumps({"recording": recording, **summary}, indent=1, default=float))
        console.print(f"metrics written to {json_out}")
