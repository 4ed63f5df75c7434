"""A checkpoint is a file people share: opening a hostile one runs nothing, in every command that opens one."""
import os

import pytest
import torch

from imavatar.cli import main as imavatar_main
from imavatar.train import checkpoint as ck
from viewer.app import main as viewer_main


class _Payload:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.system, (f"touch {self.path}",))


COMMANDS = {
    "eval": lambda ckpt, tmp: imavatar_main(["eval", ckpt, "--data", str(tmp), "--out", str(tmp / "m.json")]),
    "mesh": lambda ckpt, tmp: imavatar_main(["mesh", ckpt, "--out", str(tmp / "m.ply")]),
    "render": lambda ckpt, tmp: imavatar_main(["render", ckpt, "--data", str(tmp), "--out", str(tmp / "r")]),
    "export": lambda ckpt, tmp: imavatar_main(["export", ckpt, "--out", str(tmp / "a.glb")]),
    "train --resume": lambda ckpt, tmp: imavatar_main(["train", "--data", str(tmp), "--out", str(tmp / "run"),
                                                       "--resume", "--iters", "1"]),
    "viewer": lambda ckpt, tmp: viewer_main([ckpt, "--headless", "--out", str(tmp / "shot.png")]),
}


@pytest.mark.parametrize("version", [1, ck.VERSION])
@pytest.mark.parametrize("command", list(COMMANDS))
def test_hostile_checkpoint_runs_nothing_and_gets_one_line(tmp_path, capsys, command, version):
    canary = tmp_path / "pwned"
    run = tmp_path / "run"
    run.mkdir()
    ckpt = run / "ckpt.pt"
    # the format marker first, as the loader checks it, then the payload
    torch.save({"format": ck.FORMAT, "version": version, "state": {"step": 0, "head": _Payload(canary)}}, ckpt)
    assert COMMANDS[command](str(ckpt), tmp_path) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(ckpt) in err[0] and "--trust-checkpoint" in err[0], err
    assert not canary.exists()
