"""What to run after training: the eval, view, export and mesh commands of a run, ready to paste."""
from __future__ import annotations

import shlex
import shutil
import sys
from pathlib import Path


def program(name: str) -> str:
    """`name` when it is on PATH, else its path beside this interpreter (an unactivated .venv/bin)."""
    if shutil.which(name):
        return name
    beside = Path(sys.executable).parent / name
    return shlex.quote(str(beside)) if beside.exists() else name


def next_commands(run_dir, data_dir, train_on: str | None = None) -> list[tuple[str, str]]:
    """[(what, command line)] for the checkpoint in run_dir trained on data_dir; `train_on` replaces the
    command that continues the training (`imavatar avatar` continues itself)."""
    run, data = Path(run_dir), Path(data_dir)
    ckpt, q = shlex.quote(str(run / "ckpt.pt")), lambda p: shlex.quote(str(p))
    imavatar = program("imavatar")
    return [
        ("evaluate", f"{imavatar} eval {ckpt} --data {q(data)} --out {q(run / 'metrics.json')} --floor"),
        ("view", f"{program('imavatar-view')} {ckpt}"),
        ("export", f"{imavatar} export {ckpt} --out {q(run / 'avatar.glb')}"),
        ("mesh", f"{imavatar} mesh {ckpt} --canonical --out {q(run / 'mesh.ply')}"),
        ("train on", train_on or f"{imavatar} train --data {q(data)} --out {q(run)} --resume --minutes 10"),
    ]


def print_next_commands(run_dir, data_dir, train_on: str | None = None) -> None:
    print("next:")
    for what, line in next_commands(run_dir, data_dir, train_on):
        print(f"  {what:>8}: {line}")
