"""``semmap run RECORDING`` and ``semmap demo``: the whole pipeline on a recording, every stage
streamed to Rerun, with a progress bar, a summary, and the map exported at the end. The run
itself is ``semmap_app.session.execute``."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from semmap_app import source_options as source_options_
from semmap_app.cli import cli
from semmap_app.commands.map_options import map_age_option, map_from_world_option
from semmap_app.session import DEMO_RECORDING, IMAGE_EVERY, RunOptions, RunOutcome, execute, load_config, recording_size


def _print_recording(console: Console, opts: RunOptions, outcome: RunOutcome) -> None:
    """After ``execute`` has returned, i.e. once the file is closed and its footer written."""
    if opts.save and not opts.quiet and Path(opts.save).is_file():
        console.print(f"recording written to {opts.save}: {recording_size(opts.save, outcome.stats.frames)}",
                      highlight=False)


def _sink_default(opts: RunOptions, console: Console, *, demo: bool) -> None:
    """No sink chosen: the native viewer where there is a display; for the demo on a headless
    machine the web viewer; tests (SEMMAP_NO_VIEWER) never open one."""
    if opts.save or opts.serve or opts.spawn or opts.connect or os.environ.get("SEMMAP_NO_VIEWER"):
        return
    from semmap_app.viewer import has_display  # imports rerun: ~0.5 s, only when needed

    if has_display():
        opts.spawn = True
    elif demo:
        opts.serve = True
        console.print("no display: serving the web viewer instead (or pass --save OUT.rrd)", style="dim")


def _finish(outcome: RunOutcome) -> None:
    if outcome.stats.interrupted:
        raise typer.Exit(130)


_SINKS = "Viewer sinks"
_TUNING = "Live tuning"


@cli.command(rich_help_panel="Map")
def run(
    recording: str = typer.Argument(..., help="A .bag/.db3, a TUM / 7-Scenes / manifest folder, sim://..., or realsense:// (live)"),
    detectors: Optional[str] = typer.Option(None, "--detectors", "-d",
                                            help="Comma-separated detectors (default: sim,sim-motion for sim://, else yolox,motion)"),
    model: Optional[Path] = typer.Option(None, "--model", help="YOLOX ONNX model file (default: the model cache)"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="Pipeline config (.toml, .yaml, .json)"),
    frames: Optional[str] = typer.Option(None, "--frames", help="Frame indices START:END (END exclusive), e.g. 0:100"),
    load_map: Optional[Path] = typer.Option(None, "--load-map", help="Continue this saved map (an --export-map JSON): "
                                            "its objects, ids, evidence and persistence filters"),
    map_age: Optional[float] = map_age_option(),
    map_from_world: Optional[str] = map_from_world_option(),
    save: Optional[Path] = typer.Option(None, "--save", help="Write the Rerun recording to this .rrd", rich_help_panel=_SINKS),
    serve: bool = typer.Option(False, "--serve", help="Serve a web viewer on 127.0.0.1 (URL printed)", rich_help_panel=_SINKS),
    spawn: bool = typer.Option(False, "--spawn", help="Open the native Rerun viewer", rich_help_panel=_SINKS),
    connect: Optional[str] = typer.Option(None, "--connect", help="Stream to a running viewer: PORT, HOST:PORT or rerun+http://.../proxy",
                                          rich_help_panel=_SINKS),
    web_port: int = typer.Option(0, "--web-port", help="Port of the web viewer with --serve (0: a free one)", rich_help_panel=_SINKS),
    export_map: Optional[Path] = typer.Option(None, "--export-map", help="Write the final map (and deleted objects) as JSON"),
    export_mesh: Optional[Path] = typer.Option(None, "--export-mesh", help="Build the dense obstacle layer and write it as a PLY mesh"),
    export_grid: Optional[Path] = typer.Option(None, "--export-grid", help="Build the semantic grid map and write it as PNG + JSON legend"),
    realtime: bool = typer.Option(False, "--realtime", help="Play at recording speed; drop frames (keeping the newest) when behind"),
    images: bool = typer.Option(True, "--images/--no-images", help="Log colour and depth images to Rerun"),
    image_every: int = typer.Option(IMAGE_EVERY, "--image-every", min=1,
                                    help="Log colour and depth every N frames (boxes, segments and the map every frame)"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar and summary"),
    inspect: Optional[int] = typer.Option(None, "--inspect", min=0, metavar="ID",
                                          help="Pin map object ID in the viewer: a tab with its persistence, class "
                                               "probabilities, size, points and update/miss events, and its text log"),
    tune: bool = typer.Option(False, "--tune", help="Serve the viser tuning panel on 127.0.0.1 (URL printed); "
                              "the run then waits at the end for replays until Ctrl-C", rich_help_panel=_TUNING),
    port: int = typer.Option(8080, "--port", min=0, max=65535, help="Port of the tuning panel (0: a free one)",
                             rich_help_panel=_TUNING),
    tuned_config: Path = typer.Option(Path("semmap-tuned.toml"), "--tuned-config",
                                      help="Default file the panel saves parameters to", rich_help_panel=_TUNING),
    color_topic: Optional[str] = source_options_.color_topic_option(),
    depth_topic: Optional[str] = source_options_.depth_topic_option(),
    info_topic: Optional[str] = source_options_.info_topic_option(),
    pose_frame: Optional[str] = source_options_.pose_frame_option(),
) -> None:
    """Run detectors, fusion, tracking, segmentation and the object map on a recording, streaming every stage to Rerun."""
    console = Console()
    opts = RunOptions(recording, detectors, model, config, frames, save, serve, spawn, connect, export_map,
                      export_mesh, export_grid, realtime, images, web_port, quiet=quiet, image_every=image_every,
                      source_options=source_options_.source_options(color_topic, depth_topic, info_topic, pose_frame),
                      inspect=inspect)
    opts.load_map, opts.map_age, opts.map_from_world = load_map, map_age, map_from_world
    _sink_default(opts, console, demo=False)
    if not tune:
        outcome = execute(opts, console=console)
        _print_recording(console, opts, outcome)
        _finish(outcome)
        return
    from semmap_app.param_store import ParamStore
    from semmap_app.playback import PlaybackControl
    from semmap_app.tuning_panel import TuningPanel

    store, control = ParamStore(load_config(opts)), PlaybackControl(realtime=realtime)
    panel = TuningPanel(store, control, port=port, save_path=tuned_config)
    console.print(f"[bold]tuning panel:[/] {panel.url}", highlight=False)
    try:
        outcome = execute(opts, console=console, store=store, playback=control, hold_at_end=True,
                          on_start=panel.attach)
        _print_recording(console, opts, outcome)
        _finish(outcome)
    finally:
        panel.close()


@cli.command(rich_help_panel="Map")
def demo(
    save: Optional[Path] = typer.Option(None, "--save", help="Write the Rerun recording to this .rrd instead of opening a viewer"),
    frames: Optional[str] = typer.Option(None, "--frames", help="Frame indices START:END of the simulated recording"),
    serve: bool = typer.Option(False, "--serve", help="Serve a web viewer on 127.0.0.1 (URL printed)"),
    spawn: bool = typer.Option(False, "--spawn", help="Open the native Rerun viewer"),
    connect: Optional[str] = typer.Option(None, "--connect", help="Stream to a running viewer"),
    export_map: Optional[Path] = typer.Option(None, "--export-map", help="Write the final map as JSON"),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar and summary"),
    image_every: int = typer.Option(IMAGE_EVERY, "--image-every", min=1,
                                    help="Log colour and depth every N frames (boxes, segments and the map every frame)"),
) -> None:
    """The main job on the built-in simulated office (no download, no model): simulated detectors, full map, Rerun viewer."""
    console = Console()
    opts = RunOptions(DEMO_RECORDING, None, None, None, frames, save, serve, spawn, connect, export_map, quiet=quiet,
                      image_every=image_every)
    _sink_default(opts, console, demo=True)
    outcome = execute(opts, console=console)
    _print_recording(console, opts, outcome)
    _finish(outcome)
