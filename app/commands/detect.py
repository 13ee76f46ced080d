"""``semmap detect IMAGE_OR_RECORDING``: run detectors (and their fusion) alone, to debug them."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from semmap_app.cli import cli
from semmap_core.config import PipelineConfig
from semmap_core.errors import RecordingError
from semmap_core.frame import Detection, Frame, Intrinsics

IMAGE_SUFFIXES = {".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".webp"}


def _image_frame(path: Path) -> Frame:
    import cv2

    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise RecordingError(path, "cannot decode the image")
    rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
    h, w = rgb.shape[:2]
    # Detectors only read the colour image: no depth, a nominal pinhole.
    return Frame(0, 0.0, rgb, np.zeros((h, w), np.float32), Intrinsics(w, h, float(w), float(w), w / 2, h / 2))


def _frames(target: str, limit: int):
    p = Path(target)
    if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES:
        yield _image_frame(p)
        return
    from semmap_core.recording import open_source

    with open_source(target, poses="recording") as src:
        for n, frame in enumerate(src):
            if limit and n >= limit:
                break
            yield frame


def _as_dict(d: Detection) -> dict:
    return {"class": d.class_name, "class_id": d.class_id, "score": round(float(d.score), 4),
            "box": [round(float(v), 1) for v in d.box], "source": d.source, "dynamic": bool(d.dynamic)}


@cli.command(rich_help_panel="Debug")
def detect(
    target: str = typer.Argument(..., metavar="IMAGE_OR_RECORDING",
                                 help="An image file, or any recording semmap reads (folder, .bag, sim://...)"),
    detectors: str = typer.Option("yolox,motion", "--detectors", "-d",
                                  help="Comma-separated detectors: yolox, motion, sim, sim-motion, warehouse"),
    model: Optional[Path] = typer.Option(None, "--model", help="ONNX model for yolox (default: the user cache)"),
    config: Optional[Path] = typer.Option(None, "--config", "-c", help="Pipeline config file (TOML/YAML/JSON)"),
    frames: int = typer.Option(0, "--frames", "-n", help="Stop after this many frames (0 = all)", min=0),
    as_json: bool = typer.Option(False, "--json", help="One JSON object per frame instead of tables"),
) -> None:
    """Print each frame's detections per detector and the fused result.

    The motion detector needs a sequence: on a single image it reports nothing.
    """
    from semmap_core.detectors import DetectorSet, build_detectors
    from semmap_core.fusion import fuse

    cfg = PipelineConfig.load(config) if config else PipelineConfig()
    if model is not None:
        cfg = cfg.with_value("detectors.yolox.model", str(model))
    dset = DetectorSet(build_detectors(detectors, cfg))
    console = Console()
    try:
        for frame in _frames(target, frames):
            by_name, ms = dset.detect(frame)
            fused = fuse(by_name, cfg.fusion)
            if as_json:
                typer.echo(json.dumps({
                    "frame": frame.index, "time": frame.timestamp,
                    "detections": {k: [_as_dict(d) for d in v] for k, v in by_name.items()},
                    "fused": [_as_dict(d) for d in fused], "ms": {k: round(v, 2) for k, v in ms.items()}}))
                continue
            table = Table(title=f"frame {frame.index}  t={frame.timestamp:.3f} s  "
                                + "  ".join(f"{k} {v:.1f} ms" for k, v in ms.items()))
            # detector rows first, then the fusion's output ("=> fused" for fused clusters)
            for col in ("from", "class", "score", "box x1 y1 x2 y2", "dynamic"):
                table.add_column(col)
            rows = [(k, d) for k, v in by_name.items() for d in v] + [(f"=> {d.source}", d) for d in fused]
            for name, d in rows:
                table.add_row(name, d.class_name, f"{d.score:.3f}", " ".join(f"{v:.1f}" for v in d.box),
                              "yes" if d.dynamic else "")
            if not rows:
                table.add_row("-", "(nothing detected)", "", "", "")
            console.print(table)
    finally:
        dset.close()
