"""``semmap bench``: print speed and memory figures per area (never asserted in tests)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from semmap_app.benchmarks import ALIASES, areas, machine_reference, run_area
from semmap_app.cli import cli


@cli.command(rich_help_panel="Measure")
def bench(
    names: list[str] = typer.Argument(None, help="Areas to run (default: all). See --list."),
    quick: bool = typer.Option(False, "--quick", help="Few repetitions: checks the benchmark runs, figures are rough"),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Also write the figures to this JSON file"),
    list_areas: bool = typer.Option(False, "--list", help="List the benchmark areas and exit"),
    frames: Optional[int] = typer.Option(None, "--frames", min=10,
                                         help="Frames of the long run (soak: default 10000, quick 150)"),
) -> None:
    """Run benchmarks and print medians, p95s and ratios measured in this one run."""
    console = Console()
    if list_areas:
        for a in areas():
            console.print(a)
        return
    chosen = [ALIASES.get(n, n) for n in names] if names else areas()
    unknown = [n for n in chosen if n not in areas()]
    if unknown:
        raise typer.BadParameter(f"unknown benchmark area(s) {unknown}; known: {areas()}")
    table = Table(title="semmap bench" + (" (quick)" if quick else ""))
    for col in ("area", "figure", "value", "unit", "note"):
        table.add_column(col)
    figures = [machine_reference("before")]
    for area in chosen:
        with console.status(f"benchmark {area} ..."):
            figs = run_area(area, quick, frames=frames)
        figures.extend(figs)
    figures.append(machine_reference("after"))
    for f in figures:
        table.add_row(f.area, f.name, f"{f.value:.4g}", f.unit, f.note)
    console.print(table)
    if json_out:
        json_out.write_text(json.dumps([f.__dict__ for f in figures], indent=2))
