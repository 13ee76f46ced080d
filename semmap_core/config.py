"""One typed, nested config for the whole pipeline.

Defaults are the main paper's values ("Efficient Semantic Mapping in Dynamic Environments",
section 5) where it gives one. Every numeric field has bounds, a unit and a step in its
``json_schema_extra``; the viser tuning panel is generated from these, so a new field appears in
the panel without panel code. Fields a stage reads only when it is (re)built are marked
``rebuild=True``; the runner rebuilds that stage when one of them changes.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from .errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


def param(default: Any, description: str, *, ge: float | None = None, le: float | None = None,
          unit: str = "", step: float | None = None, rebuild: bool = False) -> Any:
    """A config field with bounds, unit, step and a description (used as the panel hint)."""
    extra: dict[str, Any] = {"unit": unit}
    if step is not None:
        extra["step"] = step
    if rebuild:
        extra["rebuild"] = True
    return Field(default, ge=ge, le=le, description=description, json_schema_extra=extra)


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


class YoloxConfig(Section):
    confidence: float = param(0.5, "Minimum score obj x class a YOLOX box needs to be passed on (paper 0.5)",
                              ge=0.0, le=1.0, step=0.01)
    nms_iou: float = param(0.45, "IoU above which class-wise NMS suppresses the lower-scored box",
                           ge=0.0, le=1.0, step=0.01)
    input_size: int = param(416, "Square network input size of the ONNX model", ge=32, le=2048,
                            unit="px", step=32, rebuild=True)
    threads: int = param(1, "onnxruntime intra-op threads", ge=1, le=16, step=1, rebuild=True)
    model: str = Field("", description="Path of the ONNX model; empty = the user cache (semmap models fetch)",
                       json_schema_extra={"rebuild": True})
    classes: str = Field("", description="Class list of a custom YOLOX-layout model: a text file with one "
                                         "name per line, in output order; empty = the 80 COCO classes",
                         json_schema_extra={"rebuild": True})


class MotionConfig(Section):
    """Moving-object detector (Yi et al. 2013); defaults are the reference fastMCD code's."""

    working_width: int = param(640, "Width the detector works at: a wider image is shrunk to it (INTER_AREA) and the "
                                    "boxes scaled back, so its cost and its pixel parameters (min_area, open_px, "
                                    "close_px, the grid, klt_window, block_size) do not depend on the camera; 0 = "
                                    "the camera's width", ge=0, le=8192, unit="px", step=32, rebuild=True)
    min_area: float = param(1000.0, "Smallest motion box passed on, as box area w*h at the working resolution "
                                    "(paper 1000 px)", ge=0, le=1e6, unit="px", step=50)
    median_ksize: int = param(5, "Median blur aperture before tracking and modelling (odd; 1 = off)",
                              ge=1, le=15, unit="px", step=2)
    exposure_compensation: bool = Field(
        True, description="Scale each image by its global brightness gain against the background model "
                          "(auto-exposure cameras); off = the reference")
    exposure_deadband: float = param(0.02, "Brightness gains closer to 1 than this are not compensated",
                                     ge=0.0, le=0.5, step=0.005)
    open_px: int = param(2, "Radius of the morphological opening of the foreground mask before connected "
                            "components (removes thin lines and speckles; 0 = off, the reference)",
                         ge=0, le=30, unit="px", step=1)
    close_px: int = param(0, "Radius of the morphological closing of the foreground mask before "
                             "connected components (0 = off, the reference)", ge=0, le=30, unit="px", step=1)
    grid_step_x: int = param(32, "Horizontal spacing of the KLT point grid", ge=4, le=256, unit="px", step=4,
                             rebuild=True)
    grid_step_y: int = param(24, "Vertical spacing of the KLT point grid", ge=4, le=256, unit="px", step=4,
                             rebuild=True)
    klt_window: int = param(10, "KLT search window size", ge=3, le=64, unit="px", step=1)
    klt_levels: int = param(3, "KLT pyramid levels", ge=0, le=6, step=1)
    min_points: int = param(10, "Fewest tracked points to fit a homography (else: no camera motion)",
                            ge=4, le=1000, unit="points", step=1)
    ransac_threshold: float = param(1.0, "RANSAC reprojection threshold of the homography", ge=0.1, le=20.0,
                                    unit="px", step=0.1)
    homography_method: Literal["usac", "ransac"] = Field(
        "usac", description="Robust homography fit: OpenCV's USAC_FAST (LO-RANSAC: more inliers, far faster) "
                            "or the reference's plain RANSAC")
    block_size: int = param(4, "Side of the square pixel blocks of the background model", ge=1, le=32,
                            unit="px", step=1, rebuild=True)
    match_threshold: float = param(2.0, "A block matches a model when (mean - mu)^2 < this x sigma^2",
                                   ge=0.1, le=100.0, unit="sigma^2", step=0.1)
    fg_threshold: float = param(4.0, "A pixel is foreground when (I - mu)^2 > this x sigma^2 (paper 4)",
                                ge=0.1, le=100.0, unit="sigma^2", step=0.1)
    max_age: float = param(30.0, "Cap of a model's age: its learning rate never drops below 1/(max_age+1)",
                           ge=1.0, le=1000.0, unit="frames", step=1.0)
    min_var: float = param(25.0, "Variance floor of a block model (5^2)", ge=0.0, le=10000.0,
                           unit="intensity^2", step=1.0)
    init_var: float = param(400.0, "Variance of a new block model (20^2)", ge=1.0, le=10000.0,
                            unit="intensity^2", step=1.0)
    var_interpolate: float = param(1.0, "Weight of the spread of mixed means added to the warped variance",
                                   ge=0.0, le=10.0, step=0.1)
    age_decay: float = param(0.001, "Age decay rate per unit of warped variance above var_noise", ge=0.0,
                             le=1.0, unit="1/intensity^2", step=0.0005)
    var_noise: float = param(2500.0, "Warped variance above which the model's age decays (50^2)", ge=0.0,
                             le=65025.0, unit="intensity^2", step=50.0)

    static_check: float = param(0.7, "Static-world check (not in the paper): a box whose flagged pixels land, "
                                     "projected with depth and poses into an earlier frame, on the surface that frame "
                                     "measured in at least this fraction is static geometry seen with parallax and "
                                     "dropped; 0 = off (needs poses)", ge=0.0, le=1.0, step=0.05)
    static_check_gap: float = param(0.3, "Static-world check: how far back the earlier frame is (a mover must have "
                                         "moved off its own surface by then)", ge=0.02, le=5.0, unit="s", step=0.02)
    static_check_tolerance: float = param(0.03, "Static-world check: a pixel lands on the earlier surface when the "
                                                "depths differ by at most this fraction of the depth (5 cm at least)",
                                          ge=0.0, le=0.5, step=0.005)

    @field_validator("median_ksize")
    @classmethod
    def _odd_aperture(cls, v: int) -> int:
        if v % 2 == 0:
            raise ValueError(f"median_ksize must be odd, got {v}")
        return v


def _default_sim_class_rates() -> dict[str, float]:
    return {"chair": 0.98, "cup": 0.96, "dining table": 0.99, "tv": 0.995, "default": 0.9}


def _default_sim_hold() -> dict[str, float]:
    return {"chair": 2.2, "cup": 3.4, "dining table": 2.4, "tv": 1.8, "default": 3.0}


def _default_sim_false_places() -> dict[str, float]:
    return {"book": 2.0, "sink": 2.0, "microwave": 2.0, "laptop": 0.5}


def _default_sim_confusions() -> dict[str, float]:
    return {"dining table->bed": 0.009, "cup->book": 0.005, "chair->book": 0.001}


def _check_sim_classes(v: dict[str, float], pairs: bool = False) -> dict[str, float]:
    from .classes import CLASS_NAMES

    names = [n for k in v for n in (k.split("->") if pairs else [k])]
    bad = [n for n in names if n not in CLASS_NAMES and n != "default"]
    if bad or (pairs and any(k.count("->") != 1 for k in v)):
        raise ValueError(f"unknown class names {bad}" if bad else "confusions are 'true->reported' pairs")
    if any(not 0 <= x <= 1e4 for x in v.values()):
        raise ValueError("values must be >= 0")
    return v


class SimDetectorConfig(Section):
    """The simulated CNN detector (``detectors/simulated.py``; the calibrated model is described there)."""

    model: Literal["calibrated", "independent"] = Field(
        "calibrated", description="calibrated: detection probability from each object's visibility and size, "
                                  "misses in runs, boxes with realistic errors, false boxes at fixed clutter "
                                  "places (fitted to YOLOX-Nano on real frames); independent: the old model "
                                  "(each object missed with miss_rate every frame, boxes on the instance pixels, "
                                  "false boxes anywhere at false_positives per frame)")
    miss_rate: float = param(0.2, "independent model: probability that a visible object is not detected", ge=0,
                             le=1, step=0.01)
    false_positives: float = param(0.3, "independent model: mean false boxes per frame (stratified in time: over "
                                        "N frames exactly N x this, at random frames)", ge=0, le=20, step=0.05)
    confusion: float = param(0.05, "independent model: probability of reporting a confusable class "
                                   "(chair<->bench, tv<->laptop)", ge=0, le=1, step=0.01)
    jitter: float = param(0.05, "Box corner noise (standard deviation) as a fraction of the box size", ge=0, le=1,
                          step=0.01)
    class_rates: dict[str, float] = Field(
        default_factory=_default_sim_class_rates,
        description="calibrated: detection probability (0-1) of a fully visible, large object of the class's "
                    "median difficulty (object_spread spreads the objects around it), per class name; 'default' "
                    "for the other classes")
    object_spread: float = param(2.0, "calibrated: spread of the detection probability between objects of one "
                                      "class: standard deviation of a per-object offset on its log-odds "
                                      "(0 = all alike)", ge=0, le=5, step=0.05)
    size_half: float = param(15.0, "calibrated: object size (square root of its full projected area) at which "
                                   "the detection probability is half its large-object value", ge=1, le=1000,
                             unit="px", step=1)
    size_slope: float = param(2.0, "calibrated: steepness of the size factor (size/size_half)^k / (1 + ...)",
                              ge=0.1, le=20, step=0.1)
    visible_min: float = param(0.1, "calibrated: unoccluded fraction (visible pixels / the part of the object's "
                                     "silhouette inside the image) at or below which an object is never "
                                     "detected", ge=0, le=1, step=0.01)
    visible_full: float = param(0.7, "calibrated: unoccluded fraction from which occlusion no longer lowers the "
                                     "detection probability (linear in between)", ge=0, le=1, step=0.01)
    truncation_power: float = param(0.3, "calibrated: truncation by the image border multiplies the detection "
                                         "probability by (fraction of the silhouette inside the image)^this "
                                         "(0 = no effect; detectors find a table from a corner of it)", ge=0, le=5,
                                    step=0.05)
    hold_frames: dict[str, float] = Field(
        default_factory=_default_sim_hold,
        description="calibrated: per class ('default' for the others), mean frames (>= 1) an object's hit/miss "
                    "draw is kept before it is drawn anew: misses come in runs of mean hold/p frames and hits "
                    "in runs of hold/(1-p) at detection probability p (1 = independent frames)")
    amodal: float = param(0.5, "calibrated: a box reaches up to this fraction (uniform) of the way from the "
                               "visible pixels' box towards the object's full projection (0 = visible part "
                               "only)", ge=0, le=1, step=0.05)
    false_places: dict[str, float] = Field(
        default_factory=_default_sim_false_places,
        description="calibrated: mean number of clutter places per class (Poisson per seed) where false boxes "
                    "of that class appear: fixed world points on the scene's furniture and walls")
    false_on: float = param(0.09, "calibrated: probability that a clutter place in view gives a false box in a "
                                 "frame", ge=0, le=1, step=0.01)
    false_hold: float = param(3.5, "calibrated: mean frames (>= 1) a clutter place keeps its on/off draw: false "
                                   "boxes last hold/(1-false_on) frames on average", ge=1, le=1000, unit="frames",
                              step=0.5)
    confusions: dict[str, float] = Field(
        default_factory=_default_sim_confusions,
        description="calibrated: probability (0-1) that a detection of the first class is reported as the "
                    "second, as 'true->reported' pairs")
    seed: int = param(0, "Seed of the simulated detectors' randomness", ge=0, le=2**31 - 1, step=1, rebuild=True)
    min_area: float = param(0.0005, "Smallest visible area (fraction of the image) of an object that can be "
                                    "detected (0.0005 = 154 px at 640x480)", ge=0, le=1,
                            step=0.0005)
    max_range: float = param(8.0, "Objects whose centre is farther than this are not detected", ge=0.1, le=100,
                             unit="m", step=0.1)
    score_low: float = param(0.5, "Scores of true detections are drawn in [score_low, 1], skewed high", ge=0,
                             le=1, step=0.01)

    @field_validator("class_rates", "hold_frames", "false_places")
    @classmethod
    def _class_keys(cls, v: dict[str, float]) -> dict[str, float]:
        return _check_sim_classes(v)

    @field_validator("confusions")
    @classmethod
    def _pair_keys(cls, v: dict[str, float]) -> dict[str, float]:
        return _check_sim_classes(v, pairs=True)


class SimMotionConfig(Section):
    """The simulated motion detector (``detectors/simulated_motion.py``)."""

    model: Literal["parallax", "turns"] = Field(
        "parallax", description="parallax: false alarms also where the camera's translation moves near surfaces "
                                "in the image (as on real static scenes); turns: the old model, false alarms on "
                                "fast turns only")
    miss_rate: float = param(0.1, "Probability that a moving object in view gets no motion box", ge=0, le=1,
                             step=0.01)
    min_speed: float = param(0.15, "Objects moving slower than this are not seen as moving", ge=0, le=10,
                             unit="m/s", step=0.05)
    jitter: float = param(0.08, "Box corner noise as a fraction of the box size", ge=0, le=1, step=0.01)
    turn_threshold: float = param(1.0, "Camera turn rate above which false motion boxes appear (the real motion "
                                       "detector gives almost none below it)", ge=0, le=20, unit="rad/s", step=0.05)
    false_alarms: float = param(1.0, "Mean false motion boxes per frame per rad/s of turn above the threshold "
                                     "(Poisson)", ge=0, le=50, step=0.1)
    min_area: float = param(0.003, "Smallest visible area (fraction of the image) of a moving object that "
                                   "gives a motion box", ge=0, le=1, step=0.0005)
    seed: int = param(0, "Seed of the simulated motion detector's randomness", ge=0, le=2**31 - 1, step=1,
                      rebuild=True)
    parallax_px: float = param(2.5, "parallax: residual image motion (after the best homography, taken for the "
                                    "plane at the median depth) above which a pixel looks moving", ge=0.1, le=50,
                               unit="px/frame", step=0.1)
    parallax_rate: float = param(0.48, "parallax: false alarms per frame per image fraction of a region moving by "
                                      "parallax (each region fires with probability 1 - exp(-rate x fraction))",
                                 ge=0, le=100, step=0.1)
    parallax_min_area: float = param(0.01, "parallax: smallest region (fraction of the image) that can give a "
                                           "false alarm", ge=0, le=1, step=0.005)


def _default_warehouse_classes() -> dict[str, list[list[float]]]:
    # Typical (visible width, height) in metres per class. Several entries per class cover the
    # views an AGV gets (a pallet seen along its 1.2 m or its 0.8 m side). Edit freely.
    return {
        "pallet": [[1.2, 0.144], [0.8, 0.144], [1.2, 0.8], [0.8, 0.8]],
        "rack": [[2.7, 3.0], [1.8, 3.0], [2.7, 2.0], [1.1, 3.0], [1.1, 2.5]],  # front and end views
        "gate": [[3.5, 3.5], [4.0, 4.0], [3.0, 3.0]],
        "forklift": [[1.2, 2.1], [2.5, 2.1], [1.8, 2.1]],
        "person": [[0.5, 1.75], [0.4, 1.6], [0.6, 1.85]],
        "cardboard box": [[0.4, 0.3], [0.6, 0.4], [0.5, 0.5]],
    }


class WarehouseConfig(Section):
    """Geometric contour detector (logistics paper, sections "Ground plane" to "Object retrieval").

    Paper values: theta_hfov 1.012 rad (here taken from the intrinsics), rho_max 5 m, w 4,
    lambda_ds 0.09 m, mu_r 0 m, mu_h 3.36 px, mu_w,min 3.36 px; the rest of their parameter list
    is cut off in the text, so sigma_*, gamma_* and the retrieval threshold are our own choices.
    """

    max_range: float = param(5.0, "rho_max: points farther than this are ignored (paper 5 m)", ge=0.1, le=50.0,
                             unit="m", step=0.1)
    offset: int = param(4, "w in eq. 4: offset of the shifted range difference (paper 4)", ge=1, le=64,
                        unit="cones", step=1)
    lambda_ds: float = param(0.09, "lambda_ds in eqs. 5-6: range jump that marks an object boundary (paper 0.09 m)",
                             ge=0.0, le=5.0, unit="m", step=0.01)
    min_step: float = param(0.045, "A peak run makes a boundary only if s jumps by this between two adjacent "
                                   "cones in it (ours: keeps slanted faces whole)", ge=0.0, le=5.0, unit="m",
                            step=0.005)
    teach_in_frames: int = param(5, "Frames of the ground-plane teach-in (RANSAC on each, best kept)", ge=1,
                                 le=1000, unit="frames", step=1, rebuild=True)
    ground_distance: float = param(0.04, "RANSAC inlier distance; points nearer the plane are ground", ge=0.001,
                                   le=1.0, unit="m", step=0.005)
    ground_min_fraction: float = param(0.05, "Validity check: smallest fraction of valid pixels on the ground "
                                             "plane for the plane to count as valid in a frame", ge=0.0, le=1.0,
                                       step=0.01)
    ground_max_tilt: float = param(35.0, "Largest angle between a plane's normal and the camera's up (-y) for "
                                         "it to be taken as the ground", ge=0.0, le=90.0, unit="deg", step=1.0)
    reteach_after: int = param(30, "Consecutive invalid frames after which the teach-in is repeated (0 = never)",
                               ge=0, le=100000, unit="frames", step=1)
    min_height: float = param(0.05, "Points lower than this over the ground are left out of the scans",
                              ge=0.0, le=2.0, unit="m", step=0.01)
    row_stride: int = param(4, "Use every n-th image row (all columns are kept, so every cone keeps points)",
                            ge=1, le=32, unit="rows", step=1)
    height_band: float = param(0.3, "Points of a cone within this range behind its contour point give its height",
                               ge=0.0, le=5.0, unit="m", step=0.05)
    min_cones: int = param(4, "Segments spanning fewer cones are dropped", ge=1, le=10000, unit="cones", step=1)
    min_width: float = param(0.1, "Segments narrower than this are dropped", ge=0.0, le=10.0, unit="m", step=0.01)
    sigma_r: float = param(5.0, "sigma_r of eq. 13 (range uncertainty scale)", ge=0.1, le=100.0, unit="m", step=0.1)
    mu_r: float = param(0.0, "mu_r of eq. 13 (paper 0 m)", ge=0.0, le=50.0, unit="m", step=0.1)
    gamma_x: float = param(24.0, "gamma_x,min (and width - gamma_x,max) of eq. 11: border zone of the width weight",
                           ge=0.0, le=1000.0, unit="px", step=1.0)
    mu_w: float = param(3.36, "mu_w,min (and width - mu_w,max) of eq. 11 (paper 3.36 px)", ge=0.0, le=1000.0,
                        unit="px", step=0.01)
    sigma_w: float = param(12.0, "sigma_w of eq. 11", ge=0.1, le=1000.0, unit="px", step=1.0)
    gamma_y: float = param(24.0, "gamma_y,min of eq. 12: top border zone of the height weight", ge=0.0,
                           le=1000.0, unit="px", step=1.0)
    mu_h: float = param(3.36, "mu_h of eq. 12 (paper 3.36 px)", ge=0.0, le=1000.0, unit="px", step=0.01)
    sigma_h: float = param(12.0, "sigma_h of eq. 12", ge=0.1, le=1000.0, unit="px", step=1.0)
    max_distance: float = param(2.0, "Proposals whose Mahalanobis distance (eq. 14) to the nearest class entry "
                                     "exceeds this are 'unknown'", ge=0.0, le=100.0, step=0.1)
    censor_borders: bool = Field(True, description="A width/height cut by the image border is a lower bound: "
                                                   "larger class entries match it (ours; the paper only widens "
                                                   "the covariance there)")
    border_px: float = param(2.0, "A segment whose ROI comes this close to the image border is cut by it",
                             ge=0.0, le=100.0, unit="px", step=1.0)
    emit_unknown: bool = Field(False, description="Also output 'unknown' proposals as detections")
    appearance_iou: float = param(0.5, "A CNN box overlapping a geometric ROI by this IoU lends it its class",
                                  ge=0.0, le=1.0, step=0.01)
    appearance_sources: list[str] = Field(
        default_factory=lambda: ["yolox", "sim"],
        description="Detectors whose boxes stand in for the paper's CNN+SVM appearance check")
    classes: dict[str, list[list[float]]] = Field(
        default_factory=_default_warehouse_classes,
        description="Class dimension table: class name -> list of [width m, height m] entries",
        json_schema_extra={"rebuild": True})


class DetectorsConfig(Section):
    yolox: YoloxConfig = Field(default_factory=YoloxConfig)
    motion: MotionConfig = Field(default_factory=MotionConfig)
    sim: SimDetectorConfig = Field(default_factory=SimDetectorConfig)
    sim_motion: SimMotionConfig = Field(default_factory=SimMotionConfig)
    warehouse: WarehouseConfig = Field(default_factory=WarehouseConfig)


class FusionConfig(Section):
    iou_threshold: float = param(0.3, "Smallest IoU of a motion box with a CNN box for them to be fused",
                                 ge=0.0, le=1.0, step=0.01)
    conf_type: Literal["avg", "max", "box_and_model_avg", "absent_model_aware_avg"] = Field(
        "avg", description="WBF rule for the fused score")
    cnn_weight: float = param(1.0, "WBF weight of the semantic (CNN) detector's boxes", ge=0.0, le=10.0, step=0.1)
    motion_weight: float = param(1.0, "WBF weight of the motion detector's boxes", ge=0.0, le=10.0, step=0.1)
    dynamic_classes: list[str] = Field(
        default_factory=lambda: ["person", "dog", "cat", "horse", "bicycle", "car", "motorcycle"],
        description="Classes that are dynamic by nature: treated as possibly dynamic even without motion")

    @field_validator("dynamic_classes")
    @classmethod
    def _known_classes(cls, v: list[str]) -> list[str]:
        from .classes import CLASS_NAMES

        bad = [n for n in v if n not in CLASS_NAMES]
        if bad:
            raise ValueError(f"unknown class names {bad}")
        return v


class TrackingConfig(Section):
    max_age: int = param(1, "Frames a SORT track survives without a matching detection", ge=0, le=100, step=1)
    min_hits: int = param(3, "Consecutive hits before a SORT track is confirmed", ge=0, le=100, step=1)
    iou_threshold: float = param(0.3, "Smallest IoU to associate a detection with a track", ge=0.0, le=1.0,
                                 step=0.01)


class SegmentationConfig(Section):
    voxel_size: float = param(0.05, "Voxel grid leaf size for down-sampling (paper 0.05 m)", ge=0.005, le=1.0,
                              unit="m", step=0.005)
    cluster_tolerance: float = param(0.1, "Euclidean clustering distance (single linkage, strict <)",
                                     ge=0.005, le=2.0, unit="m", step=0.005)
    min_cluster_size: int = param(3, "Smallest cluster kept", ge=1, le=100000, unit="points", step=1)
    max_cluster_size: int = param(100000, "Largest cluster kept", ge=1, le=10**7, unit="points", step=100)
    score_weight: float = param(0.75, "w in eq. 1: weight of cluster size against closeness to the box centre",
                                ge=0.0, le=1.0, step=0.01)
    max_range: float = param(5.0, "Detections whose object is farther than this are dropped (paper 5 m)",
                             ge=0.1, le=50.0, unit="m", step=0.1)
    range_margin: float = param(0.5, "A kept detection's points are taken up to max_range plus this, so an object "
                                     "whose centre is in range is not cut at the range sphere (0 = the paper's cut)",
                                ge=0.0, le=10.0, unit="m", step=0.1)
    max_box_pixels: int = param(8192, "Large boxes are sampled on a pixel grid to about this many depth pixels "
                                      "(0 = every pixel, as the paper)", ge=0, le=10**7, unit="px", step=256)
    working_width: int = param(640, "Boxes are sampled every round(image width / this) pixels at least, so a wider "
                                    "image costs what one this wide does (0 = every pixel)", ge=0, le=10000,
                               unit="px", step=32)
    far_fraction: float = param(0.5, "A detection is dropped as beyond max_range when more than this fraction of its "
                                     "box's valid depth is (1 = only when all of it is)", ge=0.0, le=1.0, step=0.05)
    center_window: float = param(0.1, "Window around the 2D box centre, as a fraction of the box size, "
                                      "whose points give the box's 3D centre", ge=0.01, le=1.0, step=0.01)
    ground_removal: bool = Field(True, description="Remove the supporting (floor) plane, fitted once per frame by "
                                                   "RANSAC, from every box before clustering (not in the paper: floor "
                                                   "pixels in a box link to the legs and win eq. 1 on size)")
    ground_axis: Literal["camera", "+x", "-x", "+y", "-y", "+z", "-z"] = Field(
        "camera", description="Which way is up for the floor plane: 'camera' = the camera's image-up axis (any world "
                              "frame; the camera must be roughly upright), or the world axis that points up when the "
                              "recording's world frame is gravity-aligned (simulator: +z)")
    ground_max_tilt: float = param(35.0, "Largest angle between the floor plane's normal and the up direction",
                                   ge=0.0, le=90.0, unit="deg", step=1.0)
    ground_distance: float = param(0.04, "Floor plane inlier distance; points this close to the floor (or below) "
                                         "are removed", ge=0.001, le=0.5, unit="m", step=0.005)
    ground_min_fraction: float = param(0.1, "Smallest fraction of the frame's depth samples on the floor plane for "
                                            "it to be used (below, RANSAC also finds bands across two planes)",
                                       ge=0.0, le=1.0, step=0.01)
    floor_jump: float = param(0.3, "A frame's floor plane this much above the floor seen so far is a table top or a "
                                   "counter: the known floor is used instead (needs poses)", ge=0.01, le=5.0,
                              unit="m", step=0.05)
    floor_max_turn: float = param(3.0, "A frame's floor plane tilted more than this from the floor seen so far is not "
                                       "used (needs poses)", ge=0.1, le=90.0, unit="deg", step=0.5)
    floor_reset: int = param(5, "This many fits in a row that agree with each other but are refused for their tilt "
                                "replace the floor seen so far", ge=1, le=1000, unit="frames", step=1)
    context_margin: float = param(0.1, "Context ring: the box is grown by this fraction of its size on each side "
                                       "and the ring's points clustered too, to see which clusters carry on past the "
                                       "box (0 = off, the paper)", ge=0.0, le=1.0, step=0.01)
    context_min_px: float = param(4.0, "Smallest width of the context ring", ge=1.0, le=100.0, unit="px", step=1.0)
    continuation_penalty: float = param(0.3, "Subtracted from eq. 1's score of a cluster that carries on past the box "
                                             "as far as the background does (scaled by how far it does)",
                                        ge=0.0, le=2.0, step=0.05)
    split_touching: bool = Field(True, description="Two objects linked into one cluster (chairs side by side, a plant "
                                                  "beside a couch): where two detections' boxes overlap, each "
                                                  "segment's points there go to the segment whose points outside the "
                                                  "overlap reach them first along the cloud; runs before exclusive "
                                                  "(not in the paper)")
    exclusive: bool = Field(True, description="One cluster, one object: when two detections (boxes not nearly "
                                              "equal) chose the same cluster, the one whose box fits it best keeps it "
                                              "and the other is dropped (not in the paper)")
    same_box_iou: float = param(0.7, "exclusive: two detections whose boxes overlap by more than this IoU are one "
                                     "object under two classes and do not compete for a cluster",
                                ge=0.0, le=1.0, step=0.05)
    trim_above_top: bool = Field(True, description="Remove from a table's segment what stands on its top "
                                                    "(classes.TOP_CLASSES; not in the paper)")
    top_min_height: float = param(0.3, "trim_above_top: a table's top is the most populated height band higher than "
                                       "this above the floor", ge=0.0, le=3.0, unit="m", step=0.05)
    top_band: float = param(0.02, "trim_above_top: height band width in which the top is looked for",
                            ge=0.005, le=0.5, unit="m", step=0.005)
    size_prior: bool = Field(False, description="Pass over clusters longer than the detected class can be "
                                                "(classes.MAX_EXTENT) when another cluster fits (not in the paper: "
                                                "a table top wins eq. 1 in the box of a chair behind it)")
    size_prior_scale: float = param(1.0, "size_prior: the class limits are multiplied by this", ge=0.1, le=10.0,
                                    step=0.05)


class AssociationConfig(Section):
    max_distance: float = param(1.0, "Largest distance between a detection and a map object to associate "
                                     "(paper 1.0 m)", ge=0.0, le=10.0, unit="m", step=0.05)
    min_iou: float = param(0.01, "Smallest 3D IoU of sizes to associate by class (paper 0.01)",
                           ge=0.0, le=1.0, step=0.01)
    expectation_range: float = param(5.0, "Objects farther than this from the camera are not expected to be seen",
                                     ge=0.1, le=50.0, unit="m", step=0.1)
    occlusion_margin: float = param(0.3, "An object is occluded (not expected) when the depth at its "
                                         "projection is nearer by more than this", ge=0.0, le=5.0, unit="m",
                                    step=0.05)
    class_rule: Literal["equal", "semantic"] = Field(
        "equal", description="Class compatibility: 'equal' (main paper) or 'semantic' (cosine similarity of class "
                             "distributions >= semantics.min_similarity; for a detector that often confuses classes)")
    min_visible_fraction: float = param(0.5, "An object is not expected when less than this fraction of its "
                                             "projected 3D box lies inside the image (not in the paper)",
                                        ge=0.0, le=1.0, step=0.05)
    min_expected_area: float = param(0.004, "An object is not expected when its projected 3D box covers less "
                                            "than this fraction of the image (too small to be detected; not in "
                                            "the paper)", ge=0.0, le=1.0, step=0.0005)
    track_class_check: bool = Field(True, description="Associate by tracking id only when the classes are "
                                                      "compatible too (paper: id and distance only; SORT's ids "
                                                      "jump between overlapping boxes of different classes)")
    distance_weight: float = param(0.5, "Association score = IoU of sizes - weight * distance / max_distance "
                                        "(paper 0: IoU only; separates neighbouring objects of one class and size)",
                                   ge=0.0, le=10.0, step=0.05)
    explained_by_map: float = param(0.8, "A static detection that associates with nothing starts no new object when "
                                         "this share of its points lies inside the box of a confirmed object of "
                                         "another class that saw half of its voxels before (that object seen through "
                                         "another detector's box; not in the paper; 0 = off)", ge=0.0, le=1.0,
                                    step=0.05)
    overlap_margin: float = param(-1.0, "By class (step 2), a static object and a detection associate only when "
                                        "their 3D boxes, each at its own centre, overlap or come this close (not in "
                                        "the paper, which lets a chair take its neighbour's detection within "
                                        "max_distance); -1 = off",
                                  ge=-1.0, le=5.0, unit="m", step=0.05)
    unsegmented_seen: bool = Field(True, description="An expected object inside the box of a compatible detection "
                                                     "that segmentation dropped is not missed (the detector saw it; "
                                                     "not in the paper)")
    behind_occluder: bool = Field(True, description="A detection left over that is of a confirmed object hidden "
                                                    "behind something nearer (its projected box matches the box, the "
                                                    "depth there is nearer) starts no object (not in the paper)")
    max_points: int = param(1000, "Map-frame points kept per object (voxel-downsampled, then evenly thinned)",
                            ge=0, le=100000, unit="points", step=100)
    box_rule: Literal["evidence", "mean"] = Field(
        "evidence", description="Static objects' box and position: 'mean' = the paper's weighted mean of the "
                                "detections' cluster centres and sizes; 'evidence' = the box of the voxels seen in "
                                "enough of the object's detections, position its centre (not in the paper)")
    evidence_fraction: float = param(0.2, "box_rule 'evidence': a voxel belongs to the object when at least this "
                                          "fraction of the best-seen voxel's detections saw it", ge=0.0, le=1.0,
                                     step=0.05)
    evidence_link: float = param(0.2, "box_rule 'evidence', floor known: the supported voxels' footprints are "
                                      "parted into single-linkage groups at this distance (<=) and the most-seen group "
                                      "is the object (a neighbour that came along in its clusters, or the old place "
                                      "of one that moved, is another group; not for support furniture such as "
                                      "tables); 0 keeps them all", ge=0.0, le=2.0, unit="m", step=0.05)
    max_voxels: int = param(4000, "box_rule 'evidence': voxels counted per object (the least seen are dropped)",
                            ge=10, le=10**6, unit="voxels", step=100)
    merge_duplicates: bool = Field(True, description="Merge two static objects of one class (semantic rule: class "
                                                     "distributions with cosine >= semantics.min_similarity) when each "
                                                     "one's centre lies inside the other's (shrunk) box (not in the "
                                                     "paper, which never joins a duplicate again)")
    duplicate_shrink: float = param(1.0, "merge_duplicates: the boxes are scaled by this before the containment test",
                                    ge=0.0, le=2.0, step=0.05)
    duplicate_inside: float = param(0.5, "merge_duplicates: two static objects of one class are also one when the "
                                         "smaller one's box lies this much (share of its volume) inside the other's "
                                         "(a piece of an object mapped again beside it); never when the "
                                         "over-segmentation merge has seen them apart; 0 = off", ge=0.0, le=1.0,
                                    step=0.05)
    explained_fit: float = param(0.6, "explained_by_map: applies to segments filling their detection's box less than "
                                      "this (Segment.box_fit, IoU with the box)", ge=0.0, le=1.0, step=0.05)
    explained_seen: float = param(0.5, "explained_by_map: smallest share of the segment's voxels the other object "
                                       "saw before", ge=0.0, le=1.0, step=0.05)
    hidden_iou: float = param(0.3, "behind_occluder: smallest 2D IoU of the detection's box with the hidden object's "
                                   "projected box", ge=0.0, le=1.0, step=0.05)
    hidden_range: float = param(2.0, "behind_occluder: hidden objects are looked for up to this x expectation_range",
                                ge=0.0, le=10.0, step=0.1)
    back_in_place: float = param(0.5, "A dynamic object seen static again keeps its voxel evidence when at least "
                                      "this share of the detection's voxels were seen by it (not in the paper)",
                                 ge=0.0, le=1.0, step=0.05)
    unsegmented_depth_margin: float = param(0.1, "unsegmented_seen: the depth seen at the object's centre may lie at "
                                                 "most this far behind it (farther: the place is empty, still a miss)",
                                            ge=0.0, le=5.0, unit="m", step=0.05)
    depth_window: int = param(2, "Half-width of the window whose valid depth median is read at an object's projected "
                                 "centre (expectation's occlusion test, behind_occluder)", ge=0, le=20, unit="px",
                              step=1)


class PersistenceConfig(Section):
    static_rate: float = param(0.001, "Exponential survival prior rate of static objects (paper 0.001)",
                               ge=0.0, le=100.0, unit="1/s", step=0.0005)
    dynamic_rate: float = param(1.5, "Exponential survival prior rate of dynamic objects (paper 1.5)",
                                ge=0.0, le=100.0, unit="1/s", step=0.05)
    prior: Literal["exponential", "log_uniform"] = Field(
        "exponential", description="Survival prior: exponential (paper) or log-uniform general purpose")
    p_false_alarm: float = param(0.3, "P_F: probability of a detection when the object is absent (paper 0.3)",
                                 ge=0.0, le=1.0, step=0.01)
    p_miss: float = param(0.6, "P_M: probability of missing a present object (paper 0.6)", ge=0.0, le=1.0,
                          step=0.01)
    p_miss_empty: float = param(0.3, "P_M of a miss where the depth image shows the space behind empty_fraction of "
                                     "a static object's points off the floor: the place is empty (not in the paper; "
                                     "= p_miss turns it off)",
                                ge=0.0, le=1.0, step=0.01)
    empty_fraction: float = param(0.8, "p_miss_empty: share of the object's points in view that must see depth "
                                       "beyond them by empty_margin", ge=0.0, le=1.0, step=0.05)
    empty_margin: float = param(0.15, "p_miss_empty / presence_fraction: depth farther than a point by more than "
                                      "this sees the space behind it, nearer within it its surface", ge=0.0, le=2.0,
                                unit="m", step=0.05)
    empty_min_points: int = param(10, "p_miss_empty / presence_fraction: fewest points in view (and on their "
                                      "surface, for presence) the depth must say something about", ge=1, le=10000,
                                  unit="points", step=1)
    empty_floor: float = param(0.1, "p_miss_empty / presence_fraction: points within this of the floor are left "
                                    "out (the floor under a removed object still shows)", ge=0.0, le=1.0, unit="m",
                               step=0.05)
    presence_fraction: float = param(0.5, "A confirmed static object missed by the detector while at least this "
                                          "fraction of its stored points in view that the depth image shows either on "
                                          "their surface or with the space behind them are on their surface is not missed (the detector failed, not the object; not in the "
                                          "paper); 0 = off", ge=0.0, le=1.0, step=0.05)
    presence_min_rate: float = param(0.1, "presence_fraction applies to objects detected in at least this fraction "
                                          "of the frames they were expected in (a false detection's surface is in "
                                          "place too, but the detector stops reporting it)", ge=0.0, le=1.0,
                                     step=0.01)
    delete_below: float = param(0.5, "Objects whose persistence probability falls below this are deleted",
                                ge=0.0, le=1.0, step=0.01)
    log_uniform_span: float = param(100.0, "Log-uniform prior: rates range over [rate / span, rate * span]",
                                    ge=1.01, le=1e6, step=1.0)
    confirm_updates: int = param(4, "Associations before a new object is reported in the map (paper 1)", ge=1,
                                 le=100, step=1)
    confirm_updates_dynamic: int = param(1, "Associations before a new dynamic object is reported (paper 1): a "
                                            "false mover is gone within a second by the dynamic prior anyway",
                                         ge=1, le=100, step=1)
    tentative_misses: int = param(2, "An object not yet confirmed is dropped after this many expected misses "
                                     "in a row (not in the paper)", ge=1, le=1000, unit="frames", step=1)


class SemanticsConfig(Section):
    """Nakajima & Saito's class probabilities per object (eq. 4) and over-segmentation merge (eqs. 5-8)."""

    sigma_low: float = param(0.24, "sigma_low (eq. 2): detections whose top score is at most this do not "
                                   "update an object's class probabilities (paper 0.24)", ge=0.0, le=1.0, step=0.01)
    sigma_high: float = param(0.6, "sigma_high (eq. 5): only detections scoring above this vote for merging "
                                   "two map objects (paper 0.6)", ge=0.0, le=1.0, step=0.01)
    sigma_same: float = param(0.9, "sigma_same (eq. 6): fraction of an object's rendered pixels that must lie "
                                   "inside the box for it to count as part of the boxed object (paper 0.9)",
                              ge=0.0, le=1.0, step=0.01)
    sigma_merge: int = param(10, "sigma_merge: frames in which a pair must share a box before it is merged "
                                 "(merge when the count exceeds this; paper 10)", ge=0, le=10000, unit="frames",
                             step=1)
    merge_distance: float = param(
        4.0, "sigma_dist (eq. 8) in voxels of segmentation.voxel_size: the pair's closest stored points must be "
             "nearer than this many voxels. Paper 2 cm = ~2 surfel spacings beyond where its segmentation splits "
             "(touching pieces); ours splits at gaps over cluster_tolerance (0.1 m = 2 voxels), so 2 + 2 = 4 voxels "
             "(20 cm at 5 cm)", ge=0.0, le=40.0, unit="voxels", step=0.1)
    min_similarity: float = param(
        0.25, "association.class_rule = 'semantic': smallest cosine similarity of the object's and the detection's "
              "class distributions for them to be associated", ge=0.0, le=1.0, step=0.01)
    merge_enabled: bool = Field(True, description="Merge map objects that keep appearing inside one detection box "
                                                  "(over-segmentation merge, eqs. 5-8)")
    merge_class_check: bool = Field(
        True, description="Merge only objects whose class distributions are both similar (merge_similarity) to the "
                          "box's: keeps a cup on a table from merging with the table (not in the paper)")
    merge_similarity: float = param(
        0.5, "merge_class_check: smallest cosine similarity of each object's class distribution to the box's for "
              "the pair to be counted", ge=0.0, le=1.0, step=0.01)
    merge_weak_fraction: float = param(
        0.4, "merge_class_check: an object whose class differs from the box's still pairs with a class-similar "
             "object of the box when its Gamma is below this fraction of that object's and their 3D boxes overlap "
             "(merge_weak_iou): the same thing mapped twice, once from a few wrong segmentations (a chair object "
             "made of a table's top); 0 = off", ge=0.0, le=1.0, step=0.05)
    merge_weak_iou: float = param(
        0.3, "merge_weak_fraction: smallest 3D-box IoU of a weak object and the class-similar one it pairs with "
             "(without it the cups and laptops on a table pair with the table); 0 = any overlap",
        ge=0.0, le=1.0, step=0.05)
    merge_weak_inside: float = param(
        0.8, "merge_weak_fraction: a weak object whose 3D box lies this much (share of its volume) inside the box of "
             "a class-similar object also pairs with it, unless that object is support furniture "
             "(classes.SUPPORT_CLASSES: cups stand on tables): the top of a chair's back taken for a plant lies "
             "inside the chair's box but overlaps it little; 0 = off",
        ge=0.0, le=1.0, step=0.05)
    merge_apart: int = param(
        2, "Frames in which two objects were updated by two detections of similar classes (merge_similarity) "
           "whose boxes are apart (less than half of the smaller inside the other) before they are two objects "
           "that are never merged: a near table's box holds the table behind it; 0 = off (not in the paper)",
        ge=0, le=10000, unit="frames", step=1)
    apart_jump: float = param(
        0.5, "merge_apart: a static object whose box moved this far from where its apart counts began stands on "
             "something else now: those counts are forgotten", ge=0.0, le=10.0, unit="m", step=0.05)
    box_margin: float = param(
        0.05, "Eq. 7: a box of B_high is grown by this fraction of its width / height on each side before "
              "counting an object's label pixels inside it (detector boxes are noisy, the label image is coarse; "
              "paper 0, pixel-exact)", ge=0.0, le=0.5, step=0.01)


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


# Config keys of steps removed after the step audit (docs/decisions.md, "Removed after the step
# audit"): a config file naming one warns once and the key is ignored.
RETIRED_KEYS: dict[str, str] = {
    "association.evidence_owner": "removed after the step audit (docs/decisions.md)",
    "association.missed_overlap_margin": "removed after the step audit (docs/decisions.md)",
    "association.in_front_of": "removed after the step audit (docs/decisions.md)",
    "persistence.max_extent_scale": "removed after the step audit (docs/decisions.md)",
    "segmentation.wall_removal": "removed after the step audit (docs/decisions.md)",
    "segmentation.wall_distance": "removed after the step audit (docs/decisions.md)",
    "segmentation.wall_min_fraction": "removed after the step audit (docs/decisions.md)",
    "segmentation.wall_min_width": "removed after the step audit (docs/decisions.md)",
    "segmentation.wall_min_height": "removed after the step audit (docs/decisions.md)",
    "segmentation.floor_standing": "removed after the step audit (docs/decisions.md)",
    "segmentation.min_depth": "removed after the step audit (docs/decisions.md)",
    "segmentation.support_split": "removed after the step audit (docs/decisions.md)",
    "segmentation.support_continuation": "removed after the step audit (docs/decisions.md)",
    "segmentation.support_continuation_floor": "removed after the step audit (docs/decisions.md)",
    "segmentation.support_min_fraction": "removed after the step audit (docs/decisions.md)",
    "segmentation.explained": "removed after the step audit (docs/decisions.md)",
}
_warned_retired: set[str] = set()


def drop_retired(data: Any, source: str = "config") -> Any:
    """``data`` (a config's nested dict) without the ``RETIRED_KEYS``, each warned about once."""
    if not isinstance(data, dict):
        return data
    for dotted, why in RETIRED_KEYS.items():
        section, key = dotted.split(".", 1)
        node = data.get(section)
        if isinstance(node, dict) and key in node:
            del node[key]
            if dotted not in _warned_retired:
                _warned_retired.add(dotted)
                import logging

                logging.getLogger("semmap.config").warning("%s: %s was %s; ignored", source, dotted, why)
    return data


class PipelineConfig(BaseModel):
    """The whole pipeline's parameters, one section per stage."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    detectors: DetectorsConfig = Field(default_factory=DetectorsConfig)
    fusion: FusionConfig = Field(default_factory=FusionConfig)
    tracking: TrackingConfig = Field(default_factory=TrackingConfig)
    segmentation: SegmentationConfig = Field(default_factory=SegmentationConfig)
    association: AssociationConfig = Field(default_factory=AssociationConfig)
    persistence: PersistenceConfig = Field(default_factory=PersistenceConfig)
    layers: LayersConfig = Field(default_factory=LayersConfig)
    semantics: SemanticsConfig = Field(default_factory=SemanticsConfig)
    odometry: OdometryConfig = Field(default_factory=OdometryConfig)

    # ---- files -------------------------------------------------------------------------------
    @classmethod
    def load(cls, path: str | Path) -> "PipelineConfig":
        """Load from a .toml, .yaml/.yml or .json file; unknown keys and bad values are errors."""
        p = Path(path)
        if not p.is_file():
            raise ConfigError(f"{p}: config file not found")
        text = p.read_text(encoding="utf-8")
        try:
            if p.suffix == ".toml":
                data = tomllib.loads(text)
            elif p.suffix in (".yaml", ".yml"):
                import yaml

                data = yaml.safe_load(text) or {}
            elif p.suffix == ".json":
                data = json.loads(text)
            else:
                raise ConfigError(f"{p}: config must be .toml, .yaml, .yml or .json")
        except ConfigError:
            raise
        except Exception as exc:  # parse errors of any of the three formats
            raise ConfigError(f"{p}: cannot parse: {exc}") from None
        try:
            return cls.model_validate(drop_retired(data, str(p)))
        except ValidationError as exc:
            raise ConfigError(f"{p}: invalid config:\n{_format_validation(exc)}") from None

    def save(self, path: str | Path) -> None:
        """Write to .toml, .yaml/.yml or .json (by suffix), atomically."""
        p = Path(path)
        data = self.model_dump(mode="json")
        if p.suffix == ".toml":
            import tomli_w

            text = tomli_w.dumps(data)
        elif p.suffix in (".yaml", ".yml"):
            import yaml

            text = yaml.safe_dump(data, sort_keys=False)
        elif p.suffix == ".json":
            text = json.dumps(data, indent=2)
        else:
            raise ConfigError(f"{p}: config must be .toml, .yaml, .yml or .json")
        from .io_utils import atomic_write_text

        atomic_write_text(p, text)

    def with_value(self, dotted: str, value: Any) -> "PipelineConfig":
        """A copy with one field (``"segmentation.voxel_size"``) set and validated."""
        data = self.model_dump()
        *parents, leaf = dotted.split(".")
        node = data
        for key in parents:
            node = node[key]
        if leaf not in node:
            raise ConfigError(f"unknown config field {dotted!r}")
        node[leaf] = value
        try:
            return type(self).model_validate(data)
        except ValidationError as exc:
            raise ConfigError(f"{dotted} = {value!r}: {_format_validation(exc)}") from None


def _format_validation(exc: ValidationError) -> str:
    return "\n".join(f"  {'.'.join(str(x) for x in e['loc'])}: {e['msg']}" for e in exc.errors())


def rebuild_paths(old: BaseModel, new: BaseModel, prefix: str = "") -> set[str]:
    """Dotted paths of the ``rebuild`` fields whose values differ between two configs."""
    out: set[str] = set()
    for name, info in type(new).model_fields.items():
        a, b = getattr(old, name), getattr(new, name)
        path = f"{prefix}{name}"
        if isinstance(b, BaseModel):
            out |= rebuild_paths(a, b, path + ".")
            continue
        extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
        if extra.get("rebuild") and a != b:
            out.add(path)
    return out
