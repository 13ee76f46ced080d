"""The default Rerun layout: the 3D map, the camera image with its boxes, the depth, and the
stage timings / counts / text log, on the ``frame`` timeline."""
from __future__ import annotations

import rerun.blueprint as rrb

from . import rerun_logger as L


def default_blueprint() -> rrb.Blueprint:
    map_view = rrb.Spatial3DView(
        origin="world", name="Object map",
        # The depth image would be drawn as a wall of points in 3D: the 3D view leaves it out.
        contents=["+ $origin/**", f"- /{L.DEPTH}"],
    )
    camera_view = rrb.Spatial2DView(
        origin=L.IMAGE, name="Camera: detections, fused, tracked",
        contents=["+ $origin/**", f"- /{L.DEPTH}"],
    )
    depth_view = rrb.Spatial2DView(origin=L.IMAGE, name="Depth", contents=[f"+ /{L.DEPTH}"])
    timings = rrb.TimeSeriesView(origin=L.TIMINGS, name="Stage timings (ms)")
    counts = rrb.TimeSeriesView(origin=L.COUNTS, name="Counts")
    log = rrb.TextLogView(origin="log", name="Log")
    grid = rrb.Spatial2DView(origin=L.LAYER_GRID_IMAGE, name="Semantic grid")  # empty unless layers are on
    return rrb.Blueprint(
        rrb.Horizontal(
            map_view,
            rrb.Vertical(
                camera_view,
                rrb.Horizontal(depth_view, rrb.Tabs(timings, counts, log, grid)),
                row_shares=[3, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="frame"),
        rrb.SelectionPanel(expanded=False),
        collapse_panels=False,
    )
