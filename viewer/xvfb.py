"""A private Xvfb server for capturing the real window without a display (tests, benchmarks, the README shot)."""
from __future__ import annotations

import os
import subprocess


def start_xvfb(width: int, height: int) -> tuple[subprocess.Popen, str | None]:
    """Start Xvfb with one width x height x 24 screen; it picks a free display number and reports it on a
    pipe -> (the process, ':N'), or (the process, None) when it did not start (the caller kills it)."""
    r, w = os.pipe()
    proc = subprocess.Popen(["Xvfb", "-displayfd", str(w), "-screen", "0", f"{width}x{height}x24", "-nolisten", "tcp"],
                            pass_fds=(w,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(w)
    with os.fdopen(r) as f:
        number = f.readline().strip()
    return proc, f":{number}" if number else None
