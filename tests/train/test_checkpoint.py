import dataclasses
import os
import pickle
import random
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from imavatar.errors import ImavatarError
from imavatar.train import checkpoint as ck

from checkpoint_faults import fill_disk, make_folder_read_only


@dataclasses.dataclass
class Config:
    lr: float = 1e-4
    preset: str = "cpu"


def sample_state():
    return {"step": 12, "model": {"w": torch.randn(4, 3), "b": torch.zeros(3)}, "config": dataclasses.asdict(Config()),
            "np_rng": np.random.default_rng(0).bit_generator.state, "torch_rng": torch.get_rng_state(),
            "py_rng": random.Random(3).getstate(), "array": np.arange(5.0), "name": np.array("head"),
            "ids": np.arange(4, dtype=np.int64).reshape(2, 2), "flags": np.array([True, False]), "scale": np.float32(4)}


def test_roundtrip_opens_with_the_weights_only_loader(tmp_path):
    state = sample_state()
    path = ck.save_checkpoint(tmp_path / "run" / "ckpt.pt", state)
    torch.load(path, weights_only=True)  # nothing but tensors and plain values inside
    back = ck.load_checkpoint(path)
    assert back["step"] == 12 and back["config"] == dataclasses.asdict(Config())
    assert torch.equal(back["model"]["w"], state["model"]["w"])
    assert torch.equal(back["torch_rng"], state["torch_rng"])
    assert back["np_rng"] == state["np_rng"] and back["py_rng"] == state["py_rng"]
    for key in ("array", "name", "ids", "flags"):  # numpy arrays come back as numpy arrays of their dtype
        assert isinstance(back[key], np.ndarray) and back[key].dtype == state[key].dtype
        np.testing.assert_array_equal(back[key], state[key])
    assert back["scale"] == 4.0
    assert ck.checkpoint_info(path) == {"format": ck.FORMAT, "version": ck.VERSION}
    assert [p.name for p in path.parent.iterdir()] == ["ckpt.pt"]  # no temp file left


def test_objects_that_would_need_a_full_unpickler_are_refused_when_saving(tmp_path):
    with pytest.raises(ImavatarError, match=r"state.config: a Config cannot be saved"):
        ck.save_checkpoint(tmp_path / "ckpt.pt", {"config": Config()})
    assert not (tmp_path / "ckpt.pt").exists()


class _Canary:
    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.system, (f"touch {self.path}",))


def test_hostile_checkpoint_runs_nothing_and_old_ones_need_trust(tmp_path):
    canary = tmp_path / "pwned"
    for version in (1, ck.VERSION):  # the marker first, the payload after
        path = tmp_path / f"evil{version}.pt"
        torch.save({"format": ck.FORMAT, "version": version, "state": {"step": 0, "x": _Canary(canary)}}, path)
        with pytest.raises(ImavatarError, match="--trust-checkpoint") as err:
            ck.load_checkpoint(path)
        assert "\n" not in str(err.value) and str(path) in str(err.value)
    assert not canary.exists()
    # a genuine version-1 checkpoint (a dataclass inside) opens when the user trusts it
    old = tmp_path / "old.pt"
    torch.save({"format": ck.FORMAT, "version": 1, "state": {"step": 3, "config": Config()}}, old)
    with pytest.raises(ImavatarError, match="version 1 was written by an older imavatar"):
        ck.load_checkpoint(old)
    assert ck.load_checkpoint(old, trust=True)["config"] == Config()


def test_missing_truncated_corrupt_and_foreign_files(tmp_path):
    path = ck.save_checkpoint(tmp_path / "ckpt.pt", {"w": torch.randn(10_000)})
    data = path.read_bytes()
    with pytest.raises(ImavatarError, match="checkpoint not found"):
        ck.load_checkpoint(tmp_path / "nope.pt")
    for cut in (0, 10, len(data) // 3, len(data) - 5):
        (tmp_path / "cut.pt").write_bytes(data[:cut])
        with pytest.raises(ImavatarError, match="truncated or corrupt"):
            ck.load_checkpoint(tmp_path / "cut.pt")
    flipped = bytearray(data)
    flipped[len(data) // 2] ^= 0xFF  # inside the tensor record
    (tmp_path / "flip.pt").write_bytes(bytes(flipped))
    with pytest.raises(ImavatarError, match="corrupt checkpoint"):
        ck.load_checkpoint(tmp_path / "flip.pt")
    torch.save({"w": torch.zeros(3)}, tmp_path / "plain.pt")
    with pytest.raises(ImavatarError, match="not an imavatar checkpoint"):
        ck.load_checkpoint(tmp_path / "plain.pt")
    (tmp_path / "text.pt").write_text("hello")
    with pytest.raises(ImavatarError, match="truncated or corrupt"):
        ck.load_checkpoint(tmp_path / "text.pt")
    with pytest.raises(ImavatarError, match="expected a 'imavatar-mesh' checkpoint, got format 'imavatar-ckpt'"):
        ck.load_checkpoint(path, expect_format="imavatar-mesh")


def test_newer_version_and_bad_state(tmp_path):
    path = ck.save_checkpoint(tmp_path / "ckpt.pt", {"x": 1}, version=ck.VERSION + 1)
    with pytest.raises(ImavatarError, match="newer than this imavatar reads"):
        ck.load_checkpoint(path)
    with pytest.raises(ImavatarError, match="must be a dict"):
        ck.save_checkpoint(tmp_path / "ckpt.pt", [1, 2])


def test_failed_save_keeps_previous_file(tmp_path, monkeypatch):
    path = ck.save_checkpoint(tmp_path / "ckpt.pt", {"step": 1})
    with pytest.raises(ImavatarError, match="state.bad: a function cannot be saved"):
        ck.save_checkpoint(path, {"step": 2, "bad": lambda: None})

    def half_written(obj, f):
        f.write(b"PK\x03\x04 partial")
        raise RuntimeError("interrupted")

    monkeypatch.setattr(ck.torch, "save", half_written)
    with pytest.raises(RuntimeError, match="interrupted"):
        ck.save_checkpoint(path, {"step": 3})
    monkeypatch.undo()
    assert ck.load_checkpoint(path) == {"step": 1}
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]


@pytest.mark.parametrize("fault", ["disk_full", "read_only"])
def test_unwritable_output_gives_one_clear_line_and_keeps_the_previous_checkpoint(fault, tmp_path, monkeypatch):
    path = ck.save_checkpoint(tmp_path / "ckpt.pt", {"step": 1, "w": torch.arange(1000.0)})
    before = path.read_bytes()
    fill_disk(monkeypatch) if fault == "disk_full" else make_folder_read_only(monkeypatch, tmp_path)
    with pytest.raises(ImavatarError) as info:
        ck.save_checkpoint(path, {"step": 2, "w": torch.zeros(1000)})
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg and "previous checkpoint is unchanged" in msg
    assert ("No space left" in msg) if fault == "disk_full" else ("Read-only" in msg)
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["ckpt.pt"]  # no temporary file left behind


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_really_read_only_folder(tmp_path):
    path = ck.save_checkpoint(tmp_path / "ckpt.pt", {"step": 1})
    tmp_path.chmod(0o555)
    try:
        with pytest.raises(ImavatarError, match="cannot write the checkpoint"):
            ck.save_checkpoint(path, {"step": 2})
    finally:
        tmp_path.chmod(0o755)
    assert ck.load_checkpoint(path) == {"step": 1}


def test_periodic_copies(tmp_path):
    path = tmp_path / "ckpt.pt"
    for step in (100, 200, 300, 400):
        ck.save_checkpoint(path, {"step": step})
        ck.keep_periodic_copy(path, step, keep=2)
    assert [(s, p.name) for s, p in ck.periodic_copies(path)] == [(300, "ckpt_00000300.pt"), (400, "ckpt_00000400.pt")]
    ck.save_checkpoint(path, {"step": 500})  # replacing ckpt.pt leaves the snapshots alone
    assert ck.load_checkpoint(tmp_path / "ckpt_00000300.pt") == {"step": 300}
    assert ck.load_checkpoint(tmp_path / "ckpt_00000400.pt") == {"step": 400}
    ck.keep_periodic_copy(path, 500, keep=None)
    assert len(ck.periodic_copies(path)) == 3
    with pytest.raises(ImavatarError, match="keep must be at least 1"):
        ck.keep_periodic_copy(path, 600, keep=0)
    with pytest.raises(ImavatarError, match="checkpoint not found"):
        ck.keep_periodic_copy(tmp_path / "other.pt", 1)


CHILD = """
import sys, torch
from imavatar.train.checkpoint import save_checkpoint
path, n = sys.argv[1], int(sys.argv[2])
for i in range(1, 1_000_000):
    save_checkpoint(path, {"step": i, "w": torch.full((n,), float(i)), "meta": {"step": i}})
    print(i, flush=True)
"""


def _start_saver(path, n):
    proc = subprocess.Popen([sys.executable, "-c", CHILD, str(path), str(n)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "1", "the saving process did not start"
    return proc


def _kill(proc):
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL


def _check_consistent(path):
    state = ck.load_checkpoint(path)
    assert state["step"] >= 1 and state["meta"]["step"] == state["step"]
    assert torch.all(state["w"] == float(state["step"]))
    return state["step"]


def test_sigkill_during_saves_never_corrupts(tmp_path):
    path = tmp_path / "ckpt.pt"
    n = 4_000_000  # 16 MB per save: a write takes long enough to be hit
    rng = random.Random(1234)
    for _ in range(3):  # killed at random moments
        proc = _start_saver(path, n)
        time.sleep(rng.uniform(0.0, 0.4))
        _kill(proc)
        _check_consistent(path)
    # and once for sure in the middle of writing the temp file
    proc = _start_saver(path, n)
    deadline = time.monotonic() + 10
    while not list(tmp_path.glob(".ckpt.pt.*.tmp")) and time.monotonic() < deadline:
        time.sleep(0.0005)
    _kill(proc)
    assert list(tmp_path.glob(".ckpt.pt.*.tmp")), "the kill did not land during a write"
    _check_consistent(path)
    # the dead writer's temp file is cleaned up by the next save
    ck.save_checkpoint(path, {"step": 0})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ckpt.pt"]


def test_temp_files_of_live_writers_are_kept(tmp_path):
    path = tmp_path / "ckpt.pt"
    live = tmp_path / f".ckpt.pt.{os.getppid()}.abc.tmp"  # the parent process is alive
    live.write_bytes(b"partial")
    ck.save_checkpoint(path, {"step": 1})
    assert live.exists()
