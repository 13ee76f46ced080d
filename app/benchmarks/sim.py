"""Simulator speed: render ms per 640x480 frame (colour, depth, instance, truth) per scene, and
the simulated detectors' cost."""
from __future__ import annotations

import time

import numpy as np

from semmap_app.benchmarks import Figure, median_p95


def run(quick: bool) -> list[Figure]:
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors import build_detectors
    import open3d as o3d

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
        ms, cpu, cast, frames = [], [], [], []
        for i in idx:
            t0, c0 = time.perf_counter(), time.process_time()
            frames.append(sim.render(int(i)))
            ms.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.process_time() - c0) * 1e3)
            # The static-scene raycast alone, again on the rays the frame just used: the floor
            # under the render time (Open3D's work, not ours).
            r = sim.renderer
            scene_rc = r._static_for(int(i) / 30.0)[0]
            t0 = time.perf_counter()
            scene_rc.cast_rays(o3d.core.Tensor.from_numpy(r._rays))
            cast.append((time.perf_counter() - t0) * 1e3)
        figs += median_p95("sim", f"{scene} render 640x480", ms, f"{n} frames spread over 30 s")
        # CPU time (all threads) is less sensitive than wall time to other jobs on shared cores.
        figs.append(Figure("sim", f"{scene} render 640x480 CPU median", float(np.median(cpu)), "ms",
                           "process CPU time per frame, all threads"))
        figs.append(Figure("sim", f"{scene} static raycast 640x480 median", float(np.median(cast)), "ms",
                           "Open3D cast_rays of the static scene alone (part of the render time)"))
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
