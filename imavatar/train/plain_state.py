"""Training state <-> a tree that torch's weights-only unpickler accepts.

`torch.load(weights_only=True)` rebuilds tensors, dicts, lists, tuples, sets and
plain scalars/strings/bytes, and calls nothing else, so a checkpoint written as such
a tree is safe to open whoever wrote it. The state we save also holds numpy arrays
(head spec, training parameter ranges, intrinsics) and numpy scalars; `to_plain`
turns an array into a one-key dict `{NDARRAY_TAG: tensor}` (or, for arrays torch
cannot hold such as strings, `{NDARRAY_TAG: nested list, "dtype": str}`), and
`from_plain` turns such dicts back, so the state comes back with the types it had.
"""
from __future__ import annotations

import numpy as np
import torch

from ..errors import ImavatarError

NDARRAY_TAG = "__ndarray__"
_TORCH_DTYPES = (np.bool_, np.uint8, np.int8, np.int16, np.int32, np.int64, np.float16, np.float32, np.float64,
                 np.complex64, np.complex128)


def to_plain(value, where: str = "state"):
    """A copy of `value` made of tensors, containers and plain scalars; raises for anything else."""
    if isinstance(value, torch.Tensor) or value is None or isinstance(value, (bool, int, float, complex, str, bytes)):
        return value
    if isinstance(value, np.ndarray):
        if value.dtype.type in _TORCH_DTYPES:
            return {NDARRAY_TAG: torch.from_numpy(np.ascontiguousarray(value).copy())}
        if value.dtype.kind in "USb":
            return {NDARRAY_TAG: value.tolist(), "dtype": value.dtype.str}
        raise ImavatarError(f"{where}: cannot save a numpy array of dtype {value.dtype} in a checkpoint")
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, (str, int)):
                raise ImavatarError(f"{where}: checkpoint keys must be strings or ints, got {type(k).__name__}")
            out[k] = to_plain(v, f"{where}.{k}")
        return out
    if isinstance(value, (list, tuple)):
        return type(value)(to_plain(v, f"{where}[{i}]") for i, v in enumerate(value))
    if isinstance(value, (set, frozenset)):
        return type(value)(to_plain(v, where) for v in value)
    raise ImavatarError(f"{where}: a {type(value).__name__} cannot be saved in a checkpoint "
                        "(save plain values, tensors or numpy arrays)")


def from_plain(value):
    """Inverse of to_plain: tagged dicts become numpy arrays again."""
    if isinstance(value, dict):
        if NDARRAY_TAG in value and set(value) <= {NDARRAY_TAG, "dtype"}:
            data = value[NDARRAY_TAG]
            if isinstance(data, torch.Tensor):
                return data.numpy()
            return np.array(data, dtype=np.dtype(value.get("dtype", "<U0")))
        return {k: from_plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(from_plain(v) for v in value)
    return value
