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

from pydantic import BaseModel, ConfigDict, Field, ValidationError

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


class MotionConfig(Section):
    min_area: float = param(1000.0, "Smallest motion box passed on (paper 1000 px)", ge=0, le=1e6,
                            unit="px", step=50)


class SimDetectorConfig(Section):
    miss_rate: float = param(0.2, "Probability that a visible object is not detected", ge=0, le=1, step=0.01)
    false_positives: float = param(0.3, "Mean false boxes per frame (Poisson)", ge=0, le=20, step=0.05)
    confusion: float = param(0.05, "Probability of reporting a confusable class (chair<->bench, tv<->laptop)",
                             ge=0, le=1, step=0.01)
    jitter: float = param(0.05, "Box corner noise as a fraction of the box size", ge=0, le=1, step=0.01)
    seed: int = param(0, "Seed of the simulated detectors' randomness", ge=0, le=2**31 - 1, step=1, rebuild=True)


class DetectorsConfig(Section):
    yolox: YoloxConfig = Field(default_factory=YoloxConfig)
    motion: MotionConfig = Field(default_factory=MotionConfig)
    sim: SimDetectorConfig = Field(default_factory=SimDetectorConfig)


class FusionConfig(Section):
    iou_threshold: float = param(0.3, "Smallest IoU of a motion box with a CNN box for them to be fused",
                                 ge=0.0, le=1.0, step=0.01)
    conf_type: Literal["avg", "max", "box_and_model_avg", "absent_model_aware_avg"] = Field(
        "avg", description="WBF rule for the fused score")
    dynamic_classes: list[str] = Field(
        default_factory=lambda: ["person", "dog", "cat", "horse", "bicycle", "car", "motorcycle"],
        description="Classes that are dynamic by nature: treated as possibly dynamic even without motion")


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
    center_window: float = param(0.1, "Window around the 2D box centre, as a fraction of the box size, "
                                      "whose points give the box's 3D centre", ge=0.01, le=1.0, step=0.01)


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
        "equal", description="Class compatibility: 'equal' (paper) or 'semantic' (class-distribution similarity)")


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
    delete_below: float = param(0.5, "Objects whose persistence probability falls below this are deleted",
                                ge=0.0, le=1.0, step=0.01)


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
        2.0, "sigma_dist (eq. 8) in voxels of segmentation.voxel_size: the pair's closest stored points must be "
             "nearer than this many voxels (paper 2 cm between surfels ~ 2 surfel spacings; 2 voxels = 10 cm at 5 cm)",
        ge=0.0, le=20.0, unit="voxels", step=0.1)
    min_similarity: float = param(
        0.25, "association.class_rule = 'semantic': smallest cosine similarity of the object's and the detection's "
              "class distributions for them to be associated", ge=0.0, le=1.0, step=0.01)
    merge_enabled: bool = Field(True, description="Merge map objects that keep appearing inside one detection box "
                                                  "(over-segmentation merge, eqs. 5-8)")
    merge_class_check: bool = Field(
        True, description="Merge only objects whose class distributions are both similar (min_similarity) to the "
                          "box's: keeps a cup on a table from merging with the table (not in the paper)")


class PipelineConfig(BaseModel):
    """The whole pipeline's parameters, one section per stage."""

    model_config = ConfigDict(extra="forbid", validate_assignment=True)

    detectors: DetectorsConfig = Field(default_factory=DetectorsConfig)
    fusion: FusionConfig = Field(default_factory=FusionConfig)
    tracking: TrackingConfig = Field(default_factory=TrackingConfig)
    segmentation: SegmentationConfig = Field(default_factory=SegmentationConfig)
    association: AssociationConfig = Field(default_factory=AssociationConfig)
    persistence: PersistenceConfig = Field(default_factory=PersistenceConfig)
    semantics: SemanticsConfig = Field(default_factory=SemanticsConfig)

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
            return cls.model_validate(data)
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
