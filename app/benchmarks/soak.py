"""Soak: one long simulated ``semmap run --save`` (320x240, the default detectors and map) in a
fresh process, sampling the resident memory of the main process and of its logger process
(``semmap_app.logger_process``) while it runs; prints their growth per 1,000 frames after the
warm-up (a least-squares slope, so one-off steps do not dominate), the .rrd's bytes per frame,
and the frames dropped or skipped (a soak must drop and skip none).

``semmap bench soak --frames 10000`` is the full soak (issue 33's bar: growth at most 10 MiB per
1,000 frames for each process); ``--quick`` runs 150 frames at 80x60, to check that it runs.
"""
from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from . import Figure, _rss_run

AREA = "soak"
DEFAULT_FRAMES = 10_000
QUICK_FRAMES = 150
SAMPLE_S = 0.5

def growth_per_1000(frames: np.ndarray, rss: np.ndarray, warm_up: int) -> float:
    """MiB per 1,000 frames: the least-squares slope of RSS over frames after ``warm_up``."""
    keep = frames >= warm_up
    if keep.sum() < 3 or np.ptp(frames[keep]) == 0:
        return float("nan")
    slope = np.polyfit(frames[keep].astype(float), rss[keep].astype(float), 1)[0]
    return float(slope * 1000 / 2**20)


def soak(frames: int, size: str = "320x240", period: float = SAMPLE_S) -> dict:
    """Run the soak (``_rss_run``, in its own interpreter) and return its report plus the .rrd's size."""
    with tempfile.TemporaryDirectory() as tmp:
        rrd = Path(tmp) / "soak.rrd"
        uri = f"sim://office?size={size}&frames={frames}"
        report = _rss_run.measure(uri, str(rrd), period)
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
