"""The field helper and base class every config section is built from."""
from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field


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
