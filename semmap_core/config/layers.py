"""Config sections of the map layers (obstacles, grid) and of the RGB-D odometry."""
from __future__ import annotations

from typing import Literal

from pydantic import Field

from ._fields import Section, param


class ObstaclesConfig(Section):
    """Dense obstacle layer: TSDF of every frame's depth in an Open3D VoxelBlockGrid."""

    enabled: bool = Field(False, description="Integrate depth into the dense obstacle (TSDF) layer")
    voxel_size: float = param(0.04, "TSDF voxel edge", ge=0.005, le=1.0, unit="m", step=0.005, rebuild=True)
    truncation: float = param(0.16, "TSDF truncation distance (a multiple of the voxel is used)", ge=0.01,
                              le=5.0, unit="m", step=0.01)
    max_depth: float = param(5.0, "Depth beyond this is not integrated", ge=0.1, le=50.0, unit="m", step=0.1)
    stride: int = param(2, "Integrate every n-th pixel in each direction (1 = full resolution)", ge=1, le=8,
                        unit="px", step=1)
    working_width: int = param(320, "Widest depth image integrated: a wider camera's stride grows to "
                                    "ceil(width / this) (4 at 1280 px), so the cost does not grow with the camera; "
                                    "0 = stride only", ge=0, le=8192, unit="px", step=32)
    exclude_dynamic: bool = Field(True, description="Leave out the pixels of dynamic detections so moving "
                                                    "people do not smear into the obstacle map")
    block_count: int = param(4000, "Voxel blocks (8^3 voxels each) reserved at start; the hash map grows "
                                   "when full", ge=100, le=10**7, step=500, rebuild=True)
    log_every: int = param(30, "Extract and hand out the obstacle points every n-th frame (0 = never)", ge=0,
                           le=100000, unit="frames", step=1)


class GridConfig(Section):
    """Semantic grid map (logistics paper, eqs. 22-26)."""

    enabled: bool = Field(False, description="Build the 2D semantic grid map")
    resolution: float = param(0.1, "Cell edge tau of eq. 22", ge=0.01, le=5.0, unit="m", step=0.01, rebuild=True)
    up_axis: Literal["z", "-z", "y", "-y"] = Field(
        "z", description="Map-frame axis that points up (the grid is the plane across it)",
        json_schema_extra={"rebuild": True})
    entropy_low: float = param(0.2, "Cells whose normalised entropy H/log K is below this keep their arg-max",
                               ge=0.0, le=1.0, step=0.01)
    entropy_high: float = param(0.8, "Cells above this normalised entropy are 'unknown'; between the two the "
                                     "same-surface neighbourhood decides", ge=0.0, le=1.0, step=0.01)
    prior_weight: float = param(0.0, "Weight (in observations) of the uniform initial distribution of a cell "
                                     "(0 = eq. 23: uniform only until the first point)",
                                ge=0.0, le=1000.0, step=0.1)
    neighbourhood: int = param(2, "Radius of adjacent cells considered for uncertain cells", ge=1, le=10,
                               unit="cells", step=1)
    height_tolerance: float = param(0.25, "Adjacent cells are the same surface when their top and bottom heights "
                                          "differ by less than this", ge=0.0, le=10.0, unit="m", step=0.05)
    include_dynamic: bool = Field(False, description="Also map the points of dynamic objects")
    label_source: Literal["detection", "object"] = Field(
        "detection", description="Class of a segment's points: its detection's distribution (each frame votes) "
                                 "or its map object's class")
    sources: Literal["auto", "segments", "range_scan", "both"] = Field(
        "auto", description="What falls into the grid: the points of each frame's segments (the mapped objects), "
                            "the warehouse detector's labelled range-scan cones (the paper), or both; 'auto' = the "
                            "range scan in frames where the warehouse detector ran, else the segments")
    unconfirmed_weight: float = param(0.0, "Weight per point of range-scan segments no appearance (CNN) box "
                                             "covers (the paper labels them unknown); they add the retrieval's class "
                                             "distribution (0 = leave them out)",
                                      ge=0.0, le=1.0, step=0.05)
    min_height: float = param(0.05, "Points lower than this over the map's floor (up axis = 0) are floor, not mapped",
                              ge=-10.0, le=10.0, unit="m", step=0.01)
    log_every: int = param(10, "Infer labels and hand out the grid image every n-th frame (0 = never)", ge=0,
                           le=100000, unit="frames", step=1)


class LayersConfig(Section):
    obstacles: ObstaclesConfig = Field(default_factory=ObstaclesConfig)
    grid: GridConfig = Field(default_factory=GridConfig)

    @property
    def enabled(self) -> bool:
        """True when any layer is on (the pipeline then calls MapLayers.update)."""
        return self.obstacles.enabled or self.grid.enabled


class OdometryConfig(Section):
    """Frame-to-frame RGB-D odometry for recordings without poses (``semmap_core.odometry``).

    Open3D's tensor multi-scale odometry with the hybrid (photometric + geometric) term on
    images reduced by ``downsample``; defaults measured on 7-Scenes (README "Recordings").
    """

    downsample: int = param(2, "Divide the image size by this before odometry (2: 640x480 -> 320x240)",
                            ge=1, le=8, step=1, rebuild=True)
    working_width: int = param(320, "Odometry works on images at most this wide: the reduction is the larger of "
                                    "downsample and width / working_width (1280 px: 4; 0: downsample alone)",
                               ge=0, le=4096, unit="px", step=16, rebuild=True)
    iterations_fine: int = param(10, "Gauss-Newton iterations at the finest pyramid level", ge=0, le=100,
                                 step=1, rebuild=True)
    iterations_mid: int = param(5, "Gauss-Newton iterations at the middle pyramid level", ge=0, le=100,
                                step=1, rebuild=True)
    iterations_coarse: int = param(3, "Gauss-Newton iterations at the coarsest pyramid level", ge=0, le=100,
                                   step=1, rebuild=True)
    method: Literal["hybrid", "intensity", "point_to_plane"] = Field(
        "hybrid", description="Residual: hybrid photometric + geometric (default), photometric only, or ICP",
        json_schema_extra={"rebuild": True})
    depth_max: float = param(4.0, "Depth beyond this is ignored by odometry", ge=0.1, le=20.0, unit="m",
                             step=0.1, rebuild=True)
    depth_diff: float = param(0.07, "Largest depth difference of a correspondence", ge=0.001, le=1.0, unit="m",
                              step=0.005, rebuild=True)
    min_fitness: float = param(0.05, "Below this inlier fraction a step counts as failed and the camera is "
                                     "assumed not to have moved", ge=0.0, le=1.0, step=0.01, rebuild=True)
    keyframe_interval: int = param(5, "Frames are registered to a keyframe renewed every this many frames "
                                      "(1 = to the previous frame); fewer chained steps, less drift",
                                   ge=1, le=100, unit="frames", step=1, rebuild=True)
