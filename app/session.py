"""One run of the pipeline on a recording with its sinks (``execute``): what ``semmap run`` and
``semmap demo``, the tuning panel and the benchmarks share; the typer commands are in
``commands/run.py``."""
from __future__ import annotations

import logging
import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from semmap_core.config import PipelineConfig
from semmap_core.errors import SemmapError

log = logging.getLogger("semmap.run")
DEMO_RECORDING = "sim://office"
FOOTER_MAX_FRAMES = 30_000  # about 17 min at 30 Hz: ~300 MB of .rrd-footer bookkeeping at most
# Colour and depth every N frames by default: they are most of an .rrd's size (the simulator's noisy
# depth does not compress), and at 30 Hz the images still update 7.5 times a second
# (`semmap bench app` measures the size per frame).
IMAGE_EVERY = 4


def default_detectors(uri: str) -> str:
    """Simulated recordings come with simulated detectors; everything else gets the paper's pair."""
    return "sim,sim-motion" if str(uri).startswith("sim://") else "yolox,motion"


@dataclass
class RunOptions:
    recording: str
    detectors: str | None = None
    model: Path | None = None
    config: Path | None = None
    frames: str | None = None
    save: Path | None = None
    serve: bool = False
    spawn: bool = False
    connect: str | None = None
    export_map: Path | None = None
    export_mesh: Path | None = None
    export_grid: Path | None = None
    load_map: Path | None = None  # a saved map this run continues (Pipeline.load_map)
    map_age: float | None = None  # s from the loaded map's last frame to this run's first (None: the rule)
    map_from_world: str | None = None  # the loaded map's frame -> this world: a file or 16 numbers
    realtime: bool = False
    images: bool = True
    web_port: int = 0
    grpc_port: int = 0
    quiet: bool = False
    wait: bool = True  # with --serve: keep serving after the run until Ctrl-C
    # File-only runs (--save, no live viewer) log in a child process (semmap_app.logger_process);
    # None: the SEMMAP_LOGGER_PROCESS switch decides (default on), False: in-process.
    logger_process: bool | None = None
    image_every: int = IMAGE_EVERY  # colour and depth logged every N frames (1: every frame)
    source_options: dict = field(default_factory=dict)  # reader options passed to open_source (robot-log topics)
    inspect: int | None = None  # map object id pinned in the viewer (its series tab and text log)
    upscale: str | None = None  # "WxH": every frame upscaled 2x and centre-cropped to it (semmap_app.hd; benchmarks)


@dataclass
class RunOutcome:
    stats: Any
    runner: Any
    viewer: Any
    summary: dict


def load_config(opts: RunOptions) -> PipelineConfig:
    cfg = PipelineConfig.load(opts.config) if opts.config else PipelineConfig()
    if opts.model is not None:
        if not Path(opts.model).is_file():
            raise SemmapError(f"--model {opts.model}: no such file")
        cfg = cfg.with_value("detectors.yolox.model", str(opts.model))
    # Exporting a layer needs that layer built.
    if opts.export_mesh is not None:
        cfg = cfg.with_value("layers.obstacles.enabled", True)
    if opts.export_grid is not None:
        cfg = cfg.with_value("layers.grid.enabled", True)
    return cfg


def check_output(path: Path, option: str, *, folder_must_exist: bool = False) -> None:
    """Refuse, before the first frame, an output file that cannot be written (a folder, under a
    file, a read-only or, with ``folder_must_exist``, a missing folder): found at the end, the
    whole run's work would be lost."""
    import tempfile

    p = Path(path).expanduser()
    if p.is_dir():
        raise SemmapError(f"{option} {p}: is a directory (give a file name)")
    folder = p.parent
    if folder_must_exist and not folder.exists():
        raise SemmapError(f"{option} {p}: the folder {folder} does not exist")
    while not folder.exists():  # the writer creates missing folders: check the first that exists
        folder = folder.parent
    if not folder.is_dir():
        raise SemmapError(f"{option} {p}: {folder} is not a folder")
    if p.exists() and not os.access(p, os.W_OK):
        raise SemmapError(f"{option} {p}: the file is not writable")
    try:
        tempfile.TemporaryFile(dir=folder).close()
    except OSError as exc:
        raise SemmapError(f"{option} {p}: cannot write into {folder}: {exc.strerror or exc}") from None


def check_outputs(opts: "RunOptions") -> None:
    if opts.save:
        check_output(opts.save, "--save", folder_must_exist=True)
    for option, path in (("--export-map", opts.export_map), ("--export-mesh", opts.export_mesh),
                         ("--export-grid", opts.export_grid)):
        if path is not None:
            check_output(path, option)
    if opts.export_mesh is not None and Path(opts.export_mesh).suffix.lower() != ".ply":
        raise SemmapError(f"--export-mesh {opts.export_mesh}: the obstacle mesh is written as .ply")


def check_frames(source: Any, rng: Any, opts: "RunOptions") -> None:
    """``--frames`` that selects none of the recording's frame numbers is an error, not a run of
    0 frames that writes an empty map."""
    span = getattr(source, "inner", source).frame_span()  # an OdometrySource wraps the reader
    if span and (rng.start > span[1] or (rng.end is not None and rng.end <= span[0])):
        raise SemmapError(f"{opts.recording}: --frames {opts.frames} selects none of its frames, which are "
                          f"numbered {span[0]} to {span[1]}")


def check_load_map(opts: "RunOptions") -> Any:
    """``--load-map`` read and validated (and ``--map-from-world`` parsed) before the run; returns
    the transform (None: the two recordings share one world frame)."""
    from semmap_core.map_io import read_map, read_transform

    if opts.load_map is None:
        if opts.map_age is not None or opts.map_from_world is not None:
            raise SemmapError("--map-age and --map-from-world need --load-map")
        return None
    read_map(opts.load_map)
    return read_transform(opts.map_from_world) if opts.map_from_world is not None else None


def export_map_safely(pipeline: Any, opts: "RunOptions", extra: dict, frames: int, console: Console) -> str | None:
    """Write the map to ``--export-map``; if that fails now (checked before the run), beside it
    or in the cache, and return the message saying where. With no frame mapped, an existing file
    is kept (never an empty map over a good one)."""
    from semmap_core.models import cache_dir

    path = Path(opts.export_map)
    if frames == 0 and path.exists():
        console.print(f"map not written: no frame was mapped, {path} keeps its earlier map", style="yellow",
                      highlight=False)
        return ""
    try:
        pipeline.export_map(path, extra=extra)
        return None
    except OSError as exc:
        first = f"--export-map {path}: cannot write the map: {exc.strerror or exc}"
    stamp = time.strftime("%Y%m%d-%H%M%S")
    for folder in (path.parent, cache_dir() / "maps"):
        target = folder / f"{path.stem}-{stamp}-{os.getpid()}.json"
        try:
            pipeline.export_map(target, extra=extra)
        except OSError:
            continue
        console.print(f"{first}; written to {target} instead", style="yellow", highlight=False)
        return f"{first}; the map was written to {target} instead"
    return f"{first}; nor beside it or in {cache_dir() / 'maps'}: the map is lost"


class _Interrupts:
    """SIGINT / SIGTERM while execute() runs outside the runner's own handling: the first is
    noted, not raised, because a KeyboardInterrupt inside an import (open3d, onnxruntime) turns
    into an ImportError traceback and one during the map export or the .rrd footer loses them;
    execute() stops at its next step (``check``) and still prints the summary line. A second
    one (or any, with ``immediate``) interrupts at once."""

    def __init__(self) -> None:
        self.noted = False
        self.immediate = False
        self._old: dict = {}

    def install(self) -> "_Interrupts":
        import signal
        import threading

        from semmap_app.cli import take_pending_interrupt

        if threading.current_thread() is threading.main_thread():
            self._old = {sig: signal.signal(sig, self._on) for sig in (signal.SIGINT, signal.SIGTERM)}
        self.noted = take_pending_interrupt()  # a Ctrl-C while the command was still importing
        return self

    def _on(self, signum, frame) -> None:
        if self.noted or self.immediate:
            raise KeyboardInterrupt
        self.noted = True

    def check(self) -> None:
        if self.noted:
            raise KeyboardInterrupt

    def restore(self) -> None:
        import signal

        for sig, handler in self._old.items():
            signal.signal(sig, handler)
        self._old = {}


def execute(opts: RunOptions, *, console: Console | None = None, store: Any = None, playback: Any = None,
            hold_at_end: bool = False, on_start: Callable[[Any], None] | None = None,
            runner_options: dict | None = None) -> RunOutcome:
    """Run the pipeline on ``opts.recording`` with the chosen sinks. ``store`` / ``playback``
    (a ParamStore and PlaybackControl) let the tuning panel drive the run; ``on_start(runner)``
    is called once the runner exists (before the first frame)."""
    console = console or Console()
    interrupts = _Interrupts().install()  # first: a Ctrl-C while importing still gets its summary
    source = None
    pipeline = None
    viewer = None
    logger = None
    runner = None
    map_problem = ""  # None once the map is written where asked
    layer_problems: list[str] = []  # --export-mesh / --export-grid that failed at the end
    try:
        from semmap_core import kernels
        from semmap_core.detectors import build_detectors
        from semmap_core.pipeline import Pipeline
        from semmap_core.recording import open_source

        from semmap_app import logger_process
        from semmap_app.param_store import ParamStore
        from semmap_app.rerun_logger import SERIES_EVERY_FILE, SERIES_EVERY_LIVE, RerunLogger
        from semmap_app.upright import known_up
        from semmap_app.viewer import Viewer
        from semmap_app.runner import FrameRange, Runner

        rng = FrameRange.parse(opts.frames)
        cfg = store.config if store is not None else load_config(opts)
        store = store if store is not None else ParamStore(cfg)
        names = opts.detectors or default_detectors(opts.recording)
        check_outputs(opts)
        def open_recording():
            src = open_source(opts.recording, **opts.source_options)
            if opts.upscale:
                from semmap_app.hd import UpscaledSource, parse_size

                src = UpscaledSource(src, parse_size(opts.upscale))
            return src

        source = open_recording()
        check_frames(source, rng, opts)
        map_transform = check_load_map(opts)  # a bad map file fails here, before the models load
        interrupts.check()
        n_frames = len(source)
        # The .rrd footer costs memory per chunk until the file closes (see Viewer): left out
        # for live cameras and very long recordings, where memory must stay flat.
        footer = not (getattr(source, "is_live", False) or n_frames == 0 or n_frames > FOOTER_MAX_FRAMES)
        live = bool(opts.serve or opts.spawn or opts.connect)
        # A file-only run logs in a child process, off this process's GIL (see logger_process);
        # started before the models load so its imports overlap them. Live sinks and the tuning
        # panel's runs log in-process.
        if opts.save and not live and playback is None and logger_process.enabled(opts.logger_process):
            viewer = logger = logger_process.LoggerProcess(opts.save, images=opts.images, write_footer=footer,
                                                           image_every=opts.image_every, world_up=known_up(source),
                                                           inspect=opts.inspect)
        if not opts.quiet:
            with console.status("loading the compiled kernels (the first run after installing compiles them, ~1 min)"):
                kernels.warm_up()
        interrupts.check()
        pipeline = Pipeline(cfg, build_detectors(names, cfg))
        if opts.load_map is not None:
            for line in pipeline.load_map(opts.load_map, map_age=opts.map_age, world_from_map=map_transform):
                console.print(line, style="yellow", highlight=False)
        interrupts.check()
        if logger is not None:
            viewer.open()  # fails here, before the run, on a path it cannot write
        else:
            viewer = Viewer(save=str(opts.save) if opts.save else None, serve=opts.serve, spawn=opts.spawn,
                            connect=opts.connect, web_port=opts.web_port, grpc_port=opts.grpc_port,
                            write_footer=footer, inspect=opts.inspect)
        if opts.save and not footer and not opts.quiet:
            console.print(f"{opts.save}: written without a footer (live or > {FOOTER_MAX_FRAMES} frames) to keep "
                          f"memory flat; `rerun rrd optimize` adds one", style="dim", highlight=False)
        # Depth as PNG for every sink (the logger's default: in a file 35-40 % smaller than Rerun's
        # LZ4 of raw depth, in a live viewer's memory 6x smaller). Time series in small batches
        # to a live viewer (~1/6 s late), in 5 s batches to a file; under the tuning panel's
        # playback (pause, step one frame) every frame's series at once.
        every = 1 if playback is not None and live else SERIES_EVERY_LIVE if live else SERIES_EVERY_FILE
        if logger is None:
            logger = (RerunLogger(viewer.rec, images=opts.images, image_every=opts.image_every,
                                  series_every=every, world_up=known_up(source), inspect=opts.inspect)
                      if viewer.enabled else None)
        if viewer.url:
            console.print(f"[bold]web viewer:[/] {viewer.url}", highlight=False, soft_wrap=True)
        elif not viewer.enabled and not opts.quiet:
            console.print("no viewer sink: pass --save OUT.rrd, --serve, --spawn or --connect to see the stages",
                          style="dim")
        sinks = [logger.log] if logger else []

        def text(message: str, level: str, frame: int, t: float | None) -> None:
            if level in ("WARN", "ERROR"):
                log.warning(message)
            if logger:
                logger.text(message, level=level, frame=frame, time_s=t)

        runner = Runner(source, pipeline, reopen=open_recording, frames=rng, sinks=sinks,
                        text_sink=text, store=store, playback=playback, realtime=opts.realtime,
                        hold_at_end=hold_at_end, **(runner_options or {}))
        if on_start:
            on_start(runner)
        interrupts.check()
        n = len(source)
        total = None
        if n:
            end = n if rng.end is None else min(rng.end, n)
            total = max(0, end - rng.start)
        try:
            if opts.quiet:
                runner.run()
            else:
                with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                              TextColumn("{task.fields[fps]:5.1f} frames/s"), TextColumn("{task.fields[info]}"),
                              TimeElapsedColumn(), console=console, transient=False) as bar:
                    task = bar.add_task(Path(opts.recording).name or opts.recording, total=total, fps=0.0, info="")

                    def progress(r: Runner) -> None:
                        s = r.stats
                        info = f"{s.objects} objects ({s.dynamic} dynamic)"
                        if s.dropped:
                            info += f", {s.dropped} dropped"
                        if s.skipped:
                            info += f", {len(s.skipped)} skipped"
                        bar.update(task, completed=s.frames + len(s.skipped) + s.dropped, fps=s.recent_fps or s.fps, info=info)

                    runner.run(progress)
        finally:
            # Also after Ctrl-C or a failure: the map of the frames processed so far is written.
            if opts.export_map is not None and pipeline is not None:
                map_problem = export_map_safely(pipeline, opts, {
                    "recording": str(opts.recording), "detectors": names,
                    "skipped_frames": [vars(s) for s in runner.stats.skipped],
                    "dropped_frames": runner.stats.dropped, "interrupted": runner.stats.interrupted},
                    runner.stats.frames, console)
            layers = getattr(pipeline, "layers", None)
            for option, path, export in (("--export-mesh", opts.export_mesh, "export_mesh"),
                                         ("--export-grid", opts.export_grid, "export_grid")):
                if path is not None and layers is not None:
                    try:
                        getattr(layers, export)(path)
                    except (OSError, SemmapError) as exc:  # checked before the run: the disk changed since
                        layer_problems.append(f"{option} {path}: cannot write: "
                                              f"{getattr(exc, 'strerror', None) or exc}")
        runner.stats.interrupted |= interrupts.noted
        summary = make_summary(runner)
        if opts.load_map is not None and pipeline.loaded_gap is not None and not opts.quiet:
            console.print(f"continued the map of {opts.load_map}: its last frame {pipeline.loaded_gap:.2f} s before this "
                          f"run's first", highlight=False)
        if not opts.quiet:
            print_summary(console, summary, opts if map_problem is None else replace(opts, export_map=None))
        if map_problem or layer_problems:
            raise SemmapError("; ".join(p for p in (map_problem, *layer_problems) if p))
        if viewer.url and opts.wait and not runner.stats.interrupted:
            console.print(f"serving the web viewer at {viewer.url} — Ctrl-C to stop", highlight=False)
            interrupts.immediate = True  # Ctrl-C ends the wait
            _wait_for_interrupt()
        return RunOutcome(runner.stats, runner, viewer, summary)
    except KeyboardInterrupt:
        # Before the run (loading) or a second Ctrl-C: still the summary line of what was done.
        from semmap_app.runner import RunStats

        stats = runner.stats if runner is not None else RunStats()
        stats.interrupted = True
        stats.finished = stats.finished or time.perf_counter()
        summary = make_summary(runner, stats)
        if not opts.quiet:
            print_summary(console, summary, opts if map_problem is None else replace(opts, export_map=None))
        return RunOutcome(stats, runner, viewer, summary)
    finally:
        interrupts.immediate = False  # the footer and the closing are not cut short by a first Ctrl-C
        interrupts.noted = False
        try:
            if viewer is not None:
                try:
                    if logger is not None:
                        logger.flush()  # the buffered time series
                finally:
                    viewer.close()  # writes the .rrd footer: the file is valid after Ctrl-C too
        finally:
            try:
                if pipeline is not None:
                    pipeline.close()
                if source is not None:
                    source.close()
            finally:
                interrupts.restore()


def _wait_for_interrupt() -> None:
    """Until Ctrl-C or SIGTERM (both end in the caller's cleanup, which stops the web viewer)."""
    import signal

    def on_term(signum, frame):
        raise KeyboardInterrupt

    old = signal.signal(signal.SIGTERM, on_term)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)


def make_summary(runner: Any, stats: Any = None) -> dict:
    """The run's summary line and stage table; ``stats`` instead of the runner's (no runner yet)."""
    s = stats if stats is not None else runner.stats
    res = runner.last_result if runner is not None else None
    objs = res.objects if res is not None else []
    dyn = sum(1 for o in objs if o.dynamic)
    return {"frames": s.frames, "seconds": s.elapsed, "fps": s.fps, "objects": len(objs),
            "static": len(objs) - dyn, "dynamic": dyn, "deleted": s.deleted,
            "skipped": len(s.skipped), "dropped": s.dropped, "interrupted": s.interrupted,
            "stage_ms": s.stage_ms()}


def print_summary(console: Console, summary: dict, opts: RunOptions) -> None:
    head = (f"{summary['frames']} frames in {summary['seconds']:.1f} s ({summary['fps']:.1f} frames/s); "
            f"{summary['objects']} objects ({summary['static']} static, {summary['dynamic']} dynamic), "
            f"{summary['deleted']} deleted; {summary['skipped']} frames skipped, {summary['dropped']} dropped")
    if summary["interrupted"]:
        head = "interrupted: " + head
    console.print(head, highlight=False)
    table = Table(title="per-stage time (ms)")
    for col in ("stage", "mean", "median", "p95"):
        table.add_column(col, justify="left" if col == "stage" else "right")
    for stage, v in summary["stage_ms"].items():
        table.add_row(stage, f"{v['mean']:.1f}", f"{v['median']:.1f}", f"{v['p95']:.1f}")
    console.print(table)
    if opts.export_map:
        console.print(f"map written to {opts.export_map}", highlight=False)


def recording_size(path: Path, frames: int) -> str:
    """``12.3 MB, 45 KB per frame (270 frames)``: what a saved .rrd weighs."""
    size = Path(path).stat().st_size
    return f"{size / 1e6:.1f} MB, {size / 1e3 / max(1, frames):.0f} KB per frame ({frames} frames)"
