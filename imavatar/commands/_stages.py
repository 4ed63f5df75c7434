"""Stages that `demo` and `avatar` share: another command run in-process, meshes, the viewer's screenshot
and its window."""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path


def run_command(module, argv: list[str]) -> int:
    """A command module's run() on argv, parsed by its own parser (so its defaults and checks apply)."""
    parser = argparse.ArgumentParser(prog=f"imavatar {module.__name__.rsplit('.', 1)[-1]}", allow_abbrev=False)
    module.add_arguments(parser)
    return int(module.run(parser.parse_args([str(a) for a in argv])) or 0)


def write_meshes(avatar, out: Path, poses: dict, res: int = 128) -> list[Path]:
    """out/mesh_<name>.ply for each {name: condition}: one canonical marching-cubes mesh, baked once and
    posed by the learned deformation."""
    from imavatar.extract.avatar_mesh import bake_mesh, canonical_mesh, posed_trimesh

    baked = bake_mesh(avatar, canonical_mesh(avatar, res))
    paths = []
    for name, cond in poses.items():
        path = out / f"mesh_{name}.ply"
        posed_trimesh(avatar, baked, cond).export(path)
        paths.append(path)
    print(f"      {', '.join(map(str, paths))} ({len(baked.faces)} faces)")
    return paths


def viewer_command() -> list[str]:
    return [sys.executable, "-m", "viewer"]


def screenshot(ckpt: Path, shot: Path, state_args: list[str]) -> bool:
    """The headless viewer's picture of ckpt (mesh view and implicit render side by side) at `state_args`."""
    cmd = viewer_command() + [str(ckpt), "--headless", "--view", "side", "--size", "1024x512", *state_args,
                              "--out", str(shot)]
    result = subprocess.run(cmd, capture_output=True, text=True)
    if result.returncode != 0:
        print(f"      viewer screenshot failed: {result.stderr.strip().splitlines()[-1:]}")
        return False
    return True


def open_viewer(ckpt: Path, allowed: bool) -> None:
    """The interactive viewer when a display exists (and the caller allows it); else the command to open it."""
    if os.environ.get("DISPLAY") and allowed:
        print("opening the viewer (close the window to finish)")
        subprocess.run(viewer_command() + [str(ckpt)])
    else:
        from ._next_steps import program
        print(f"no display: open the viewer later with  {program('imavatar-view')} {ckpt}")
