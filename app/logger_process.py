"""The Rerun logging of a file-only run (``--save`` with no live viewer) in a child process.

Why: on 2 cores the run is bound by the GIL, and the in-process logger holds it for ~10 ms a
frame (JPEG, depth conversion, building the Rerun batches) beside the pipeline, reader and
detector threads. In a child process that Python work, and Rerun's own encoder and file-writer
threads, run beside the pipeline instead of taking turns with it. Live sinks (serve, spawn,
connect, the tuning panel) stay in-process: they are interactive and send far less per frame.

How:
- The child is a fresh interpreter (``python -c`` importing this module), never a fork: the
  parent has threads and Rerun's Rust threads. It is started with ``subprocess`` rather than
  ``multiprocessing``'s spawn context because that one re-runs the parent's ``__main__`` script
  in the child, which breaks every script that calls ``execute`` without a
  ``if __name__ == "__main__"`` guard (benchmark scripts do). Talking is done the same way
  multiprocessing does, with a ``multiprocessing.connection.Connection`` on a socketpair.
- The child creates the ``Viewer(save=...)`` and ``RerunLogger`` itself and logs what it
  receives: each ``FrameResult`` (slimmed: without what the logger never reads, see ``slim``),
  the text messages of the runner's text sink, then "close". The parent pickles with protocol 5
  and sends the large arrays (images, depth) out of band, straight from their memory: ~0.3 ms
  of the parent's GIL a 640x480 frame against the ~10 ms of logging it moves away.
- Bounded: the socket buffer (4 MiB, one to two 640x480 frames with the kernel's bookkeeping)
  is the only queue between the processes; when it is full the sender (the runner's sink
  thread) blocks, with the GIL released, until the child has taken the next frame, so a slow
  child slows the run down as the in-process logger did and no frame is dropped.
- Cost (7-Scenes 640x480, results replayed without the pipeline): the parent's ``log()`` ~0.4 ms
  CPU a frame, most of it the kernel copying into the socket with the GIL released; the child
  6-8 ms a frame in all its threads against ~3.5 ms for the in-process logger and Rerun's
  threads (the recording's JPEG and PNG bytes travel instead of the arrays: 0.15 MB a frame;
  with the arrays, 2.1 MB, the child took 10-12 ms). Startup: the child's imports overlap the
  model loading, but take longer (2.8 s against 1.3 s to the first frame, measured at load
  average ~10); the child is a second
  interpreter with Rerun, OpenCV and scipy loaded (~150 MB RSS before it logs anything).
- Errors: the child reports an exception (bad path, disk full, a Rerun error in strict mode) as
  a message before it exits; the parent raises it as a ``SemmapError`` naming the file at the
  next frame or at close. A child that dies without a word shows as a broken connection.
- Closing: ``close()`` asks the child to flush and close the file (which writes the .rrd footer)
  and waits for it, with a timeout. The child ignores SIGINT and SIGTERM (a Ctrl-C in the
  terminal reaches the whole process group; the parent decides when the file closes) and,
  when the parent goes away without a word (killed), closes the file itself on the broken
  connection, so the .rrd stays valid in every case the parent cannot handle.
"""
from __future__ import annotations

import copy
import dataclasses
import logging
import os
import pickle
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
import traceback
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from semmap_core.errors import SemmapError
from semmap_core.results import FrameResult

log = logging.getLogger("semmap.logger_process")

ENV_SWITCH = "SEMMAP_LOGGER_PROCESS"  # "0" keeps the logging of file-only runs in-process
OUT_OF_BAND_BYTES = 1 << 16  # arrays at least this big travel outside the pickle stream
SOCKET_BUFFER = 4 << 20  # bytes; Linux caps it at net.core.wmem_max (4 MiB here)
_EMPTY_POINTS = np.zeros((0, 3), np.float32)
_NO_IMAGE = np.zeros((0, 0), np.uint8)


def enabled(explicit: bool | None = None) -> bool:
    """``explicit`` if given, else the ``SEMMAP_LOGGER_PROCESS`` switch (default on)."""
    if explicit is not None:
        return bool(explicit)
    return os.environ.get(ENV_SWITCH, "1").strip().lower() not in ("0", "false", "no", "off")


def slim(result: FrameResult, images: bool = True) -> FrameResult:
    """A shallow copy of ``result`` without what ``RerunLogger`` never reads: the simulator's
    ground truth (~2.5 MB a 640x480 frame), the colour and depth arrays when the frame has
    their files' bytes, the detectors' per-class score vectors, and a segment's chosen-cluster
    points when its clusters (which include them) are there; ``images=False``: no colour and
    depth at all (a frame the image stride leaves out: the logger then logs none). The
    result itself is not changed: other sinks read it after."""
    frame = copy.copy(result.frame)  # copy.copy skips __post_init__: no re-validation
    frame.truth = None
    if not images:
        frame.rgb_jpeg = frame.depth_png = None
        frame.rgb = frame.depth = _NO_IMAGE
    # The logger logs a recording's own JPEG / PNG bytes instead of the arrays when the frame
    # has them: 7-Scenes sends ~0.15 MB a frame instead of 2.1 MB.
    if frame.rgb_jpeg is not None:
        frame.rgb = _NO_IMAGE
    if frame.depth_png is not None:
        frame.depth = _NO_IMAGE

    def det(d):
        return d if d.class_scores is None else dataclasses.replace(d, class_scores=None)

    segments = [dataclasses.replace(s, detection=det(s.detection),
                                    points=_EMPTY_POINTS if s.clusters else s.points)
                for s in result.segments]
    return dataclasses.replace(
        result, frame=frame, detections={k: [det(d) for d in v] for k, v in result.detections.items()},
        fused=[det(d) for d in result.fused], tracked=[det(d) for d in result.tracked], segments=segments)


# ---- wire format: one header message (buffer count + pickle), then each out-of-band buffer ----
def _send(conn: Connection, msg: Any) -> None:
    bufs: list[pickle.PickleBuffer] = []

    def out_of_band(b: pickle.PickleBuffer) -> bool:
        if b.raw().nbytes >= OUT_OF_BAND_BYTES:
            bufs.append(b)
            return False  # false: out of band
        return True

    head = pickle.dumps(msg, protocol=5, buffer_callback=out_of_band)
    conn.send_bytes(struct.pack("<I", len(bufs)) + head)
    for b in bufs:
        conn.send_bytes(b.raw())  # from the array's memory, no copy in Python


def _recv(conn: Connection) -> Any:
    data = conn.recv_bytes()
    (n,) = struct.unpack_from("<I", data)
    bufs = [conn.recv_bytes() for _ in range(n)]  # arrays over these bytes come out read-only
    return pickle.loads(memoryview(data)[4:], buffers=bufs)


class LoggerProcess:
    """Parent side: the viewer *and* the logger of a file-only run (``enabled``, ``url``,
    ``log``, ``text``, ``flush``, ``close``, like ``Viewer`` + ``RerunLogger``).

    The child starts at once (it takes ~1-2 s to import Rerun); ``open()`` has it open the file
    and raises its error (bad path) if it could not. ``close_timeout``:
    seconds ``close()`` waits for the child to log what it has, flush and write the footer.
    After ``close()``, ``child_cpu_s`` (CPU seconds of all the child's threads from opening
    the file to closing it, imports not included) and ``child_frames`` say what the child used.
    """

    enabled = True
    url: str | None = None

    def __init__(self, save: str | Path, *, images: bool = True, write_footer: bool = True,
                 depth_encoding: str = "png", series_every: int | None = None, image_every: int = 1,
                 strict: bool | None = None, close_timeout: float = 120.0, world_up: str | None = None,
                 inspect: int | None = None):
        import rerun as rr

        from semmap_app.rerun_logger import ImageStride

        self.path = str(save)
        # The stride is applied here, not in the child: a frame left out sends no images (the
        # simulator's 2.1 MB of arrays a 640x480 frame), and the child logs what it gets.
        self._images = images
        self._stride = ImageStride(image_every)
        self.close_timeout = close_timeout
        self.child_cpu_s: float | None = None
        self.child_frames = 0
        self._error: str | None = None  # the child's error, once known
        self._reported = False  # raised to the caller already: do not raise it again at close
        self._closed = False
        # One sender at a time: the sink thread logs, the main thread closes (after a hard
        # second Ctrl-C the sink thread may still be sending when close() runs).
        self._lock = threading.Lock()
        parent_sock, child_sock = socket.socketpair()
        for s in (parent_sock, child_sock):
            for opt in (socket.SO_SNDBUF, socket.SO_RCVBUF):
                try:
                    s.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER)
                except OSError:
                    pass
        fd = child_sock.fileno()
        code = f"from semmap_app.logger_process import _child_main; _child_main({fd})"
        try:
            self._proc = subprocess.Popen([sys.executable, "-c", code], pass_fds=[fd], stdin=subprocess.DEVNULL)
        finally:
            child_sock.close()
        self._conn = Connection(parent_sock.detach())
        # Strict mode set with rr.set_strict_mode() in this process (tests do) does not travel
        # with the environment (RERUN_STRICT does): pass it on explicitly.
        self._options = {"save": self.path, "images": images, "write_footer": write_footer,
                         "depth_encoding": depth_encoding, "series_every": series_every,
                         "strict": rr.strict_mode() if strict is None else strict,
                         "world_up": world_up, "inspect": inspect}
        self._opened = False
        self._ready = False

    # ---- parent -> child -------------------------------------------------------------------
    def _fail(self, what: str) -> SemmapError:
        self._reported = True
        return SemmapError(f"{self.path}: the Rerun logger process {what}")

    def _check(self) -> None:
        """Raise the child's error if it has sent one (cheap: a poll of the socket)."""
        if self._error is None and not self._closed:
            try:
                while self._conn.poll():
                    self._on_reply(_recv(self._conn))
            except (EOFError, OSError):
                self._error = self._error or self._exit_text()
        if self._error is not None:
            raise self._fail(f"failed: {self._error}")

    def _on_reply(self, msg: tuple) -> None:
        kind = msg[0]
        if kind == "error":
            self._error = msg[1]
            log.debug("logger process traceback:\n%s", msg[2])
        elif kind == "ready":
            self._ready = True
        elif kind == "closed":
            self.child_cpu_s, self.child_frames = msg[1]["cpu_s"], msg[1]["frames"]

    def _exit_text(self) -> str:
        try:
            rc = self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            return "stopped answering"
        return f"exited with code {rc}" + (" (killed by a signal)" if rc < 0 else "")

    def _send(self, msg: Any) -> None:
        try:
            _send(self._conn, msg)
        except OSError:  # the child has gone: BrokenPipe / ConnectionReset
            self._check()
            self._error = self._error or self._exit_text()
            raise self._fail(f"failed: {self._error}") from None

    def open(self, timeout: float = 120.0) -> None:
        """Tell the child to open the file and wait until it has; its error (e.g. a bad path)
        as a SemmapError. Until then the child only imports: a run that fails before (a bad
        model) leaves no file behind, as with the in-process logger."""
        self._opened = True
        self._send(("open", self._options))
        deadline = time.monotonic() + timeout
        while not self._ready:
            self._check()
            left = deadline - time.monotonic()
            if left <= 0:
                self.kill()
                raise self._fail(f"did not start within {timeout:.0f} s")
            try:
                if self._conn.poll(min(left, 0.5)):
                    self._on_reply(_recv(self._conn))
            except (EOFError, OSError):
                self._error = self._error or self._exit_text()
        self._check()

    def log(self, result: FrameResult) -> None:
        msg = ("result", slim(result, images=self._images and self._stride.take(result.frame.index)))
        with self._lock:
            self._check()
            self._send(msg)

    def text(self, message: str, *, level: str = "INFO", frame: int | None = None,
             time_s: float | None = None) -> None:
        with self._lock:
            self._check()
            self._send(("text", (message, level, frame, time_s)))

    def flush(self) -> None:
        """Nothing to do here: the child flushes the buffered time series when it closes."""

    def close(self) -> None:
        """Ask the child to log what it has, flush and write the footer; wait ``close_timeout``
        seconds for it. Raises (once) what went wrong in the child."""
        if self._closed:
            return
        locked = self._lock.acquire(timeout=self.close_timeout)
        self._closed = True
        try:
            if self._error is None and self._opened and locked:
                try:
                    _send(self._conn, ("close",))
                    self._wait_closed()
                except (EOFError, OSError):
                    self._error = self._error or self._exit_text()
        finally:
            # The child sees EOF (and closes its file) whatever happened here; with a sender
            # stuck mid-message (no lock), a cut-off message and then EOF.
            self._conn.close()
            if locked:
                self._lock.release()
            try:
                self._proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.kill()
        if self._error is not None and not self._reported:
            raise self._fail(f"failed: {self._error}")

    def _wait_closed(self) -> None:
        deadline = time.monotonic() + self.close_timeout
        while self.child_cpu_s is None and self._error is None:
            left = deadline - time.monotonic()
            if left <= 0:
                self.kill()
                self._error = (f"did not finish within {self.close_timeout:.0f} s and was stopped; "
                               f"the file may lack its footer (`rerun rrd optimize` adds one)")
                return
            if self._conn.poll(min(left, 0.5)):
                self._on_reply(_recv(self._conn))

    def kill(self) -> None:
        if self._proc.poll() is None:
            self._proc.kill()
            self._proc.wait(timeout=10.0)


# ---- child -------------------------------------------------------------------------------------
def _child_main(fd: int) -> None:
    # The parent decides when the file closes (a terminal Ctrl-C reaches the whole group).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    conn = Connection(fd)
    viewer = logger = None
    frames = 0

    def reply(msg: Any) -> None:
        try:
            _send(conn, msg)
        except OSError:
            pass  # the parent is gone: nobody to tell

    try:
        # Imported before the parent asks: these ~1-2 s overlap the parent's model loading.
        import rerun as rr

        from semmap_app.rerun_logger import SERIES_EVERY_FILE, RerunLogger
        from semmap_app.viewer import Viewer

        try:
            kind, opts = _recv(conn)
        except (EOFError, OSError):  # the run ended before it started (e.g. a bad model)
            conn.close()
            return
        if kind != "open":
            raise RuntimeError(f"logger process: expected 'open' first, got {kind!r}")
        cpu0 = time.process_time()  # logging only, without the imports above
        if opts["strict"]:
            rr.set_strict_mode(True)
        viewer = Viewer(save=opts["save"], write_footer=opts["write_footer"], inspect=opts.get("inspect"))
        logger = RerunLogger(viewer.rec, images=opts["images"], depth_encoding=opts["depth_encoding"],
                             series_every=opts["series_every"] or SERIES_EVERY_FILE,
                             world_up=opts.get("world_up"), inspect=opts.get("inspect"))
        reply(("ready",))
        while True:
            try:
                msg = _recv(conn)
            except (EOFError, OSError):
                break  # the parent went away without "close": close the file all the same
            if msg[0] == "result":
                logger.log(msg[1])
                frames += 1
            elif msg[0] == "text":
                message, level, frame, t = msg[1]
                logger.text(message, level=level, frame=frame, time_s=t)
            elif msg[0] == "close":
                break
        logger.flush()
        viewer.close()  # writes the footer
        viewer = None
        reply(("closed", {"cpu_s": time.process_time() - cpu0, "frames": frames}))
    except BaseException as exc:
        reply(("error", f"{type(exc).__name__}: {exc}", traceback.format_exc()))
        if viewer is not None:  # keep what was logged readable
            try:
                if logger is not None:
                    logger.flush()
                viewer.close()
            except BaseException:
                pass
        conn.close()
        os._exit(1)
    conn.close()
