"""Metric reports: JSON that survives inf/NaN, markdown tables and plain-text ones for a terminal.

JSON has no inf or NaN. We write +inf / -inf as the strings "inf" / "-inf" (a
perfect PSNR stays distinguishable from a missing value) and NaN as null;
`read_metrics_json` turns the strings back into floats.
"""
from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..errors import ImavatarError

_INF_STRINGS = {"inf": math.inf, "-inf": -math.inf}


def to_jsonable(obj):
    """Plain JSON-safe structure: numpy/torch scalars and arrays to numbers and lists, inf to strings."""
    if hasattr(obj, "detach") and hasattr(obj, "cpu"):  # torch tensor
        obj = obj.detach().cpu().numpy()
    if isinstance(obj, np.ndarray):
        return [to_jsonable(x) for x in obj.tolist()] if obj.ndim else to_jsonable(obj.item())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, bool) or obj is None or isinstance(obj, (int, str)):
        return obj
    if isinstance(obj, float):
        if math.isnan(obj):
            return None
        if math.isinf(obj):
            return "inf" if obj > 0 else "-inf"
        return obj
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, os.PathLike):
        return os.fspath(obj)
    raise ImavatarError(f"metrics JSON: cannot write a value of type {type(obj).__name__}")


def _from_json(obj):
    if isinstance(obj, str) and obj in _INF_STRINGS:
        return _INF_STRINGS[obj]
    if isinstance(obj, dict):
        return {k: _from_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_from_json(v) for v in obj]
    return obj


def write_metrics_json(path, data) -> Path:
    """Write data (dicts, lists, numbers, arrays) as indented JSON; returns the path."""
    path = Path(path)
    text = json.dumps(to_jsonable(data), indent=2, allow_nan=False)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text + "\n")
    os.replace(tmp, path)  # readers never see half a report
    return path


def read_metrics_json(path):
    """Read a file written by write_metrics_json ("inf"/"-inf" back to floats, null stays None)."""
    path = Path(path)
    try:
        return _from_json(json.loads(path.read_text()))
    except FileNotFoundError:
        raise ImavatarError(f"{path}: metrics file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise ImavatarError(f"{path}: not a valid metrics JSON file ({err})") from None


def format_value(v, digits: int = 4) -> str:
    """Table cell: 4 significant digits, 'inf', '-' for missing or NaN."""
    if v is None:
        return "-"
    if isinstance(v, (bool, str)):
        return str(v)
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if math.isnan(v):
        return "-"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return f"{v:.{digits}g}"


def markdown_table(rows: Sequence[Mapping[str, object]], columns: Sequence[str] | None = None,
                   digits: int = 4) -> str:
    """GitHub markdown table, one row per dict; columns default to all keys in order of appearance."""
    if columns is None:
        columns = list(dict.fromkeys(k for r in rows for k in r))
    lines = ["| " + " | ".join(columns) + " |", "|" + "|".join("---" for _ in columns) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(format_value(r.get(c), digits) for c in columns) + " |")
    return "\n".join(lines) + "\n"


def text_table(rows: Sequence[Mapping[str, object]], columns: Sequence[str] | None = None, digits: int = 4) -> str:
    """Plain-text table for a terminal, one row per dict: the first column left-aligned, the others right-aligned."""
    if columns is None:
        columns = list(dict.fromkeys(k for r in rows for k in r))
    cells = [list(columns)] + [[format_value(r.get(c), digits) for c in columns] for r in rows]
    widths = [max(len(line[i]) for line in cells) for i in range(len(columns))]
    lines = ["  ".join(cell.ljust(w) if i == 0 else cell.rjust(w) for i, (cell, w) in enumerate(zip(line, widths)))
             for line in cells]
    return "\n".join(line.rstrip() for line in lines) + "\n"


def binned_table(bins: Sequence[Mapping[str, object]], scalar_name: str, metrics: Sequence[str] | None = None,
                 digits: int = 4) -> str:
    """Markdown table of `binning.bin_metrics` output: a range column, count, then the mean metrics."""
    if metrics is None:
        metrics = list(dict.fromkeys(k for b in bins for k in b["mean"]))
    rows = [{scalar_name: f"[{format_value(b['lo'], digits)}, {format_value(b['hi'], digits)}]",
             "count": b["count"], **{m: b["mean"].get(m) for m in metrics}} for b in bins]
    return markdown_table(rows, [scalar_name, "count", *metrics], digits)


def write_markdown(path, text: str) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path
