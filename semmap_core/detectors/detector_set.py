"""The set that runs several detectors on one frame concurrently, and rebuilds them on a config change."""
from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor

from ..config import rebuild_paths
from ..frame import Detection, Frame
from .base import Detector
from .factory import build_detector


class DetectorSet:
    """Runs detectors on the same frame in parallel threads.

    onnxruntime and OpenCV release the GIL, so a CNN and the motion detector overlap.
    """

    def __init__(self, detectors: list[Detector]):
        names = [d.name for d in detectors]
        if len(set(names)) != len(names):
            raise ValueError(f"detector names must be unique, got {names}")
        self.detectors = list(detectors)
        self._pool = ThreadPoolExecutor(max_workers=max(1, len(detectors)), thread_name_prefix="detector")

    def detect(self, frame: Frame) -> tuple[dict[str, list[Detection]], dict[str, float]]:
        """Detections and wall-clock ms per detector name."""
        def run(det: Detector) -> tuple[list[Detection], float]:
            t0 = time.perf_counter()
            out = det.detect(frame)
            return out, (time.perf_counter() - t0) * 1e3

        if len(self.detectors) == 1:
            results = [run(self.detectors[0])]
        else:
            results = list(self._pool.map(run, self.detectors))
        dets = {d.name: r[0] for d, r in zip(self.detectors, results)}
        ms = {d.name: r[1] for d, r in zip(self.detectors, results)}
        return dets, ms

    def reconfigure(self, old, new) -> list[str]:
        """Apply a config change (two ``PipelineConfig``s) between frames. A detector whose own
        section ``detectors.<name>`` changed a ``rebuild`` field, or that has no ``set_config``,
        is rebuilt; otherwise it gets its new section. Returns the names rebuilt."""
        changed = rebuild_paths(old, new)
        rebuilt = []
        for det in list(self.detectors):
            section = det.name.replace("-", "_")  # "sim-motion" reads detectors.sim_motion
            before, after = getattr(old.detectors, section, None), getattr(new.detectors, section, None)
            if before == after:
                continue
            if any(p.startswith(f"detectors.{section}.") for p in changed) or not hasattr(det, "set_config"):
                self.replace(det.name, build_detector(det.name, new))
                rebuilt.append(det.name)
            else:
                det.set_config(after)
        return rebuilt

    def replace(self, name: str, detector: Detector) -> None:
        """Swap one detector (after a config change that needs a rebuild)."""
        for i, d in enumerate(self.detectors):
            if d.name == name:
                d.close()
                self.detectors[i] = detector
                return
        raise KeyError(name)

    def close(self) -> None:
        for d in self.detectors:
            d.close()
        self._pool.shutdown(wait=False)
