"""The app's figures: frames/s of ``semmap run`` on 7-Scenes with YOLOX-Nano + motion + the full
map, with and without the .rrd sink; peak memory of a long simulated run with and without it.

fps is measured in this process through the same code path as the command (``execute``), over
the whole run (wall clock from the first frame to the last result logged). On a shared machine
the fps follow the other processes' load (the notes give the load average during the runs);
the CPU ms per frame of the runner's threads (``RunStats.thread_cpu``) do much less, so the
logging thread's CPU per frame is reported too: on 2 cores every ms of it is taken from the
detectors and the map. Memory is measured in
a fresh subprocess per variant (peak RSS is per process), sampling RSS during the run so that
growth, not just the peak, is visible.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

from . import Figure

AREA = "app"
_SHARED = Path(os.environ.get("SEMMAP_SHARED", Path(__file__).resolve().parents[2].parent / "shared"))

# Run in a subprocess: one long simulated run, RSS sampled every 0.25 s.
_MEMORY_DRIVER = r"""
import json, sys, threading, time
from semmap_app.commands.run import RunOptions, execute

uri, save = sys.argv[1], (sys.argv[2] or None)
samples = []
done = threading.Event()

def rss_kb(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1])
    return 0

def sample(runner_box):
    while not done.wait(0.25):
        r = runner_box[0]
        samples.append((r.stats.frames if r else 0, rss_kb("VmRSS:")))

box = [None]
t = threading.Thread(target=sample, args=(box,), daemon=True)
t.start()
out = execute(RunOptions(uri, save=save, quiet=True), on_start=lambda r: box.__setitem__(0, r))
done.set()
print(json.dumps({"frames": out.stats.frames, "seconds": out.stats.elapsed, "peak_kb": rss_kb("VmHWM:"),
                  "samples": samples}))
"""


def _model() -> Path | None:
    p = _SHARED / "models" / "yolox-nano" / "yolox_nano.onnx"
    if p.is_file():
        return p
    try:
        from semmap_core.models import resolve

        return resolve("yolox-nano")
    except Exception:
        return None


def _fps_figures(quick: bool) -> list[Figure]:
    from semmap_app.commands.run import RunOptions, execute

    kitchen = _SHARED / "data" / "7scenes-redkitchen"
    model = _model()
    if not kitchen.is_dir() or model is None:
        return [Figure(AREA, "run 7-Scenes fps", float("nan"), "frames/s", "skipped: 7-Scenes or YOLOX model not found")]
    n = 10 if quick else 120
    rounds = 1 if quick else 2  # variants alternate, best of the rounds: machine-load swings hit all alike
    variants = (("no sink", False, True), ("--save", True, True), ("no sink, detection not overlapped", False, False))
    best: dict[str, tuple[float, object]] = {}
    rrd_kb = float("nan")
    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(rounds):
            for label, save, overlap in variants:
                rrd = Path(tmp) / "bench.rrd"
                out = execute(RunOptions(str(kitchen), model=model, frames=f"0:{n}", quiet=True,
                                         save=rrd if save else None),
                              runner_options={"overlap_detection": overlap})
                if save:
                    rrd_kb = rrd.stat().st_size / 1e3 / max(1, out.stats.frames)
                if label not in best or out.stats.fps > best[label][0]:
                    best[label] = (out.stats.fps, out)
    load = f"load average {load0:.1f} -> {os.getloadavg()[0]:.1f} (1 min)"
    figs, fps = [], {}
    for label, (value, out) in best.items():
        fps[label] = value
        med = out.summary["stage_ms"]
        cpu = ", ".join(f"{k} {v:.0f}" for k, v in sorted(out.stats.cpu_ms_per_frame().items()) if v >= 0.5)
        note = (f"{out.stats.frames} frames, yolox+motion+map, best of {rounds}, {load}; per frame median ms: "
                f"detect {med['detect']['median']:.0f}, segmentation {med['segmentation']['median']:.0f}, "
                f"map {med['map']['median']:.0f}, total {med['total']['median']:.0f}; CPU ms/frame by thread: {cpu}")
        figs.append(Figure(AREA, f"run 7-Scenes fps ({label})", value, "frames/s", note))
    saved = best["--save"][1].stats.cpu_ms_per_frame()
    figs.append(Figure(AREA, "run 7-Scenes logging CPU (--save)", saved.get("sinks", float("nan")), "ms/frame",
                       f"the sink thread (Rerun logger: JPEG, depth, boxes, points, series); Rerun's own "
                       f"encoder/writer threads not included; .rrd {rrd_kb:.0f} KB/frame"))
    figs.append(Figure(AREA, "run 7-Scenes fps ratio --save / no sink", fps["--save"] / fps["no sink"], "x",
                       "same frames"))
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
            p = subprocess.run([sys.executable, "-c", _MEMORY_DRIVER, uri, save], capture_output=True, text=True,
                               env=env, timeout=7200)
            if p.returncode != 0:
                figs.append(Figure(AREA, f"peak RSS {n} sim frames ({label})", float("nan"), "MB", p.stderr[-300:]))
                continue
            r = json.loads(p.stdout.strip().splitlines()[-1])
            s = [x for x in r["samples"] if x[0] > 0]
            # Growth from 20 % to the end of the run, per 1,000 frames (bounded memory: near 0).
            early = next((x for x in s if x[0] >= 0.2 * r["frames"]), s[0] if s else (0, 0))
            late = s[-1] if s else (0, 0)
            growth = (late[1] - early[1]) / 1024 / max(1, (late[0] - early[0])) * 1000
            size = f", .rrd {Path(save).stat().st_size / 1e6:.0f} MB" if save and Path(save).exists() else ""
            figs.append(Figure(AREA, f"peak RSS {n} sim frames ({label})", r["peak_kb"] / 1024, "MB",
                               f"{r['frames']} frames in {r['seconds']:.0f} s{size}"))
            figs.append(Figure(AREA, f"RSS growth ({label})", growth, "MB/1000 frames",
                               f"RSS {early[1] / 1024:.0f} MB at frame {early[0]}, {late[1] / 1024:.0f} MB at frame {late[0]}"))
    return figs


def run(quick: bool) -> list[Figure]:
    return _fps_figures(quick) + _memory_figures(quick)
