import importlib.util
import math
import sys
import types

import numpy as np
import pytest
import torch

from imavatar.errors import ImavatarError
from imavatar.train.logger import ScalarLogger, read_scalars

HAS_TB = importlib.util.find_spec("tensorboard") is not None


def test_rows_and_growing_header(tmp_path):
    with ScalarLogger(tmp_path, tensorboard=False) as log:
        log.log(0, {"loss": 1.0, "rgb": torch.tensor(0.5)})
        log.log(1, {"loss": np.float32(0.75)})
        log.log(2, {"loss": 0.5, "psnr": math.inf})  # a new key appears late
        assert log.columns == ["step", "loss", "rgb", "psnr"]
    lines = (tmp_path / "scalars.csv").read_text().splitlines()
    assert lines == ["step,loss,rgb,psnr", "0,1.0,0.5,", "1,0.75,,", "2,0.5,,inf"]
    rows = read_scalars(tmp_path / "scalars.csv")
    assert rows[2] == {"step": 2, "loss": 0.5, "rgb": None, "psnr": math.inf}


def test_resume_truncates_later_rows(tmp_path):
    with ScalarLogger(tmp_path, tensorboard=False) as log:
        for step in range(10):
            log.log(step, {"loss": step / 10})
    with ScalarLogger(tmp_path, resume_step=4, tensorboard=False) as log:
        log.log(5, {"loss": -1.0, "lr": 1e-4})
    rows = read_scalars(tmp_path / "scalars.csv")
    assert [r["step"] for r in rows] == [0, 1, 2, 3, 4, 5]
    assert rows[4] == {"step": 4, "loss": 0.4, "lr": None} and rows[5] == {"step": 5, "loss": -1.0, "lr": 1e-4}


def test_resume_drops_a_torn_last_row(tmp_path):
    path = tmp_path / "scalars.csv"
    path.write_text("step,loss\n0,1.0\n1,0.9\n2,0.")  # writer killed mid-row
    with ScalarLogger(tmp_path, resume_step=10, tensorboard=False) as log:
        log.log(2, {"loss": 0.8})
    assert path.read_text() == "step,loss\n0,1.0\n1,0.9\n2,0.8\n"


def test_fresh_start_replaces_and_resume_without_file_starts(tmp_path):
    with ScalarLogger(tmp_path, tensorboard=False) as log:
        log.log(0, {"a": 1})
    with ScalarLogger(tmp_path, tensorboard=False) as log:
        log.log(0, {"b": 2})
    assert read_scalars(tmp_path / "scalars.csv") == [{"step": 0, "b": 2.0}]
    with ScalarLogger(tmp_path / "new", resume_step=3, tensorboard=False) as log:
        log.log(4, {"c": 3})
    assert read_scalars(tmp_path / "new" / "scalars.csv") == [{"step": 4, "c": 3.0}]


@pytest.mark.parametrize("step, scalars, match", [
    (-1, {"a": 1}, "non-negative integer"),
    (1.5, {"a": 1}, "non-negative integer"),
    (True, {"a": 1}, "non-negative integer"),
    (1, {"a": "x"}, "scalar 'a' at step 1 is not a number"),
    (1, {"a": torch.zeros(2)}, "is not a number"),
    (1, {"step": 3}, "reserved"),
])
def test_bad_log_calls(tmp_path, step, scalars, match):
    with ScalarLogger(tmp_path, tensorboard=False) as log:
        with pytest.raises(ImavatarError, match=match):
            log.log(step, scalars)


def test_closed_logger_and_missing_file(tmp_path):
    log = ScalarLogger(tmp_path, tensorboard=False)
    log.close()
    with pytest.raises(ImavatarError, match="closed"):
        log.log(0, {"a": 1})
    with pytest.raises(ImavatarError, match="not found"):
        read_scalars(tmp_path / "missing.csv")


@pytest.mark.skipif(HAS_TB, reason="tensorboard is installed here")
def test_tensorboard_absent(tmp_path):
    with ScalarLogger(tmp_path) as log:
        assert log.tb is None
    with pytest.raises(ImavatarError, match="install the 'tensorboard' package"):
        ScalarLogger(tmp_path, tensorboard=True)


def test_tensorboard_writer_calls(tmp_path, monkeypatch):
    calls = []

    class Writer:  # records what ScalarLogger asks of torch.utils.tensorboard.SummaryWriter
        def __init__(self, log_dir, purge_step=None):
            calls.append(("init", log_dir, purge_step))

        def add_scalar(self, tag, value, step):
            calls.append(("scalar", tag, value, step))

        def flush(self):
            pass

        def close(self):
            calls.append(("close",))

    fake = types.ModuleType("torch.utils.tensorboard")
    fake.SummaryWriter = Writer
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", fake)
    with ScalarLogger(tmp_path, resume_step=7, tensorboard=True) as log:
        log.log(8, {"loss": 0.5, "psnr": math.inf})
    assert calls == [("init", str(tmp_path), 8), ("scalar", "loss", 0.5, 8), ("close",)]
