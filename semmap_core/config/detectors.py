"""Config sections of the detectors (YOLOX, motion, simulated, warehouse) and of their fusion."""
from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator

from ._fields import Section, param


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
    from ..classes import CLASS_NAMES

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
        from ..classes import CLASS_NAMES

        bad = [n for n in v if n not in CLASS_NAMES]
        if bad:
            raise ValueError(f"unknown class names {bad}")
        return v
