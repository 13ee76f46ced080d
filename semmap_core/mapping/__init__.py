"""The object map (main paper section 4) as small stages over one state.

``from semmap_core.mapping import ObjectMap`` is the import path. Modules: ``store`` (state, grid,
frame view), ``expectation``, ``association``, ``update``, ``filters`` (persistence wiring),
``gates`` (the rules beyond the paper), ``duplicates``, ``merger`` (over-segmentation merge),
``saved`` (saved maps), ``object_map`` (``ObjectMap``).
"""
from .object_map import ObjectMap

__all__ = ["ObjectMap"]
