"""Shared by the drive tests (and the viewer's drive tests): whether an interpreter with mediapipe exists
(tests that need one skip without it: scripts/setup_preprocess.sh creates .venv-preprocess), a
process-liveness check, and a short rendered video of a known head."""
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


RES, WIDTH, FRAMES = 192, 256, 12


def rendered_video(out: Path) -> tuple[Path, Path, np.ndarray]:
    """builtin:0's synthetic test frames at 192 px in folder `out` -> (their sequence folder, those frames in
    the middle of a 256 x 192 mp4, its frames [N, 192, 256, 3])."""
    from PIL import Image

    from imavatar.data.synth import SynthConfig, generate
    from imavatar.morphable.subject import resolve_subject
    from imavatar.video_writer import write_mp4

    generate(out / "data", resolve_subject("builtin:0"), SynthConfig(resolution=RES, train_frames=1, test_frames=FRAMES,
                                                                     supersample=1), overwrite=True, progress=False)
    seq = out / "data" / "test"
    frames = np.stack([padded(np.array(Image.open(seq / "image" / f"{k}.png").convert("RGB")), WIDTH)
                       for k in range(1, FRAMES + 1)])
    video = out / "face.mp4"
    write_mp4(video, frames, fps=25)  # 256 x 192: no padding
    return seq, video, frames
