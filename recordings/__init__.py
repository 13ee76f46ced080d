"""Recordings a user can run with no download (the simulator's scenes) and a catalogue of public
recordings (TUM RGB-D dynamic sequences, 7-Scenes) that can be fetched by name."""
from __future__ import annotations

import sys
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DEFAULT = "sim://office"
_CATALOGUE = Path(__file__).with_name("catalogue.toml")


def catalogue() -> dict[str, dict[str, dict]]:
    """Groups ("builtin", "tum", "sevenscenes") of named recordings."""
    return tomllib.loads(_CATALOGUE.read_text(encoding="utf-8"))


def lookup(name: str) -> dict:
    """One entry by its name (e.g. "fr3_walking_xyz", "office"); KeyError lists the names."""
    for group in catalogue().values():
        if name in group:
            return group[name]
    names = sorted(n for g in catalogue().values() for n in g)
    raise KeyError(f"unknown recording {name!r}; known: {', '.join(names)}")
