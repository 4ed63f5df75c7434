"""Shared by the drive tests: whether an interpreter with mediapipe exists (tests that need one skip
without it: scripts/setup_preprocess.sh creates .venv-preprocess), a process-liveness check, and a short
rendered video of a known head."""
from __future__ import annotations

import glob
import importlib.util
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from imavatar.preprocess.detect import candidate_pythons


def _has_mediapipe(python: str) -> bool:
    """Without starting it: this interpreter can import mediapipe, or its environment ships the package."""
    if python == sys.executable:
        return importlib.util.find_spec("mediapipe") is not None
    env = Path(python).parent.parent
    return bool(glob.glob(str(env / "lib" / "python*" / "site-packages" / "mediapipe" / "__init__.py")))


MEDIAPIPE = next((p for p in candidate_pythons() if _has_mediapipe(p)), None)
needs_mediapipe = pytest.mark.skipif(MEDIAPIPE is None, reason="mediapipe not available: run "
                                     "scripts/setup_preprocess.sh (creates .venv-preprocess)")


def gone(pid: int, timeout: float) -> bool:
    """Whether process `pid` has ended (a zombie counts: it runs no more) within `timeout` seconds."""
    end = time.monotonic() + timeout
    while True:
        try:
            with open(f"/proc/{pid}/stat") as f:
                if f.read().rsplit(")", 1)[1].split()[0] == "Z":
                    return True
        except FileNotFoundError:
            return True
        if time.monotonic() > end:
            return False
        time.sleep(0.05)


def padded(image: np.ndarray, width: int) -> np.ndarray:
    """A square render [S, S, 3] in the middle of a white frame [S, width, 3]."""
    S = image.shape[0]
    frame = np.full((S, width, 3), 255, np.uint8)
    x0 = (width - S) // 2
    frame[:, x0:x0 + S] = image
    return frame
