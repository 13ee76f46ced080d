"""One ``semmap run`` in a fresh interpreter, its resident memory sampled while it runs: the driver
of the memory figures of the ``app`` and ``soak`` benches (RSS is per process, and the bench's
own process has imported everything).

``python -m semmap_app.benchmarks._rss_run URI SAVE PERIOD`` (SAVE "" = no sink) prints one JSON
line: frames, seconds, dropped, skipped, peak_kb (this process's VmHWM) and samples
``[frames done, main RSS bytes, logger-process RSS bytes]`` every PERIOD s until the run has
finished (the closing and the exit are not sampled).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading


def _status_kb(key: str, pid: int | str = "self") -> int:
    try:
        for line in open(f"/proc/{pid}/status"):
            if line.startswith(key):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _children() -> list[int]:
    # The logger process of a file-only run (semmap_app.logger_process) holds Rerun's buffers.
    kids: list[int] = []
    for task in os.listdir("/proc/self/task"):
        try:
            kids += [int(k) for k in open(f"/proc/self/task/{task}/children").read().split()]
        except OSError:
            pass
    return kids


def main(argv: list[str]) -> None:
    from semmap_app.session import RunOptions, execute

    uri, save, period = argv[0], argv[1] or None, float(argv[2])
    samples: list[tuple[int, int, int]] = []
    box: list = [None]
    done = threading.Event()

    def sample() -> None:
        while not done.wait(period):
            r = box[0]
            if r is not None and r.stats.finished is None:
                samples.append((r.stats.frames, _status_kb("VmRSS:") * 1024,
                                sum(_status_kb("VmRSS:", k) for k in _children()) * 1024))

    threading.Thread(target=sample, daemon=True).start()
    out = execute(RunOptions(uri, save=save, quiet=True), on_start=lambda r: box.__setitem__(0, r))
    done.set()
    s = out.stats
    print(json.dumps({"frames": s.frames, "seconds": s.elapsed, "dropped": s.dropped, "skipped": len(s.skipped),
                      "peak_kb": _status_kb("VmHWM:"), "samples": samples}))


def measure(uri: str, save: str | None, period: float, env: dict | None = None, timeout: float | None = None) -> dict:
    """Run the driver in a subprocess; its report (RuntimeError with the end of stderr on failure)."""
    proc = subprocess.run([sys.executable, "-m", __name__, uri, save or "", str(period)], capture_output=True,
                          text=True, env=env, timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(f"run of {uri} failed ({proc.returncode}):\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


if __name__ == "__main__":
    main(sys.argv[1:])
