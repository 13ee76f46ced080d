"""``semmap models fetch NAME`` / ``semmap models list``: the model cache."""
from __future__ import annotations

from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, DownloadColumn, Progress, TransferSpeedColumn
from rich.table import Table

from semmap_app.cli import cli
from semmap_core import models as core_models

models_app = typer.Typer(help="Download and list detector models (cache: $SEMMAP_CACHE or ~/.cache/semmap).",
                         no_args_is_help=True)
cli.add_typer(models_app, name="models", rich_help_panel="Setup")


@models_app.command("fetch")
def fetch(
    name: str = typer.Argument("yolox-nano", help=f"Model to download: {', '.join(core_models.MODELS)}"),
    url: Optional[str] = typer.Option(None, "--url", help="Download from this address instead of the official one "
                                                          "(a mirror); the sha256 is checked all the same"),
    force: bool = typer.Option(False, "--force", help="Download even if a verified copy is cached"),
) -> None:
    """Download a model's official release asset into the cache and verify its sha256."""
    console = Console(stderr=True)
    spec = core_models.spec(name)
    with Progress("[progress.description]{task.description}", BarColumn(), DownloadColumn(),
                  TransferSpeedColumn(), console=console, transient=True) as bar:
        task = bar.add_task(f"{spec.filename}", total=None)

        def progress(done: int, total: int | None) -> None:
            bar.update(task, completed=done, total=total)

        path = core_models.fetch(name, url=url, progress=progress, force=force)
    console.print(f"{name}: {path} (sha256 verified)")


@models_app.command("list")
def list_models() -> None:
    """Known models, where they are cached and whether the cached copy is verified."""
    table = Table(title=f"models (cache {core_models.cache_dir()})")
    for col in ("name", "status", "path", "description"):
        table.add_column(col)
    for row in core_models.list_models():
        table.add_row(row["name"], row["status"], row["path"], row["description"])
    Console().print(table)
