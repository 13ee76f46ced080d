"""The Rerun entity paths semmap logs to (the layout is in ``rerun_logger``'s docstring) and the
3D view's default eye: what the logger, the blueprint and the tests share."""
from __future__ import annotations

CAMERA = "world/camera"
IMAGE = "world/camera/image"
RGB = f"{IMAGE}/rgb"
DEPTH = f"{IMAGE}/depth"
DETECTIONS = f"{IMAGE}/detections"
FUSED = f"{IMAGE}/fused"
TRACKED = f"{IMAGE}/tracked"
SEGMENTS = f"{CAMERA}/segments"
CHOSEN = f"{SEGMENTS}/chosen"
REJECTED = f"{SEGMENTS}/rejected"
SEGMENT_BOXES = f"{SEGMENTS}/boxes"
DEBUG = f"{CAMERA}/debug"  # hidden in the default blueprint (blueprint.py): text for debugging
SEGMENT_TEXT = f"{DEBUG}/segments"
OBJECTS = "world/map/objects"
TRAJECTORIES = "world/map/trajectories"
DEPARTED = "world/map/departed"
CAMERA_PATH = "world/camera_path"
LAYER_OBSTACLES = "world/layers/obstacles"
LAYER_GRID = "world/layers/semantic_grid"
LAYER_GRID_IMAGE = "layers/semantic_grid"
TIMINGS = "timings"
COUNTS = "counts"
WARNINGS = "log/warnings"
EVENTS = "log/events"
# The object inspector's series under ``world/map/objects/<id>``.
INSPECT_SERIES = ("persistence", "points", "size", "class", "event")
# The 3D view's default eye, in the level frame (see ``Upright``): behind and above the first
# camera (at the origin, looking along +x), looking at where it looked.
EYE_POSITION = (-1.2, -1.6, 2.4)
EYE_TARGET = (1.8, 0.0, 0.4)
