"""Model cache and download: resolution order, sha256-verified atomic fetch from a local server."""
from __future__ import annotations

import functools
import http.server
import threading
from pathlib import Path

import pytest

from semmap_core import models
from semmap_core.errors import ModelError

SHA = "d39bee73564e338080378b0ad567fbb40e818b55bbfaf971de82a0267ed16b8a"


@pytest.fixture
def cache(tmp_path, monkeypatch) -> Path:
    d = tmp_path / "cache"
    monkeypatch.setenv("SEMMAP_CACHE", str(d))
    return d


@pytest.fixture
def server(shared):
    """http.server on 127.0.0.1 serving shared/models/yolox-nano/ (counts GET requests)."""
    root = shared / "models" / "yolox-nano"
    hits: list[str] = []

    class Handler(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):  # keep test output clean
            pass

        def do_GET(self):
            hits.append(self.path)
            super().do_GET()

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(Handler, directory=str(root)))
    t = threading.Thread(target=httpd.serve_forever, daemon=True)
    t.start()
    try:
        yield f"http://127.0.0.1:{httpd.server_address[1]}", hits, root
    finally:
        httpd.shutdown()
        httpd.server_close()


def test_cache_dir_env_and_default(monkeypatch, tmp_path):
    monkeypatch.setenv("SEMMAP_CACHE", str(tmp_path / "c"))
    assert models.cache_dir() == tmp_path / "c"
    monkeypatch.delenv("SEMMAP_CACHE")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert models.cache_dir() == tmp_path / "home" / ".cache" / "semmap"


def test_spec_is_the_official_asset():
    s = models.spec("yolox-nano")
    assert s.url == "https://github.com/Megvii-BaseDetection/YOLOX/releases/download/0.1.1rc0/yolox_nano.onnx"
    assert s.sha256 == SHA
    with pytest.raises(ModelError, match="unknown model"):
        models.spec("yolov99")


def test_resolve_explains_how_to_get_the_model(cache, tmp_path):
    with pytest.raises(ModelError, match="semmap models fetch yolox-nano"):
        models.resolve("yolox-nano")
    with pytest.raises(ModelError, match=r"nope\.onnx.*not found.*--model"):
        models.resolve("yolox-nano", tmp_path / "nope.onnx")
    p = tmp_path / "mine.onnx"
    p.write_bytes(b"x")
    assert models.resolve("yolox-nano", p) == p  # an explicit path wins over the cache


def test_fetch_from_local_server(cache, server):
    base, hits, root = server
    calls = []
    path = models.fetch("yolox-nano", url=f"{base}/yolox_nano.onnx", progress=lambda d, t: calls.append((d, t)))
    size = (root / "yolox_nano.onnx").stat().st_size
    assert path == cache / "yolox_nano.onnx"
    assert models.sha256_of(path) == SHA
    assert calls[0] == (0, size) and calls[-1] == (size, size)
    assert all(a[0] <= b[0] for a, b in zip(calls, calls[1:]))
    assert sorted(p.name for p in cache.iterdir()) == ["yolox_nano.onnx"]  # no temp file left
    assert models.resolve("yolox-nano") == path
    assert [r["status"] for r in models.list_models() if r["name"] == "yolox-nano"] == ["ok"]
    # already cached and verified: no second download (the URL would 404 if it were used)
    n = len(hits)
    assert models.fetch("yolox-nano", url=f"{base}/missing.onnx") == path
    assert len(hits) == n


def test_fetch_refuses_wrong_hash(cache, server):
    base, _hits, _root = server
    with pytest.raises(ModelError, match="sha256"):
        models.fetch("yolox-nano", url=f"{base}/dog.jpg")
    assert not (cache / "yolox_nano.onnx").exists()
    assert list(cache.iterdir()) == []  # the partial download was removed
    assert [r["status"] for r in models.list_models()] == ["missing"]


def test_fetch_replaces_a_corrupted_cache_entry(cache, server):
    base, _hits, _root = server
    cache.mkdir(parents=True)
    (cache / "yolox_nano.onnx").write_bytes(b"truncated")
    assert [r["status"] for r in models.list_models()] == ["bad hash"]
    models.fetch("yolox-nano", url=f"{base}/yolox_nano.onnx")
    assert models.sha256_of(cache / "yolox_nano.onnx") == SHA


def test_fetch_http_error_is_a_model_error(cache, server):
    base, _hits, _root = server
    with pytest.raises(ModelError, match="cannot download"):
        models.fetch("yolox-nano", url=f"{base}/missing.onnx")
    assert list(cache.iterdir()) == []


def test_cli_fetch_and_list(cache, server):
    from typer.testing import CliRunner

    from semmap_app.cli import cli

    base, _hits, _root = server
    runner = CliRunner()
    res = runner.invoke(cli, ["models", "fetch", "yolox-nano", "--url", f"{base}/yolox_nano.onnx"])
    assert res.exit_code == 0, res.output
    assert models.sha256_of(cache / "yolox_nano.onnx") == SHA
    res = runner.invoke(cli, ["models", "list"])
    assert res.exit_code == 0 and "ok" in res.output
    res = runner.invoke(cli, ["models", "fetch", "yolox-nano", "--force", "--url", f"{base}/dog.jpg"])
    assert res.exit_code != 0 and isinstance(res.exception, ModelError)
    assert models.sha256_of(cache / "yolox_nano.onnx") == SHA  # the verified copy survived
