"""Soak: one long simulated ``semmap run --save`` (320x240, the default detectors and map) in a
fresh process, sampling the resident memory of the main process and of its logger process
(``semmap_app.logger_process``) while it runs; prints their growth per 1,000 frames after the
warm-up (a least-squares slope, so one-off steps do not dominate), the .rrd's bytes per frame,
and the frames dropped or skipped (a soak must drop and skip none).

``semmap bench soak --frames 10000`` is the full soak (issue 33's bar: growth at most 10 MiB per
1,000 frames for each process); ``--quick`` runs 150 frames at 80x60, to check that it runs.
"""
from __future__ import annotations

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from . import Figure

AREA = "soak"
DEFAULT_FRAMES = 10_000
QUICK_FRAMES = 150
SAMPLE_S = 0.5

# The run, in its own interpreter (RSS is per process, and this one has imported everything).
_DRIVER = r"""
import json, os, sys, threading, time
from semmap_app.commands.run import RunOptions, execute

uri, save, period = sys.argv[1], sys.argv[2], float(sys.argv[3])

try:
    import psutil
except ImportError:  # /proc is enough on Linux
    psutil = None

def rss(pid):
    if psutil is not None:
        try:
            return psutil.Process(pid).memory_info().rss
        except psutil.Error:
            return 0
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0

def children():
    if psutil is not None:
        return [c.pid for c in psutil.Process().children(recursive=True)]
    kids = []
    for task in os.listdir("/proc/self/task"):
        try:
            kids += [int(k) for k in open(f"/proc/self/task/{task}/children").read().split()]
        except OSError:
            pass
    return kids

samples, box, done = [], [None], threading.Event()

def sample():
    while not done.wait(period):
        r = box[0]
        if r is not None and r.stats.finished is None:  # not the closing and the exit
            samples.append((r.stats.frames, rss(os.getpid()), sum(rss(k) for k in children())))

threading.Thread(target=sample, daemon=True).start()
out = execute(RunOptions(uri, save=save, quiet=True), on_start=lambda r: box.__setitem__(0, r))
done.set()
s = out.stats
print(json.dumps({"frames": s.frames, "seconds": s.elapsed, "dropped": s.dropped, "skipped": len(s.skipped),
                  "samples": samples}))
"""


def growth_per_1000(frames: np.ndarray, rss: np.ndarray, warm_up: int) -> float:
    """MiB per 1,000 frames: the least-squares slope of RSS over frames after ``warm_up``."""
    keep = frames >= warm_up
    if keep.sum() < 3 or np.ptp(frames[keep]) == 0:
        return float("nan")
    slope = np.polyfit(frames[keep].astype(float), rss[keep].astype(float), 1)[0]
    return float(slope * 1000 / 2**20)


def soak(frames: int, size: str = "320x240", period: float = SAMPLE_S) -> dict:
    """Run the soak and return the driver's report plus the .rrd's size."""
    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "soak.rrd"
        uri = f"sim://office?size={size}&frames={frames}"
        proc = subprocess.run([sys.executable, "-c", _DRIVER, uri, str(rrd), str(period)],
                              capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"soak run failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
        report = json.loads(proc.stdout.strip().splitlines()[-1])
        report["rrd_bytes"] = rrd.stat().st_size if rrd.exists() else 0
        report["uri"], report["period"] = uri, period
    return report


def figures(report: dict) -> list[Figure]:
    n = max(1, report["frames"])
    samples = np.array(report["samples"], dtype=float).reshape(-1, 3)
    # kernels, detectors' first frames, Rerun's first chunks (the quick run: its first half)
    warm_up = min(max(100, n // 5), n // 2)
    note = f"{report['uri']}, {report['frames']} frames in {report['seconds']:.0f} s, after frame {warm_up}"
    figs = []
    for col, who in ((1, "main process"), (2, "logger process")):
        rss = samples[:, col] if len(samples) else np.zeros(0)
        figs.append(Figure(AREA, f"RSS growth ({who})", growth_per_1000(samples[:, 0], rss, warm_up)
                           if len(samples) else float("nan"), "MiB/1000 frames", note + " (bar 10)"))
        # the second half alone: growth that only settles slowly (allocator arenas, Rerun's
        # first chunks) shows here as much smaller than over the whole run after the warm-up
        figs.append(Figure(AREA, f"RSS growth, second half ({who})", growth_per_1000(samples[:, 0], rss, n // 2)
                           if len(samples) else float("nan"), "MiB/1000 frames", f"after frame {n // 2}"))
        figs.append(Figure(AREA, f"peak RSS ({who})", float(rss.max() / 2**20) if len(rss) else float("nan"), "MiB",
                           f"{len(samples)} samples every {report['period']} s"))
    figs += [Figure(AREA, ".rrd size", report["rrd_bytes"] / n / 1e3, "KB/frame",
                    f"{report['rrd_bytes'] / 1e6:.1f} MB, default --image-every"),
             Figure(AREA, "frames dropped", float(report["dropped"]), "frames", "must be 0"),
             Figure(AREA, "frames skipped", float(report["skipped"]), "frames", "must be 0"),
             Figure(AREA, "speed", report["frames"] / max(report["seconds"], 1e-9), "frames/s", note)]
    return figs


def run(quick: bool, frames: int | None = None) -> list[Figure]:
    if quick:
        # sampled often: the quick run lasts about a second, and a slope needs 3 samples after warm-up
        return figures(soak(frames or QUICK_FRAMES, size="80x60", period=0.02))
    return figures(soak(frames or DEFAULT_FRAMES))
