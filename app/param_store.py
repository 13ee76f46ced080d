"""A thread-safe holder of the pipeline config that the tuning panel writes and the runner reads.

The panel's callbacks run on viser's thread pool; the runner reads one consistent snapshot per
frame. Configs are replaced, never mutated: ``set`` validates a copy with the new value and
swaps it in under the lock, so a frame that already took its snapshot never sees a half change.
"""
from __future__ import annotations

import threading
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel

from semmap_core.config import PipelineConfig
from semmap_core.errors import ConfigError


@dataclass(frozen=True)
class Change:
    path: str  # dotted field path, e.g. "segmentation.voxel_size"
    old: Any
    new: Any
    version: int


class ParamStore:
    def __init__(self, config: PipelineConfig | None = None):
        self._lock = threading.Lock()
        self._config = config or PipelineConfig()
        self._version = 0
        self._pending: list[Change] = []

    def snapshot(self) -> tuple[int, PipelineConfig]:
        """The current config and its version; the caller must not mutate it."""
        with self._lock:
            return self._version, self._config

    @property
    def config(self) -> PipelineConfig:
        return self.snapshot()[1]

    def get(self, path: str) -> Any:
        return value_at(self.config, path)

    def set(self, path: str, value: Any) -> Change | None:
        """Validate and apply one field; raises ConfigError (and changes nothing) if invalid."""
        with self._lock:
            old = value_at(self._config, path)
            if old == value:
                return None
            new_config = self._config.with_value(path, value)
            self._version += 1
            self._config = new_config
            change = Change(path, old, value_at(new_config, path), self._version)
            self._pending.append(change)
            return change

    def replace(self, config: PipelineConfig) -> list[Change]:
        """Swap in a whole config (a loaded file); records one change per differing field."""
        with self._lock:
            changes = []
            for path, old in leaf_values(self._config):
                new = value_at(config, path)
                if new != old:
                    changes.append((path, old, new))
            if changes:
                self._version += 1
                self._config = config
            recs = [Change(p, o, n, self._version) for p, o, n in changes]
            self._pending.extend(recs)
            return recs

    def take_changes(self) -> list[Change]:
        """Changes since the previous call (the runner logs them with the frame they apply to)."""
        with self._lock:
            out, self._pending = self._pending, []
            return out


def value_at(config: BaseModel, path: str) -> Any:
    """The value of a dotted field path (``"segmentation.voxel_size"``); ConfigError naming an unknown one."""
    node: Any = config
    for key in path.split("."):
        if not isinstance(node, BaseModel) or key not in type(node).model_fields:
            raise ConfigError(f"unknown config field {path!r}")
        node = getattr(node, key)
    return node


def leaf_values(model: BaseModel, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """(dotted path, value) of every leaf field of a nested config."""
    for name in type(model).model_fields:
        value = getattr(model, name)
        path = f"{prefix}{name}"
        if isinstance(value, BaseModel):
            yield from leaf_values(value, path + ".")
        else:
            yield path, value
