"""Model files: where they live, how to fetch them, how to check them.

Resolution order for a detector's model: an explicit path (``--model PATH`` or the config's
``detectors.yolox.model``), else the user cache directory: ``$SEMMAP_CACHE`` if set, else
``~/.cache/semmap``. ``fetch`` downloads a known model's official release asset into the cache,
verifies its sha256 and only then moves it into place (atomic rename), so a cache entry is
either complete and verified or absent. No UI here: callers pass a ``progress`` callback and
draw their own bar.
"""
from __future__ import annotations

import hashlib
import logging
import os
import tempfile
import urllib.error
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from .errors import ModelError

log = logging.getLogger("semmap.models")

ProgressFn = Callable[[int, "int | None"], None]  # (bytes done, total bytes or None)


@dataclass(frozen=True)
class ModelSpec:
    name: str
    filename: str
    url: str
    sha256: str
    description: str


MODELS: dict[str, ModelSpec] = {
    "yolox-nano": ModelSpec(
        name="yolox-nano",
        filename="yolox_nano.onnx",
        # The YOLOX project's own release asset (Apache-2.0), not a re-upload.
        url="https://github.com/Megvii-BaseDetection/YOLOX/releases/download/0.1.1rc0/yolox_nano.onnx",
        sha256="d39bee73564e338080378b0ad567fbb40e818b55bbfaf971de82a0267ed16b8a",
        description="YOLOX-Nano, COCO 80 classes, 416x416 input (about 3.6 MB)",
    ),
}

FETCH_HINT = "run `semmap models fetch {name}` or pass --model PATH"


def cache_dir() -> Path:
    """The user cache directory for models (not created here)."""
    env = os.environ.get("SEMMAP_CACHE", "").strip()
    return Path(env).expanduser() if env else Path.home() / ".cache" / "semmap"


def spec(name: str) -> ModelSpec:
    try:
        return MODELS[name]
    except KeyError:
        raise ModelError(f"unknown model {name!r}; known models: {', '.join(MODELS)}") from None


def cached_path(name: str) -> Path:
    return cache_dir() / spec(name).filename


def resolve(name: str, path: str | Path | None = None) -> Path:
    """The model file to load: ``path`` if given (must exist), else the cached copy of ``name``."""
    hint = FETCH_HINT.format(name=name)
    if path:
        p = Path(path).expanduser()
        if not p.is_file():
            raise ModelError(f"{p}: model file not found; {hint}")
        return p
    p = cached_path(name)
    if not p.is_file():
        raise ModelError(f"model {name!r} is not in the cache ({p}); {hint}")
    return p


def sha256_of(path: str | Path, chunk: int = 1 << 20) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            h.update(block)
    return h.hexdigest()


def fetch(name: str, url: str | None = None, progress: ProgressFn | None = None,
          force: bool = False, timeout: float = 30.0) -> Path:
    """Download model ``name`` (from ``url`` or its official address) into the cache.

    The file is streamed into a temporary file beside the target, hashed on the way, and renamed
    into place only if the sha256 matches the known one; a mismatch raises ``ModelError`` and
    leaves nothing behind. An already cached, verified copy is kept unless ``force``.
    """
    s = spec(name)
    target = cache_dir() / s.filename
    if target.is_file() and not force:
        if sha256_of(target) == s.sha256:
            log.info("%s already cached at %s", name, target)
            return target
        log.warning("%s: cached copy has the wrong sha256, downloading again", target)
    src = url or s.url
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{s.filename}.", suffix=".part", dir=target.parent)
    h = hashlib.sha256()
    out = os.fdopen(fd, "wb")
    try:
        try:
            req = urllib.request.Request(src, headers={"User-Agent": "semmap"})
            with urllib.request.urlopen(req, timeout=timeout) as resp, out:
                total = resp.headers.get("Content-Length")
                total_n = int(total) if total and total.isdigit() else None
                done = 0
                if progress:
                    progress(0, total_n)
                while block := resp.read(1 << 16):
                    out.write(block)
                    h.update(block)
                    done += len(block)
                    if progress:
                        progress(done, total_n)
                out.flush()
                os.fsync(out.fileno())
        except (urllib.error.URLError, OSError, ValueError) as exc:
            raise ModelError(f"cannot download {name} from {src}: {exc}") from None
        digest = h.hexdigest()
        if digest != s.sha256:
            raise ModelError(
                f"refused {src}: sha256 {digest} does not match the expected {s.sha256} for {name} "
                f"(a different or corrupted file); nothing was written to {target}")
        os.replace(tmp, target)
    finally:
        out.close()
        Path(tmp).unlink(missing_ok=True)
    return target


def list_models() -> list[dict]:
    """Known models with their cache state: ``status`` is 'ok', 'missing' or 'bad hash'."""
    rows = []
    for s in MODELS.values():
        p = cache_dir() / s.filename
        if not p.is_file():
            status = "missing"
        else:
            status = "ok" if sha256_of(p) == s.sha256 else "bad hash"
        rows.append({"name": s.name, "path": str(p), "status": status, "url": s.url,
                     "sha256": s.sha256, "description": s.description})
    return rows
