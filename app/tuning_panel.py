"""The viser tuning panel, generated from the config model.

One folder per config section (nested sections become nested folders) and one control per
field, with the field's bounds, step and unit and its description as hint: a new config field
appears here with no panel code. Bounded fields become sliders (or number inputs when the range
is too wide for a slider), Literals dropdowns, bools checkboxes, str and list[str] text boxes.
Every control writes through ``ParamStore.set`` (validated, atomic); a refused value is reverted
and the reason shown in the panel's status line.
"""
from __future__ import annotations

import logging
import math
import typing
from pathlib import Path
from typing import Any

import viser
from annotated_types import Ge, Gt, Le, Lt
from pydantic import BaseModel

from semmap_core.config import PipelineConfig
from semmap_core.errors import SemmapError

from .param_store import ParamStore
from .playback import PlaybackControl

log = logging.getLogger("semmap.panel")

# A slider needs a range a hand can move through; wider ranges get a number input.
_MAX_SLIDER_STEPS = 5000


class _RefusedConnections(logging.Filter):
    """websockets logs a full traceback at ERROR for every connection that is not a WebSocket
    handshake (port scanners, half-open sockets, plain HTTP probes); the panel survives them, so
    each becomes one debug line of ``semmap.panel`` instead."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        if exc is None or record.levelno < logging.WARNING or not _is_network_noise(exc):
            return True
        cause = exc.__cause__ or exc.__context__
        log.debug("tuning panel: refused a connection: %s%s", exc, f" ({cause})" if cause else "")
        return False


def _is_network_noise(exc: BaseException) -> bool:
    try:
        from websockets.exceptions import InvalidHandshake, InvalidMessage
    except ImportError:  # pragma: no cover - viser always brings websockets
        InvalidHandshake = InvalidMessage = ()  # type: ignore[assignment]
    return isinstance(exc, (InvalidHandshake, InvalidMessage, EOFError, ConnectionError, TimeoutError))


_REFUSED = _RefusedConnections()


def field_spec(info) -> dict[str, Any]:
    """Bounds, step, unit, hint and kind of one pydantic field."""
    lo = hi = None
    for m in info.metadata:
        if isinstance(m, (Ge, Gt)):
            lo = float(getattr(m, "ge", getattr(m, "gt", None)))
        if isinstance(m, (Le, Lt)):
            hi = float(getattr(m, "le", getattr(m, "lt", None)))
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    ann = info.annotation
    if typing.get_origin(ann) is typing.Literal:
        kind = "choice"
    elif ann is bool:
        kind = "bool"
    elif ann is int:
        kind = "int"
    elif ann is float:
        kind = "float"
    elif typing.get_origin(ann) is list:
        kind = "list"
    else:
        kind = "text"
    return {"kind": kind, "min": lo, "max": hi, "step": extra.get("step"), "unit": extra.get("unit", ""),
            "hint": info.description or "", "choices": typing.get_args(ann) if kind == "choice" else (),
            "rebuild": bool(extra.get("rebuild"))}


def iter_fields(model_cls: type[BaseModel], prefix: str = ""):
    """(dotted path, field info, is_section) in declaration order, sections before their fields."""
    for name, info in model_cls.model_fields.items():
        ann = info.annotation
        path = f"{prefix}{name}"
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            yield path, info, True
            yield from iter_fields(ann, path + ".")
        else:
            yield path, info, False


class TuningPanel:
    """Installs the generated controls and the playback controls into a viser server."""

    def __init__(self, store: ParamStore, control: PlaybackControl | None = None, *,
                 host: str = "127.0.0.1", port: int = 8080, save_path: str | Path = "semmap-tuned.toml",
                 server: viser.ViserServer | None = None):
        self.store = store
        self.control = control
        ws_log = logging.getLogger("websockets.server")
        if _REFUSED not in ws_log.filters:
            ws_log.addFilter(_REFUSED)
        self.server = server or viser.ViserServer(host=host, port=port, label="semmap tuning", verbose=False)
        self.handles: dict[str, Any] = {}
        self._reverting = False
        gui = self.server.gui
        self.status = gui.add_markdown("**semmap** — waiting for the first frame")
        self.message = gui.add_markdown("")
        if control is not None:
            self._add_playback(control)
        self._add_config_controls()
        self._add_files(Path(save_path))

    @property
    def port(self) -> int:
        return self.server.get_port()

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    # ---- generated config controls -----------------------------------------------------------
    def _add_config_controls(self) -> None:
        gui = self.server.gui
        folders: dict[str, Any] = {}
        for path, info, is_section in iter_fields(PipelineConfig):
            parent = path.rpartition(".")[0]
            if is_section:
                label = path.rsplit(".", 1)[-1]
                if parent:
                    with folders[parent]:
                        folders[path] = gui.add_folder(label, expand_by_default=False)
                else:
                    folders[path] = gui.add_folder(label, expand_by_default=path in ("detectors", "segmentation"))
                continue
            with folders[parent]:
                handle = self._add_control(path, field_spec(info), self.store.get(path))
            self.handles[path] = handle

    def _add_control(self, path: str, spec: dict[str, Any], value: Any):
        gui = self.server.gui
        name = path.rsplit(".", 1)[-1]
        label = f"{name} [{spec['unit']}]" if spec["unit"] else name
        hint = spec["hint"] + (" (rebuilds the stage)" if spec["rebuild"] else "")
        kind, lo, hi, step = spec["kind"], spec["min"], spec["max"], spec["step"]
        if kind in ("int", "float"):
            if step is None:
                step = 1 if kind == "int" else (0.01 if lo is None or hi is None else (hi - lo) / 100)
            if kind == "int":
                step = max(1, int(step))
            bounded = lo is not None and hi is not None and math.isfinite(hi - lo)
            if bounded and (hi - lo) / step <= _MAX_SLIDER_STEPS:
                h = gui.add_slider(label, min=_num(lo, kind), max=_num(hi, kind), step=step,
                                   initial_value=value, hint=hint)
            else:
                h = gui.add_number(label, initial_value=value, min=_num(lo, kind), max=_num(hi, kind),
                                   step=step, hint=hint)
        elif kind == "bool":
            h = gui.add_checkbox(label, initial_value=bool(value), hint=hint)
        elif kind == "choice":
            h = gui.add_dropdown(label, options=list(spec["choices"]), initial_value=value, hint=hint)
        elif kind == "list":
            h = gui.add_text(label, initial_value=", ".join(map(str, value)), hint=hint)
        else:
            h = gui.add_text(label, initial_value=str(value), hint=hint)

        @h.on_update
        def _(_event, path=path, kind=kind, h=h) -> None:
            if self._reverting:
                return
            value = h.value
            if kind == "list":
                value = [s.strip() for s in str(value).split(",") if s.strip()]
            try:
                change = self.store.set(path, value)
            except SemmapError as exc:
                self._show(f"refused: {exc}")
                self._revert(path)
                return
            if change is not None:
                self._show(f"{path} = {change.new!r} (applies from the next frame)")

        return h

    def _revert(self, path: str) -> None:
        value = self.store.get(path)
        handle = self.handles.get(path)
        if handle is None:
            return
        self._reverting = True
        try:
            handle.value = ", ".join(value) if isinstance(value, list) else value
        finally:
            self._reverting = False

    def sync_from_store(self) -> None:
        """Show the store's values (after loading a file)."""
        for path in self.handles:
            self._revert(path)

    # ---- playback ----------------------------------------------------------------------------
    def _add_playback(self, control: PlaybackControl) -> None:
        gui = self.server.gui
        with gui.add_folder("playback"):
            pause = gui.add_button("pause / play")
            step = gui.add_button("step one frame")
            speed = gui.add_dropdown("speed", options=["as fast as possible", "recording speed"],
                                     initial_value="recording speed" if control.realtime else "as fast as possible")
            loop_start = gui.add_number("loop start", initial_value=0, min=0, step=1)
            loop_end = gui.add_number("loop end (0 = off)", initial_value=0, min=0, step=1)
            replay_n = gui.add_number("replay from frame", initial_value=0, min=0, step=1)
            replay = gui.add_button("replay from frame N")

        @pause.on_click
        def _(_e) -> None:
            (control.play if control.paused else control.pause)()
            self._show("paused" if control.paused else "playing")

        step.on_click(lambda _e: control.step())

        @speed.on_update
        def _(_e) -> None:
            control.realtime = speed.value == "recording speed"

        def _loop(_e) -> None:
            control.set_loop(int(loop_start.value), int(loop_end.value) or None)

        loop_start.on_update(_loop)
        loop_end.on_update(_loop)

        @replay.on_click
        def _(_e) -> None:
            control.replay_from(int(replay_n.value))
            self._show(f"replaying from frame {int(replay_n.value)}")

        self.playback_handles = {"pause": pause, "step": step, "speed": speed, "loop_start": loop_start,
                                 "loop_end": loop_end, "replay_frame": replay_n, "replay": replay}

    # ---- save / load -------------------------------------------------------------------------
    def _add_files(self, save_path: Path) -> None:
        gui = self.server.gui
        with gui.add_folder("config file", expand_by_default=False):
            path_box = gui.add_text("path", initial_value=str(save_path), hint=".toml, .yaml or .json")
            save = gui.add_button("save parameters")
            load = gui.add_button("load parameters")

        @save.on_click
        def _(_e) -> None:
            try:
                self.store.config.save(path_box.value)
                self._show(f"saved {path_box.value}")
            except (SemmapError, OSError) as exc:
                self._show(f"cannot save: {exc}")

        @load.on_click
        def _(_e) -> None:
            try:
                self.store.replace(PipelineConfig.load(path_box.value))
                self.sync_from_store()
                self._show(f"loaded {path_box.value}")
            except (SemmapError, OSError) as exc:
                self._show(f"cannot load: {exc}")

        self.file_handles = {"path": path_box, "save": save, "load": load}

    # ---- status ------------------------------------------------------------------------------
    def _show(self, text: str) -> None:
        log.info(text)
        self.message.content = text

    def update_status(self) -> None:
        """Refresh the status line from the playback control (called by the runner each frame)."""
        if self.control is None:
            return
        s = self.control.status
        stages = " · ".join(f"{k} {v:.1f}" for k, v in s.stage_ms.items() if "." not in k)
        self.status.content = (f"**frame {s.frame}** · {s.fps:.1f} frames/s · {s.objects} objects"
                               + (" · paused" if self.control.paused else "") + (f"  \nms: {stages}" if stages else ""))

    def attach(self, runner) -> None:
        """Refresh the panel's status line after each frame (pass as ``execute(on_start=...)``);
        the runner fills ``control.status`` before it calls its sinks."""
        runner.sinks.append(lambda _result: self.update_status())

    def close(self) -> None:
        self.server.stop()


def _num(x: float | None, kind: str):
    if x is None:
        return None
    return int(x) if kind == "int" else float(x)

