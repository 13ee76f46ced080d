"""``semmap info RECORDING [--json]``: what a recording holds, without running the pipeline."""
from __future__ import annotations

import json
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from semmap_app import source_options as so
from semmap_app.cli import cli
from semmap_core.recording import open_source


def _fmt(value: object) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    if isinstance(value, dict):
        return ", ".join(f"{k}={_fmt(v)}" for k, v in value.items())
    if isinstance(value, (list, tuple)):
        return "\n".join(_fmt(v) for v in value) if value else "-"
    return "-" if value is None else str(value)


@cli.command(rich_help_panel="Recordings")
def info(
    recording: str = typer.Argument(..., help="Recording path or URI (folder, manifest.toml, .bag, .db3, "
                                              "realsense://[serial], sim://...)"),
    as_json: bool = typer.Option(False, "--json", help="Print the information as JSON"),
    color_topic: Optional[str] = so.color_topic_option(),
    depth_topic: Optional[str] = so.depth_topic_option(),
    info_topic: Optional[str] = so.info_topic_option(),
    pose_frame: Optional[str] = so.pose_frame_option(),
) -> None:
    """Frames, resolution, frame rate, duration, intrinsics, depth range, poses and streams."""
    with open_source(recording, poses="recording",
                     **so.source_options(color_topic, depth_topic, info_topic, pose_frame)) as src:
        data = src.info()
        if not data.get("poses"):
            data["pose_source"] = "none in the recording: semmap runs RGB-D odometry"
        data["skipped"] = [s.__dict__ for s in src.skipped]
    if as_json:
        typer.echo(json.dumps(data, indent=2, default=str))
        return
    table = Table(title=f"semmap info: {recording}", show_header=False)
    table.add_column("key", style="bold")
    table.add_column("value")
    for key, value in data.items():
        if key == "skipped":
            value = [f"frame {s['frame']} ({s['path']}): {s['reason']}" for s in value]
        table.add_row(key, _fmt(value))
    Console().print(table)
