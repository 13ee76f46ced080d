"""Simulator speed: render ms per 640x480 frame (colour, depth, instance, truth) per scene, and
the simulated detectors' cost."""
from __future__ import annotations

import time

import numpy as np

from semmap_app.benchmarks import Figure, median_p95


def run(quick: bool) -> list[Figure]:
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors import build_detectors
    from semmap_core.sim import Simulator

    n = 1 if quick else 60
    figs: list[Figure] = []
    for scene in ("office", "warehouse") if quick else ("office", "warehouse", "stress"):
        t0 = time.perf_counter()
        sim = Simulator(scene, seed=0, frames=900)
        build_ms = (time.perf_counter() - t0) * 1e3
        figs.append(Figure("sim", f"{scene} scene build", build_ms, "ms",
                           f"{len(sim.scene.objects)} objects, static mesh + raycasting scene"))
        idx = np.linspace(0, 899, n).astype(int)
        ms, cpu, frames = [], [], []
        for i in idx:
            t0, c0 = time.perf_counter(), time.process_time()
            frames.append(sim.render(int(i)))
            ms.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
        figs += median_p95("sim", f"{scene} render 640x480", ms, f"{n} frames spread over 30 s")
        # CPU time (all threads) is less sensitive than wall time to other jobs on shared cores.
        figs.append(Figure("sim", f"{scene} render 640x480 CPU median", float(np.median(cpu)), "ms",
                           "process CPU time per frame, all threads"))
        if scene == "office":
            dets = build_detectors("sim,sim-motion", PipelineConfig())
            dms = []
            for f in frames:
                t0 = time.perf_counter()
                for d in dets:
                    d.detect(f)
                dms.append((time.perf_counter() - t0) * 1e3)
            figs += median_p95("sim", "sim + sim-motion detect", dms, "office frames")
    return figs
