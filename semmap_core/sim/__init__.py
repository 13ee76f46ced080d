"""The simulator: procedural scenes with ground truth, rendered headless with Open3D.

``Simulator(scene, seed, frames, parts)`` renders any frame; ``sim://`` URIs open it as a source
(``semmap_core.sources.simulated``). ``Frame.truth`` is a ``FrameTruth``.
"""
from .scene import Scene, SimObject, part_id
from .simulator import FPS, Simulator, intrinsics_for
from .truth import NO_PARENT, FrameTruth, TrueObject

__all__ = ["FPS", "NO_PARENT", "FrameTruth", "Scene", "SimObject", "Simulator", "TrueObject", "intrinsics_for", "part_id"]
