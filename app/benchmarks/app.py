"""The app's figures: the .rrd's bytes per frame on the simulator, 7-Scenes and a RealSense bag
(default image stride and every frame); frames/s of ``semmap run`` on 7-Scenes with YOLOX-Nano +
motion + the full map, with and without the .rrd sink; the same at 640x480 and 1280x720, with and
without ``--save`` and the layers, side by side (``_hd_figures``); peak memory of a long simulated run with
and without it.

fps is measured in this process through the same code path as the command (``execute``), over
the whole run (wall clock from the first frame to the last result logged). On a shared machine
the fps follow the other processes' load (the notes give the load average during the runs);
the CPU ms per frame of the runner's threads (``RunStats.thread_cpu``) do much less, so the
logging thread's CPU per frame is reported too: on 2 cores every ms of it is taken from the
detectors and the map. ``--save`` (the default: the logger in a child process, see
``semmap_app.logger_process``) is compared with ``--save`` logging in-process, on the same frames,
with the semmap process's and the logger process's CPU per frame. Memory is measured in
a fresh subprocess per variant (peak RSS is per process), sampling RSS during the run so that
growth, not just the peak, is visible.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

from . import Figure, _rss_run

AREA = "app"
_SHARED = Path(os.environ.get("SEMMAP_SHARED", Path(__file__).resolve().parents[2].parent / "shared"))

def _model() -> Path | None:
    p = _SHARED / "models" / "yolox-nano" / "yolox_nano.onnx"
    if p.is_file():
        return p
    try:
        from semmap_core.models import resolve

        return resolve("yolox-nano")
    except Exception:
        return None


def _logger_process_ms(out) -> float | None:
    """CPU ms per frame of a run's logger process (all its threads), None when it logged in-process."""
    cpu_s = getattr(out.viewer, "child_cpu_s", None)
    return None if cpu_s is None else cpu_s * 1e3 / max(1, out.viewer.child_frames)


def _fps_figures(quick: bool) -> list[Figure]:
    import time

    from semmap_app.session import RunOptions, execute

    kitchen = _SHARED / "data" / "7scenes-redkitchen"
    model = _model()
    if not kitchen.is_dir() or model is None:
        return [Figure(AREA, "run 7-Scenes fps", float("nan"), "frames/s", "skipped: 7-Scenes or YOLOX model not found")]
    # The whole recording (400 frames): a short run weighs the logger process's start (~1.5 s,
    # overlapped with the model's loading but not always hidden by it) far more than a user's run.
    n = 10 if quick else sum(1 for _ in (kitchen / "frames").glob("*.color.*")) or 400
    rounds = 1 if quick else 2  # variants alternate, best of the rounds: machine-load swings hit all alike
    # (label, --save, overlapped detection, logger in a child process)
    variants = (("no sink", False, True, None), ("--save", True, True, True),
                ("--save, logger in-process", True, True, False),
                ("no sink, detection not overlapped", False, False, None))
    best: dict[str, tuple[float, object, float]] = {}
    rrd_kb = float("nan")
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(rounds):
            for label, save, overlap, child in variants:
                rrd = Path(tmp) / "bench.rrd"
                cpu0 = [0.0]
                # This process's CPU from the runner's start to the file closed (model loading
                # left out; the in-process logger's flush and footer included).
                out = execute(RunOptions(str(kitchen), model=model, frames=f"0:{n}", quiet=True,
                                         save=rrd if save else None, logger_process=child),
                              runner_options={"overlap_detection": overlap},
                              on_start=lambda r: cpu0.__setitem__(0, time.process_time()))
                parent_ms = (time.process_time() - cpu0[0]) * 1e3 / max(1, out.stats.frames)
                if save:
                    rrd_kb = rrd.stat().st_size / 1e3 / max(1, out.stats.frames)
                if label not in best or out.stats.fps > best[label][0]:
                    best[label] = (out.stats.fps, out, parent_ms)
    load = f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f} (1 min)"
    figs, fps = [], {}
    for label, (value, out, parent_ms) in best.items():
        fps[label] = value
        med = out.summary["stage_ms"]
        cpu = ", ".join(f"{k} {v:.1f}" for k, v in sorted(out.stats.cpu_ms_per_frame().items()) if v >= 0.05)
        child = _logger_process_ms(out)
        child_note = f"; logger process CPU {child:.1f} ms/frame" if child is not None else ""
        note = (f"{out.stats.frames} frames, yolox+motion+map, best of {rounds}, {load}; per frame median ms: "
                f"detect {med['detect']['median']:.0f}, segmentation {med['segmentation']['median']:.0f}, "
                f"map {med['map']['median']:.0f}, total {med['total']['median']:.0f}; CPU ms/frame by thread: {cpu}; "
                f"semmap process CPU {parent_ms:.0f} ms/frame{child_note}")
        figs.append(Figure(AREA, f"run 7-Scenes fps ({label})", value, "frames/s", note))
    for label in ("--save", "--save, logger in-process"):
        out = best[label][1]
        sink = out.stats.cpu_ms_per_frame().get("sinks", float("nan"))
        child = _logger_process_ms(out)
        where = (f"in the semmap process; the logger process used {child:.1f} "
                 f"ms/frame (all its threads, Rerun's writer included) off this process's GIL"
                 if child is not None else "the Rerun logger itself (JPEG, depth, boxes, points, series); Rerun's "
                 "own encoder/writer threads not included")
        figs.append(Figure(AREA, f"run 7-Scenes sink thread CPU ({label})", sink, "ms/frame",
                           f"{where}; .rrd {rrd_kb:.0f} KB/frame"))
    figs.append(Figure(AREA, "run 7-Scenes fps ratio --save / no sink", fps["--save"] / fps["no sink"], "x",
                       "same frames; --save logs in a child process"))
    figs.append(Figure(AREA, "run 7-Scenes fps ratio --save child process / in-process logger",
                       fps["--save"] / fps["--save, logger in-process"], "x", "same frames"))
    figs.append(Figure(AREA, "run 7-Scenes fps ratio overlapped / sequential detection",
                       fps["no sink"] / fps["no sink, detection not overlapped"], "x", "same frames, no sink"))
    return figs


def _memory_figures(quick: bool) -> list[Figure]:
    n = 300 if quick else 10_000
    # 80x60 images keep a 10,000-frame run to minutes on 2 cores; what is measured is whether
    # memory grows with the number of frames, which does not depend on the image size.
    uri = f"sim://office?frames={n}&size=80x60"
    figs = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, save in (("no sink", ""), (".rrd sink", str(Path(tmp) / "long.rrd"))):
            env = dict(os.environ, SEMMAP_NO_VIEWER="1")
            try:
                r = _rss_run.measure(uri, save, 0.25, env=env, timeout=7200)
            except RuntimeError as exc:
                figs.append(Figure(AREA, f"peak RSS {n} sim frames ({label})", float("nan"), "MB", str(exc)[-300:]))
                continue
            mb = 1 / 2**20
            # RSS of semmap + its logger process (if any), per sample.
            s = [(x[0], (x[1] + x[2]) * mb) for x in r["samples"] if x[0] > 0]
            child_peak = max((x[2] * mb for x in r["samples"]), default=0)
            # Growth from 20 % to the end of the run, per 1,000 frames (bounded memory: near 0).
            early = next((x for x in s if x[0] >= 0.2 * r["frames"]), s[0] if s else (0, 0))
            late = s[-1] if s else (0, 0)
            growth = (late[1] - early[1]) / max(1, (late[0] - early[0])) * 1000
            size = f", .rrd {Path(save).stat().st_size / 1e6:.0f} MB" if save and Path(save).exists() else ""
            split = (f"; semmap {r['peak_kb'] / 1024:.0f} MB + logger process {child_peak:.0f} MB "
                     f"(sampled every 0.25 s)" if child_peak else "")
            figs.append(Figure(AREA, f"peak RSS {n} sim frames ({label})", r["peak_kb"] / 1024 + child_peak, "MB",
                               f"{r['frames']} frames in {r['seconds']:.0f} s{size}{split}"))
            figs.append(Figure(AREA, f"RSS growth ({label})", growth, "MB/1000 frames",
                               f"RSS {early[1]:.0f} MB at frame {early[0]}, {late[1]:.0f} MB at frame {late[0]}"
                               + (" (with the logger process)" if child_peak else "")))
    return figs


def _size_figures(quick: bool) -> list[Figure]:
    """Bytes per frame of the .rrd of ``semmap run --save`` on each kind of source, with the
    default image stride and with colour and depth every frame, and what the logging cost
    (logger process CPU per frame: the depth PNG encoding is there). The robot logs are not
    measured here."""
    from semmap_app.session import DEMO_RECORDING, IMAGE_EVERY, RunOptions, execute

    model = _model()
    real_detectors = "yolox,motion" if model is not None else "motion"
    kitchen = _SHARED / "data" / "7scenes-redkitchen"
    bag = _SHARED / "data" / "realsense" / "redkitchen-30f-pose.bag"
    # (label, recording, frames, detectors, note): the simulator's depth carries per-pixel sensor
    # noise (PNG ~370 KB), 7-Scenes' own JPEG and PNG files are logged as they are, the RealSense
    # bag's depth is reprojected to the colour camera and PNG-encoded here.
    sources = (("sim", DEMO_RECORDING, 30 if quick else 300, None, "sim,sim-motion, 640x480"),
               ("7-Scenes", str(kitchen), 6 if quick else 100, real_detectors, f"{real_detectors}, 640x480"),
               ("RealSense", str(bag), 10 if quick else 30, real_detectors, f"{real_detectors}, .bag"))
    figs = []
    with tempfile.TemporaryDirectory() as tmp:
        for label, uri, n, detectors, note in sources:
            if not Path(uri).exists() and not uri.startswith("sim://"):
                figs.append(Figure(AREA, f"rrd size ({label})", float("nan"), "KB/frame", f"skipped: {uri} not found"))
                continue
            for every in (IMAGE_EVERY, 1):
                rrd = Path(tmp) / f"{label}-{every}.rrd"
                out = execute(RunOptions(uri, detectors=detectors, model=model if detectors else None,
                                         frames=f"0:{n}", save=rrd, quiet=True, image_every=every))
                frames = max(1, out.stats.frames)
                size = rrd.stat().st_size
                child = _logger_process_ms(out)
                figs.append(Figure(
                    AREA, f"rrd size ({label}, --image-every {every})", size / 1e3 / frames, "KB/frame",
                    f"{out.stats.frames} frames, {note}: {size / 1e6:.1f} MB; {out.stats.fps:.1f} frames/s"
                    + (f", logger process CPU {child:.1f} ms/frame" if child is not None else "")
                    + (f"; the 900-frame demo at this rate: {size / frames * 900 / 1e6:.0f} MB (bar 150 MB)"
                       if label == "sim" else "")))
    return figs


# (label, frames upscaled to, --save, obstacle and grid layers on)
HD_VARIANTS = tuple((f"{size}{', --save' if save else ''}{', layers' if layers else ''}", up, save, layers)
                    for size, up in (("640x480", None), ("1280x720", "1280x720"))
                    for save in (False, True) for layers in (False, True))


def _hd_figures(quick: bool, recording: Path | None = None) -> list[Figure]:
    """frames/s of ``semmap run`` (YOLOX-Nano + motion, the full map) on the kitchen at 640x480
    and at 1280x720 (its frames upscaled 2x and centre-cropped, ``semmap_app.hd``: no file bytes,
    so the logger encodes colour and depth as for a camera), with and without ``--save`` and the
    obstacle + grid layers, the variants alternating, best of the rounds."""
    import time

    from semmap_core.config import PipelineConfig

    from semmap_app.session import RunOptions, execute

    kitchen = recording or _SHARED / "data" / "7scenes-redkitchen"
    model = _model()
    if not kitchen.exists() or model is None:
        return [Figure(AREA, "HD fps", float("nan"), "frames/s", "skipped: 7-Scenes or YOLOX model not found")]
    n = 10 if quick else 400
    rounds = 1 if quick else 2
    variants = (HD_VARIANTS[0], HD_VARIANTS[-1]) if quick else HD_VARIANTS  # quick: the two ends
    best: dict[str, tuple[float, object, float]] = {}
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        layered = Path(tmp) / "layers.toml"
        PipelineConfig().with_value("layers.obstacles.enabled", True).with_value(
            "layers.grid.enabled", True).save(layered)
        for _ in range(rounds):
            for label, up, save, layers in variants:
                cpu0 = [0.0]
                out = execute(RunOptions(str(kitchen), model=model, frames=f"0:{n}", quiet=True, upscale=up,
                                         save=Path(tmp) / "hd.rrd" if save else None,
                                         config=layered if layers else None),
                              on_start=lambda r: cpu0.__setitem__(0, time.process_time()))
                parent_ms = (time.process_time() - cpu0[0]) * 1e3 / max(1, out.stats.frames)
                if label not in best or out.stats.fps > best[label][0]:
                    best[label] = (out.stats.fps, out, parent_ms)
    load = f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f} (1 min)"
    figs = []
    for label, (value, out, parent_ms) in best.items():
        med = out.summary["stage_ms"]
        stages = ", ".join(f"{k} {med[k]['median']:.1f}" for k in ("detect", "detect.yolox", "detect.motion", "segmentation", "map", "layers", "total")
                           if k in med)
        child = _logger_process_ms(out)
        figs.append(Figure(AREA, f"HD fps ({label})", value, "frames/s",
                           f"{out.stats.frames} frames, yolox+motion+map, best of {rounds}, {load}; median ms: "
                           f"{stages}; semmap process CPU {parent_ms:.0f} ms/frame"
                           + (f"; logger process CPU {child:.1f} ms/frame" if child is not None else "")))
    for label in (lab for lab, up, *_ in variants if up):
        base = label.replace("1280x720", "640x480")
        if base in best and label in best:
            figs.append(Figure(AREA, f"HD fps ratio ({label} / {base})", best[label][0] / best[base][0], "x",
                               "same frames, 4x the pixels"))
    return figs


def run(quick: bool) -> list[Figure]:
    return _size_figures(quick) + _fps_figures(quick) + _hd_figures(quick) + _memory_figures(quick)


if __name__ == "__main__":  # python -m semmap_app.benchmarks.app hd [--quick]: the HD figures alone
    import sys

    if sys.argv[1:2] != ["hd"]:
        sys.exit("usage: python -m semmap_app.benchmarks.app hd [--quick]  (everything else: semmap bench app)")
    for f in _hd_figures("--quick" in sys.argv):
        print(f"{f.name}: {f.value:.2f} {f.unit} | {f.note}")
