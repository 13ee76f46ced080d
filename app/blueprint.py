"""The default Rerun layout: the 3D map, the camera image with its boxes, the depth, and the
stage timings / counts / text log, on the ``frame`` timeline.

The 3D view's origin is the root: the logger puts ``world`` into a level, z-up frame there
(``upright.Upright``), so the map opens floor down, seen from behind and above the first
camera. The debug layer (``world/camera/debug``: segment text) is in the view but hidden; with
``inspect=ID`` a tab plots that object's inspector series."""
from __future__ import annotations

import rerun.blueprint as rrb

from . import entities as L


def default_blueprint(inspect: int | None = None) -> rrb.Blueprint:
    map_view = rrb.Spatial3DView(
        origin="/", name="Object map",
        # The depth image would be drawn as a wall of points in 3D: the 3D view leaves it out.
        contents=["+ /world/**", f"- /{L.DEPTH}"],
        eye_controls=rrb.EyeControls3D(position=L.EYE_POSITION, look_target=L.EYE_TARGET, eye_up=(0.0, 0.0, 1.0)),
        # Off by default, one click in the blueprint tree turns it on.
        overrides={L.DEBUG: rrb.EntityBehavior(visible=False)},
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
    tabs = [timings, counts, log, grid]
    if inspect is not None:  # the pinned object (semmap run --inspect ID), first tabs; one scale a plot
        base, n = f"{L.OBJECTS}/{int(inspect)}", int(inspect)
        tabs = [rrb.TimeSeriesView(origin=base, name=f"#{n} persistence, classes, events",
                                   contents=["+ $origin/persistence", "+ $origin/class/**", "+ $origin/event"]),
                rrb.TimeSeriesView(origin=base, name=f"#{n} size (m)", contents=["+ $origin/size"]),
                rrb.TimeSeriesView(origin=base, name=f"#{n} points", contents=["+ $origin/points"]),
                rrb.TextLogView(origin=base, name=f"#{n} log"),
                *tabs]
    return rrb.Blueprint(
        rrb.Horizontal(
            map_view,
            rrb.Vertical(
                camera_view,
                rrb.Horizontal(depth_view, rrb.Tabs(*tabs)),
                row_shares=[3, 2],
            ),
            column_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="frame"),
        rrb.SelectionPanel(expanded=False),
        collapse_panels=False,
    )
