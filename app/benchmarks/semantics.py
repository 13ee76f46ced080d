"""Memory of the semantic state (Nakajima & Saito, section IV-C): class distributions per map
object against a class distribution per voxel at the same voxel size, at the end of
``sim://warehouse`` (sim detectors).

The paper stores 80 float32 per element (YOLOv2's COCO classes): 119 segments = 38 KB against
2,748,249 surfels = 879,440 KB. Here the per-object state is what ``object_map.MapObject``
holds: ``class_probs`` (NUM_CLASSES float64) + Gamma (one float64), plus the merger's pair
counts (two ids and a count, 3 x 8 bytes of data per pair). The per-voxel alternative stores
one distribution of the same dtype per occupied voxel of the map; occupied voxels are counted as
the distinct ``segmentation.voxel_size`` voxels hit by any valid depth pixel within
``segmentation.max_range`` over the whole run (what a per-voxel semantic map would have to
allocate). Both figures count array data only, not Python object overhead.
"""
from __future__ import annotations

import numpy as np

from semmap_app.benchmarks import Figure

AREA = "semantics"


def _voxel_keys(frame, voxel: float, max_range: float) -> np.ndarray:
    """Packed int64 keys of the map-frame voxels the frame's valid depth falls in."""
    from semmap_core.geometry import backproject, transform_points

    if frame.world_from_camera is None:
        return np.empty(0, np.int64)
    pts, _ = backproject(frame.depth, frame.intrinsics, max_range=max_range)
    if not len(pts):
        return np.empty(0, np.int64)
    pw = transform_points(np.asarray(frame.world_from_camera, float), pts.astype(np.float64))
    k = np.floor(pw / voxel).astype(np.int64) + (1 << 20)  # +-52 km at 5 cm: plenty
    return np.unique((k[:, 0] << 42) | (k[:, 1] << 21) | k[:, 2])


def measure(uri: str) -> dict:
    """Run the pipeline over ``uri`` with the sim detectors and return the memory figures."""
    from semmap_core.classes import NUM_CLASSES
    from semmap_core.config import PipelineConfig
    from semmap_core.detectors import build_detectors
    from semmap_core.pipeline import Pipeline
    from semmap_core.sources import open_source

    cfg = PipelineConfig()
    voxel, rng = cfg.segmentation.voxel_size, cfg.segmentation.max_range
    pipe = Pipeline(cfg, build_detectors("sim,sim-motion", cfg))
    src = open_source(uri)
    keys = np.empty(0, np.int64)
    batch: list[np.ndarray] = []
    frames = 0
    try:
        for frame in src:
            pipe.process(frame)
            batch.append(_voxel_keys(frame, voxel, rng))
            frames += 1
            if len(batch) >= 30:
                keys = np.unique(np.concatenate([keys, *batch]))
                batch = []
    finally:
        src.close()
        pipe.close()
    keys = np.unique(np.concatenate([keys, *batch])) if batch else keys
    objs = pipe.map._objects_list  # every object the map holds (reported and tentative)
    per_obj = [(o.class_probs.nbytes if o.class_probs is not None else 0) + 8 for o in objs]
    pairs = len(pipe.map.merger.counts)
    item = np.dtype(np.float64).itemsize
    return {
        "frames": frames, "objects": len(objs), "reported": len(pipe.map.objects()), "voxels": int(len(keys)),
        "bytes_per_object": float(np.mean(per_obj)) if per_obj else float((NUM_CLASSES + 1) * item),
        "map_bytes": float(sum(per_obj) + pairs * 3 * 8), "merger_pairs": pairs,
        "voxel_bytes": float(len(keys) * NUM_CLASSES * item),
    }


def run(quick: bool) -> list[Figure]:
    uri = "sim://warehouse?seed=0" + ("&frames=60" if quick else "")
    m = measure(uri)
    note = f"{uri}, {m['frames']} frames, float64 distributions over {m['objects']} objects / {m['voxels']} voxels"
    return [
        Figure(AREA, "semantic state per object", m["bytes_per_object"], "B", "class_probs + Gamma"),
        Figure(AREA, "semantic state, whole map", m["map_bytes"] / 1024, "KB",
               f"{m['objects']} objects ({m['reported']} reported) + {m['merger_pairs']} merger pair counts; {note}"),
        Figure(AREA, "per-voxel class distribution", m["voxel_bytes"] / 1024, "KB",
               f"{m['voxels']} occupied voxels at the segmentation voxel size; paper 879,440 KB vs 38 KB"),
        Figure(AREA, "object / voxel semantic memory", 100.0 * m["map_bytes"] / max(m["voxel_bytes"], 1.0), "%",
               "paper 0.004 %"),
    ]
