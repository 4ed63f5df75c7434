"""Running the mediapipe detector (detect_worker.py) in an interpreter that has mediapipe.

mediapipe 0.10.21 wants numpy < 2 while the main environment has numpy 2, so the
detector usually runs in `.venv-preprocess` (scripts/setup_preprocess.sh). Frames go
to the worker as one .npy stack, results come back as an .npz.
"""
from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ImavatarError

WORKER = Path(__file__).with_name("detect_worker.py")
REPO_ROOT = Path(__file__).resolve().parents[2]
VENV_NAME = ".venv-preprocess"
ENV_VAR = "IMAVATAR_MEDIAPIPE_PYTHON"
SETUP_HINT = ("run scripts/setup_preprocess.sh (it creates .venv-preprocess with mediapipe==0.10.21) "
              "or pass --mediapipe-python PATH")


@dataclass
class Detection:
    landmarks: np.ndarray  # [N, 478, 3] float32, x/y in pixels of the frames given
    found: np.ndarray  # [N] bool, a face was detected
    mask: np.ndarray | None  # [N, H, W] uint8 person probability x 255 (None: not asked for)


def _has_mediapipe(python: str) -> bool:
    try:
        r = subprocess.run([python, "-c", "import mediapipe"], capture_output=True, timeout=120)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return r.returncode == 0


def candidate_pythons() -> list[str]:
    """Interpreters tried in order: $IMAVATAR_MEDIAPIPE_PYTHON, this one, .venv-preprocess."""
    out = []
    if os.environ.get(ENV_VAR):
        out.append(os.environ[ENV_VAR])
    if importlib.util.find_spec("mediapipe") is not None:
        out.append(sys.executable)
    for root in (REPO_ROOT, Path.cwd()):
        p = root / VENV_NAME / "bin" / "python"
        if p.exists() and str(p) not in out:
            out.append(str(p))
    return out


def find_mediapipe_python(explicit: str | None = None) -> str:
    """The interpreter that runs the detector; ImavatarError with the setup hint when none has mediapipe."""
    if explicit is not None:
        if not Path(explicit).exists():
            raise ImavatarError(f"--mediapipe-python {explicit}: file not found")
        if not _has_mediapipe(explicit):
            raise ImavatarError(f"--mediapipe-python {explicit}: this interpreter cannot import mediapipe; {SETUP_HINT}")
        return explicit
    for python in candidate_pythons():
        if _has_mediapipe(python):
            return python
    raise ImavatarError(f"preprocess needs mediapipe for face landmarks and masks, and none was found; {SETUP_HINT}")


def run_detection(frames: list[np.ndarray], python: str, static: bool = False, progress: bool = True,
                  masks: bool = True, desc: str = "detecting faces") -> Detection:
    """frames: N x [H, W, 3] uint8 of one size -> Detection (in the worker's interpreter).

    static: every frame on its own (image folders, tiles), else face tracking through the
    sequence; masks: also run the person segmentation.
    """
    from tqdm import tqdm

    N = len(frames)
    if N == 0:
        raise ImavatarError("face detector: no frames given")
    H, W = frames[0].shape[:2]
    with tempfile.TemporaryDirectory(prefix="imavatar-detect-") as tmp:
        src, dst = Path(tmp) / "frames.npy", Path(tmp) / "detect.npz"
        stack = np.lib.format.open_memmap(src, mode="w+", dtype=np.uint8, shape=(N, H, W, 3))
        for i, f in enumerate(frames):
            stack[i] = f
        stack.flush()
        del stack
        cmd = [python, str(WORKER), str(src), str(dst)] + (["--static"] if static else []) \
            + ([] if masks else ["--no-mask"])
        env = dict(os.environ, GLOG_minloglevel="2", TF_CPP_MIN_LOG_LEVEL="2")
        with open(Path(tmp) / "stderr.txt", "w+") as err, \
                tqdm(total=N, desc=desc, disable=not progress, leave=False) as bar:
            proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=env)
            for line in proc.stdout:
                if line.startswith("frame "):
                    bar.update(1)
            rc = proc.wait()
            err.seek(0)
            lines = [ln for ln in err.read().splitlines() if ln.strip()]
        if rc == 3:
            raise ImavatarError(f"{python}: cannot import mediapipe; {SETUP_HINT}")
        if rc != 0 or not dst.is_file():
            raise ImavatarError(f"face detector ({python} {WORKER.name}) failed with exit status {rc}: "
                                f"{lines[-1] if lines else 'no message'}")
        with np.load(dst) as z:
            return Detection(landmarks=z["landmarks"].astype(np.float32), found=z["found"].astype(bool),
                             mask=z["mask"] if masks else None)
