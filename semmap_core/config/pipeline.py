"""``PipelineConfig`` (one section per stage), its files, and the retired keys."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from ..errors import ConfigError
from .detectors import DetectorsConfig, FusionConfig
from .layers import LayersConfig, OdometryConfig
from .mapping import AssociationConfig, PersistenceConfig, SegmentationConfig, SemanticsConfig, TrackingConfig

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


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
        from ..io_utils import atomic_write_text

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
