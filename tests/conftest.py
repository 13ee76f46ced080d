"""Shared test settings.

``../shared`` (data, models, oracles) is found through one setting, the SEMMAP_SHARED
environment variable, defaulting to the folder beside the project. Tests that need it use the
``shared`` fixture and skip with a reason when it is absent, except under CI=true, where a
missing shared folder fails the run instead of silently skipping half the suite.
"""
from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("SEMMAP_SHARED", ROOT.parent / "shared"))
IN_CI = os.environ.get("CI", "").lower() == "true"
# Headless Chromium for the browser tests (Debian's package; None: those tests skip) and its flags
# (software rendering, no network of its own).
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
                 "--enable-unsafe-swiftshader", "--disable-background-networking"]


def pytest_sessionstart(session: pytest.Session) -> None:
    if IN_CI and not SHARED.is_dir():
        raise pytest.UsageError(f"CI=true but the shared data folder {SHARED} is missing (set SEMMAP_SHARED)")


@pytest.fixture(scope="session")
def shared() -> Path:
    if not SHARED.is_dir():
        pytest.skip(f"shared data folder {SHARED} not found (set SEMMAP_SHARED)")
    return SHARED


@pytest.fixture(autouse=True)
def _rerun_strict(monkeypatch):
    """Tests never spawn a viewer, and Rerun raises on bad data instead of warning."""
    monkeypatch.setenv("RERUN_STRICT", "1")
    monkeypatch.setenv("SEMMAP_NO_VIEWER", "1")
    yield


def run_main(monkeypatch, capsys, args, columns: int = 500) -> tuple[int, str, str]:
    """``semmap ARGS`` in-process through its console entry point, as a user runs it:
    (exit code, stdout, stderr); ``COLUMNS`` sets rich's wrapping width."""
    from semmap_app.cli import main

    monkeypatch.setattr(sys, "argv", ["semmap", *map(str, args)])
    monkeypatch.setenv("COLUMNS", str(columns))
    with pytest.raises(SystemExit) as exc:
        main()
    out, err = capsys.readouterr()
    code = exc.value.code
    return (0 if code is None else code), out, err
