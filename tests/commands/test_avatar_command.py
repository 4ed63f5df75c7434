"""`make avatar VIDEO=clip.mp4` and `imavatar avatar`: a real short clip to metrics, meshes and a viewer
screenshot with no other command, and a second call that continues instead of starting over."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import trimesh

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "preprocess"))
from preprocess_helpers import astronaut_frames, needs_mediapipe, write_video  # noqa: E402

from imavatar.cli import main  # noqa: E402
from imavatar.train.checkpoint import load_checkpoint  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
TINY = "--res 64 --eval-frames 2 --mesh-res 32 --no-viewer --template-sdf-resolution 32 --template-prior-resolution 16"


def small_space_for_subprocesses() -> None:
    """The session's small identity space (conftest.py) under the file name of the full one, in the session's
    cache folder that subprocesses inherit: `make avatar` in a subprocess then finds it instead of registering
    200 subjects (minutes); the mechanics under test do not depend on the space's size."""
    import shutil

    from imavatar.morphable.builtin import cache, shape_space

    small = shape_space.builtin_shape_space()  # built by the session fixture's patched settings
    version = shape_space.generator_version()
    names = [f"builtin-shape-space-{subjects[0]}-{subjects[-1]}x{len(subjects)}-c{n}"
             for subjects, n in ((tuple(shape_space.BUILD_SUBJECTS), shape_space.N_COMPONENTS),
                                 (tuple(range(1, 201)), 30))]  # the module's defaults
    assert small.n_shape == shape_space.N_COMPONENTS
    shutil.copyfile(cache.cache_path(names[0], version), cache.cache_path(names[1], version))


@pytest.mark.gl
@pytest.mark.slow
@needs_mediapipe
def test_make_avatar_from_a_clip_then_continue(tmp_path, capsys):
    small_space_for_subprocesses()
    clip = tmp_path / "clip.mp4"
    write_video(clip, astronaut_frames(12, 192))
    out = tmp_path / "me"
    env = {k: v for k, v in os.environ.items() if k != "DISPLAY"} | {"OMP_NUM_THREADS": "1"}
    made = subprocess.run(["make", "-s", "avatar", f"VIDEO={clip}", f"AVATAR_ARGS=--out {out} --iters 3 {TINY}"],
                          cwd=REPO, env=env, capture_output=True, text=True)
    assert made.returncode == 0, made.stderr[-2000:]
    for stage in ("[1/5] preprocess", "[2/5] training", "[3/5] evaluation", "[4/5] meshes", "[5/5] viewer"):
        assert stage in made.stdout
    assert "beside the template-only floor" in made.stdout and "next:" in made.stdout
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["frames"] >= 1 and metrics["floor"]["face"]["psnr"] is not None  # scored beside the floor
    for name in ("canonical", "test_frame"):
        mesh = trimesh.load(out / f"mesh_{name}.ply")
        assert len(mesh.faces) > 100
    assert (out / "viewer.png").stat().st_size > 1000 and (out / "data" / "preview.png").is_file()
    assert load_checkpoint(out / "run" / "ckpt.pt")["step"] == 3

    # the same call with a larger budget reuses the dataset and trains on from step 3
    assert main(["avatar", str(clip), "--out", str(out), "--iters", "5", *TINY.split()]) == 0
    printed = capsys.readouterr().out
    assert "done before" in printed and "2 more steps (step 3 of 5)" in printed
    assert load_checkpoint(out / "run" / "ckpt.pt")["step"] == 5


def test_bad_input_is_one_line(tmp_path, capsys):
    assert main(["avatar", str(tmp_path / "missing.mp4"), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing.mp4: not found" in err[0]
    assert main(["avatar", str(tmp_path), "--minutes", "0"]) == 2
    assert "--minutes" in capsys.readouterr().err


def test_make_avatar_without_video_says_how():
    made = subprocess.run(["make", "-s", "avatar"], cwd=REPO, capture_output=True, text=True,
                          env=dict(os.environ, MAKEFLAGS=""))
    assert made.returncode != 0 and "usage: make avatar VIDEO=me.mp4" in made.stderr
