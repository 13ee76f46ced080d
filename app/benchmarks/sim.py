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

    n = 2 if quick else 60
    figs: list[Figure] = []
    for scene in ("office", "warehouse", "stress"):
        t0 = time.perf_counter()
        sim = Simulator(scene, seed=0, frames=900)
        build_ms = (time.perf_counter() - t0) * 1e3
        figs.append(Figure("sim", f"{scene} scene build", build_ms, "ms",
                           f"{len(sim.scene.objects)} objects, static mesh + raycasting scene"))
        idx = np.linspace(0, 899, n).astype(int)
        ms, frames = [], []
        for i in idx:
            t0 = time.perf_counter()
            frames.append(sim.render(int(i)))
            ms.append((time.perf_counter() - t0) * 1e3)
        figs += median_p95("sim", f"{scene} render 640x480", ms, f"{n} frames spread over 30 s")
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
