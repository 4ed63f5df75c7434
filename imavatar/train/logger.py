"""Scalar logging to CSV (always) and TensorBoard (when the tensorboard package is installed).

CSV layout: one row per `log()` call, a `step` column and one column per scalar
name. The header grows when a new name appears: the file is rewritten once with
the extra column (earlier rows get an empty cell), so a run may add e.g. eval
metrics late without a fixed key list up front. Resuming from step s keeps the
rows with step <= s (and drops a last row cut short by a crash) and appends after
them; TensorBoard events past s are purged the same way.
"""
from __future__ import annotations

import csv
import math
import operator
import os
from collections.abc import Mapping
from pathlib import Path

from ..errors import ImavatarError

STEP = "step"


def _load_rows(path: Path) -> tuple[list[str], list[dict[str, str]]]:
    """Header and well-formed rows of a CSV log; a torn last line is left out."""
    with open(path, newline="") as f:
        text = f.read()
    if text and not text.endswith("\n"):  # the writer died in the middle of a row
        text = text[: text.rfind("\n") + 1]
    rows = list(csv.reader(text.splitlines()))
    if not rows or not rows[0] or rows[0][0] != STEP:
        return [], []
    header, good = rows[0], []
    for r in rows[1:]:
        if len(r) == len(header):
            try:
                int(r[0])
            except ValueError:
                continue
            good.append(dict(zip(header, r)))
    return header, good


def read_scalars(path) -> list[dict[str, float | int | None]]:
    """Rows of a CSV log: {"step": int, name: float or None (empty cell)}."""
    path = Path(path)
    if not path.is_file():
        raise ImavatarError(f"{path}: scalar log not found")
    header, rows = _load_rows(path)
    if not header:
        raise ImavatarError(f"{path}: not a scalar log (expected a header starting with '{STEP}')")
    return [{k: (int(v) if k == STEP else (float(v) if v != "" else None)) for k, v in r.items()} for r in rows]


def _tensorboard_writer_class():
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # torch.utils.tensorboard needs the separate tensorboard package
        return None
    return SummaryWriter


class ScalarLogger:
    """log(step, {name: value}) -> <log_dir>/scalars.csv (+ TensorBoard events in log_dir).

    resume_step: None starts a fresh log (an existing CSV is replaced); an int keeps
    the rows with step <= resume_step and appends after them.
    tensorboard: None = use it when importable, False = never, True = required.
    """

    def __init__(self, log_dir, *, resume_step: int | None = None, tensorboard: bool | None = None,
                 filename: str = "scalars.csv"):
        writer_cls = _tensorboard_writer_class() if tensorboard is not False else None
        if tensorboard is True and writer_cls is None:
            raise ImavatarError("logger: TensorBoard requested but torch.utils.tensorboard does not import "
                                "(install the 'tensorboard' package)")
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.path = self.log_dir / filename
        self.columns: list[str] = [STEP]
        rows: list[dict[str, str]] = []
        if resume_step is not None and self.path.is_file():
            header, old = _load_rows(self.path)
            if header:
                self.columns = header
                rows = [r for r in old if int(r[STEP]) <= int(resume_step)]
        self._rewrite(rows)
        self._open_for_append()

        self.tb = None
        if writer_cls is not None:
            purge = None if resume_step is None else int(resume_step) + 1
            self.tb = writer_cls(log_dir=str(self.log_dir), purge_step=purge)

    def _rewrite(self, rows: list[dict[str, str]]) -> None:
        """Write header + rows to a temp file and swap it in (a crash keeps the old file)."""
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, self.columns, restval="", lineterminator="\n")
            w.writeheader()
            w.writerows(rows)
        os.replace(tmp, self.path)

    def _open_for_append(self) -> None:
        self._file = open(self.path, "a", newline="")
        self._writer = csv.DictWriter(self._file, self.columns, restval="", lineterminator="\n")

    def log(self, step: int, scalars: Mapping[str, object]) -> None:
        """Append one row; values are anything float() accepts (numbers, 0-d tensors)."""
        if self._file is None:
            raise ImavatarError(f"{self.path}: logger is closed")
        given = step
        try:
            step = -1 if isinstance(given, bool) else operator.index(given)  # ints, numpy ints, int 0-d tensors
        except TypeError:
            step = -1
        if step < 0:
            raise ImavatarError(f"{self.path}: step must be a non-negative integer, got {given!r}")
        row: dict[str, object] = {STEP: step}
        for name, value in scalars.items():
            name = str(name)
            if name == STEP:
                raise ImavatarError(f"{self.path}: '{STEP}' is reserved for the step column")
            try:
                row[name] = float(value)
            except (TypeError, ValueError, RuntimeError):
                raise ImavatarError(f"{self.path}: scalar '{name}' at step {step} is not a number "
                                    f"({type(value).__name__})") from None
        new = [k for k in row if k not in self.columns]
        if new:
            self._file.close()
            _, rows = _load_rows(self.path)
            self.columns = self.columns + new
            self._rewrite(rows)
            self._open_for_append()
        self._writer.writerow(row)
        self._file.flush()
        if self.tb is not None:
            for name, value in row.items():
                if name != STEP and math.isfinite(value):
                    self.tb.add_scalar(name, value, step)

    def flush(self) -> None:
        if self._file is not None:
            self._file.flush()
        if self.tb is not None:
            self.tb.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
        if self.tb is not None:
            self.tb.close()
            self.tb = None

    def __enter__(self) -> "ScalarLogger":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
