"""Group per-frame metrics by how far a frame's expression or pose is from neutral.

The paper's extrapolation plots: metrics per bin of expression strength, jaw
opening and neck rotation. A frame is a dict {metric name: value or None}.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..errors import ImavatarError
from . import _inputs

# slices of the 15-value pose (global, neck, jaw, eye_l, eye_r axis-angles)
NECK, JAW = slice(3, 6), slice(6, 9)


def frame_scalars(expression, pose) -> dict[str, np.ndarray]:
    """Per-frame binning scalars: expression [F, n_e], pose [F, 15] -> name -> [F].

    expression_norm = |psi|_2, jaw_magnitude / neck_magnitude = rotation angle (rad)
    of the jaw / neck axis-angle.
    """
    e = _inputs.to_numpy(expression, "expression")
    p = _inputs.to_numpy(pose, "pose")
    if e.ndim != 2 or p.ndim != 2 or p.shape[1] != 15 or len(e) != len(p):
        raise ImavatarError(f"frame scalars: expected expression [F, n_e] and pose [F, 15], "
                            f"got {list(e.shape)} and {list(p.shape)}")
    return {
        "expression_norm": np.linalg.norm(e, axis=1),
        "jaw_magnitude": np.linalg.norm(p[:, JAW], axis=1),
        "neck_magnitude": np.linalg.norm(p[:, NECK], axis=1),
    }


def metric_names(frames: Sequence[Mapping[str, object]]) -> list[str]:
    """All metric keys, in order of first appearance."""
    return list(dict.fromkeys(k for f in frames for k in f))


def mean_metrics(frames: Sequence[Mapping[str, object]], names: Sequence[str] | None = None) -> dict[str, float | None]:
    """Per-metric mean over the frames that have a value (None or a missing key is skipped).

    An infinite PSNR in any frame makes that mean infinite; a metric no frame has is None.
    """
    names = metric_names(frames) if names is None else names
    out: dict[str, float | None] = {}
    for name in names:
        vals = [float(f[name]) for f in frames if f.get(name) is not None]
        out[name] = float(np.mean(vals)) if vals else None
    return out


def bin_edges(values, bins: int | Sequence[float]) -> np.ndarray:
    """Edges [N + 1]: N equal-width bins spanning the values, or the given increasing edges."""
    v = np.asarray(values, dtype=np.float64)
    if isinstance(bins, (int, np.integer)):
        if bins < 1:
            raise ImavatarError(f"bins: expected a positive number of bins, got {bins}")
        lo, hi = float(v.min()), float(v.max())
        if lo == hi:  # all frames alike: one unit-wide span centred on the value
            lo, hi = lo - 0.5, hi + 0.5
        return np.linspace(lo, hi, int(bins) + 1)
    edges = np.asarray(bins, dtype=np.float64)
    if edges.ndim != 1 or len(edges) < 2 or not np.all(np.diff(edges) > 0) or not np.isfinite(edges).all():
        raise ImavatarError(f"bins: expected at least 2 finite, strictly increasing edges, got {list(edges)}")
    return edges


def bin_metrics(frames: Sequence[Mapping[str, object]], values, bins: int | Sequence[float] = 5) -> list[dict]:
    """Mean metrics per bin of a per-frame scalar.

    frames: F metric dicts; values: [F] scalar per frame (e.g. frame_scalars()[...]).
    bins: a count (equal width between min and max) or explicit edges; frames outside
    explicit edges are left out. Bins are [lo, hi), the last one [lo, hi].
    Returns [{"lo", "hi", "count", "mean": {metric: value or None}}] per bin; every
    bin lists every metric, None where the bin has no value for it.
    """
    v = _inputs.to_numpy(values, "bin values")
    if v.ndim != 1 or len(v) != len(frames):
        raise ImavatarError(f"bin values: expected one value per frame ({len(frames)}), got shape {list(v.shape)}")
    if len(v) == 0:
        raise ImavatarError("bin values: no frames to bin")
    if not np.isfinite(v).all():
        raise ImavatarError("bin values: contain NaN or infinite values")
    edges = bin_edges(v, bins)
    # index of the bin of each value; the top edge belongs to the last bin
    idx = np.searchsorted(edges, v, side="right") - 1
    idx[v == edges[-1]] = len(edges) - 2
    names = metric_names(frames)
    out = []
    for b in range(len(edges) - 1):
        members = [frames[i] for i in np.nonzero(idx == b)[0]]
        out.append({"lo": float(edges[b]), "hi": float(edges[b + 1]), "count": len(members),
                    "mean": mean_metrics(members, names)})
    return out


