"""The Rerun recording stream and its sinks (``Viewer``): an .rrd file, a gRPC server with the
rerun CLI's web viewer on 127.0.0.1, a spawned native viewer, or a running viewer to connect to."""
from __future__ import annotations

import atexit

import rerun as rr

def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _connect_url(addr: str) -> str:
    """``9876``, ``host:port`` or a full ``rerun+http://host:port/proxy`` URL."""
    addr = addr.strip()
    if "://" in addr:
        return addr
    if addr.isdigit():
        return f"rerun+http://127.0.0.1:{addr}/proxy"
    return f"rerun+http://{addr}/proxy"


def _check_listening(url: str, given: str) -> None:
    """Fail at once, with a message, when nothing listens where --connect points."""
    import socket
    from urllib.parse import urlsplit

    from semmap_core.errors import SemmapError

    parts = urlsplit(url.replace("rerun+", "", 1))
    host, port = parts.hostname or "127.0.0.1", parts.port or 9876
    try:
        with socket.create_connection((host, port), timeout=3.0):
            pass
    except OSError as exc:
        raise SemmapError(f"--connect {given}: no Rerun viewer listening at {host}:{port} ({exc.strerror or exc}); "
                          f"start one with `rerun` or use --spawn / --serve") from None


def has_display() -> bool:
    import os
    import sys

    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")) or sys.platform in ("darwin", "win32")


# The web viewer's parent in its session: runs ``python -m rerun ARGS`` and, when semmap is gone
# without stopping it (SIGKILL, SIGHUP: no cleanup ran), stops its whole session itself.
_WEB_WATCHDOG = """
import os, signal, subprocess, sys, time
parent = int(sys.argv[1])
viewer = subprocess.Popen([sys.executable, "-m", "rerun", *sys.argv[2:]], stdin=subprocess.DEVNULL,
                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
while viewer.poll() is None:
    if os.getppid() != parent:
        os.killpg(0, signal.SIGTERM)
    time.sleep(0.5)
"""

# Web viewers started and not yet stopped: stopped at interpreter exit too, so an exit path that
# never reaches Viewer.close() (an exception before it exists in the caller) leaves no orphan.
_WEB_VIEWERS: set = set()


def _stop_web_viewers_at_exit() -> None:
    import os
    import signal

    for proc in list(_WEB_VIEWERS):
        try:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=5)
        except Exception:
            pass


atexit.register(_stop_web_viewers_at_exit)


class Viewer:
    """The recording stream and its sinks: a file (``save``), a web viewer served on 127.0.0.1
    (``serve``), the native viewer (``spawn``) and/or a running viewer (``connect``).

    ``close()`` flushes and disconnects, which writes the .rrd footer: call it also after an
    interruption so the file stays valid. ``write_footer=False`` keeps memory flat on endless
    runs; such a file still plays in the viewer (``rerun rrd optimize`` adds the footer later). ``url`` is the web viewer's address when serving.
    """

    def __init__(self, *, save: str | None = None, serve: bool = False, spawn: bool = False,
                 connect: str | None = None, web_port: int = 0, grpc_port: int = 0,
                 server_memory_limit: str = "1GiB", recording_id: str | None = None,
                 application_id: str = "semmap", write_footer: bool = True, inspect: int | None = None):
        import os
        import uuid

        from semmap_core.errors import SemmapError

        from .blueprint import default_blueprint

        if spawn and os.environ.get("SEMMAP_NO_VIEWER"):
            raise SemmapError("--spawn: starting a viewer is disabled here (SEMMAP_NO_VIEWER is set)")
        live = bool(serve or spawn or connect)
        # The .rrd footer (a manifest that `rerun rrd verify` and random access need) keeps one
        # entry per chunk in memory until the file is closed: measured 45 MB per 1,000 frames
        # with Rerun's default 200 ms batches. With no live viewer to feed, batches of 2 s
        # (16 MiB at most) make 5x fewer chunks (9.6 MB / 1,000 frames); ``write_footer=False``
        # (live cameras, very long recordings) makes it flat. The byte limit is per entity: raw
        # 640x480 depth (600 KB a frame) reaches it in ~27 frames (9 depth chunks in 240 frames).
        batcher = None if live else rr.ChunkBatcherConfig(flush_tick=2.0, flush_num_bytes=16 << 20)
        self.inspect = inspect
        self.rec = rr.RecordingStream(application_id, recording_id=recording_id or str(uuid.uuid4()),
                                      batcher_config=batcher)
        self.url: str | None = None
        self.grpc_url: str | None = None
        self._web = None
        connect_url = None
        if connect:  # checked before anything is started: nothing to stop when it fails
            connect_url = _connect_url(connect)
            _check_listening(connect_url, connect)
        try:
            self._set_sinks(save, serve, spawn, connect_url, web_port, grpc_port, server_memory_limit,
                            write_footer, default_blueprint)
        except BaseException as exc:
            # Whatever was started (the web viewer in its own session) must not outlive the failure.
            self.rec.disconnect()
            if self._web is not None:
                self._stop_web_viewer()
            if isinstance(exc, RuntimeError):  # Rerun's own errors, e.g. a file it cannot create
                raise SemmapError(f"Rerun sink{f' {save}' if save else ''}: {exc}") from None
            raise

    def _set_sinks(self, save, serve, spawn, connect_url, web_port, grpc_port, server_memory_limit,
                   write_footer, default_blueprint) -> None:
        sinks: list = []
        if save:
            sinks.append(rr.FileSink(str(save), write_footer=write_footer))
        if serve:
            # The SDK's own serve_web_viewer binds 0.0.0.0; the gRPC server is hosted here on the
            # loopback address and the web viewer assets by the rerun CLI with --bind 127.0.0.1.
            gport = grpc_port or _free_port()
            sinks.append(rr.GrpcServerSink(bind_ip="127.0.0.1", port=gport,
                                           server_memory_limit=server_memory_limit))
            self.grpc_url = f"rerun+http://127.0.0.1:{gport}/proxy"
            self._start_web_viewer(web_port or _free_port())
        if spawn:
            port = _free_port()
            self.rec.spawn(port=port, connect=False)
            sinks.append(rr.GrpcSink(f"rerun+http://127.0.0.1:{port}/proxy"))
        if connect_url:
            sinks.append(rr.GrpcSink(connect_url))
        self.enabled = bool(sinks)
        if sinks:
            self.rec.set_sinks(*sinks, default_blueprint=default_blueprint(self.inspect))

    def _start_web_viewer(self, port: int) -> None:
        import subprocess
        import sys
        import urllib.parse

        import os

        self._web = subprocess.Popen(
            [sys.executable, "-c", _WEB_WATCHDOG, str(os.getpid()), "--serve-web", "--bind", "127.0.0.1",
             "--web-viewer-port", str(port), self.grpc_url],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, stdin=subprocess.DEVNULL,
            start_new_session=True)  # Ctrl-C reaches semmap only; semmap stops the viewer itself
        _WEB_VIEWERS.add(self._web)
        self.url = f"http://127.0.0.1:{port}/?url={urllib.parse.quote(self.grpc_url, safe='')}"

    def close(self) -> None:
        """Flush everything and finalise the sinks (the .rrd footer); stop the web viewer."""
        from semmap_core.errors import SemmapError

        try:
            self.rec.flush(timeout_sec=60.0)
        except RuntimeError as exc:  # e.g. a viewer that went away
            raise SemmapError(f"Rerun sink: {exc}") from None
        finally:
            self.rec.disconnect()
            if self._web is not None:
                self._stop_web_viewer()

    def _stop_web_viewer(self) -> None:
        import os
        import signal

        # ``python -m rerun`` runs the viewer binary as its child: stop the whole process group
        # (its own session, see _start_web_viewer), or the binary outlives semmap.
        try:
            os.killpg(self._web.pid, signal.SIGTERM)
            self._web.wait(timeout=5)
        except Exception:
            try:
                os.killpg(self._web.pid, signal.SIGKILL)
            except Exception:
                pass
        _WEB_VIEWERS.discard(self._web)
        self._web = None
