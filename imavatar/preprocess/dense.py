"""Dense correspondences: every face-mesh point as a fixed surface point of the built-in topology.

The 68 keypoints use a handful of the face mesh's 478 points. For the heads on the built-in
identity space's topology (builtin:space and builtin:0, the same 6,847 vertices) each of the face
mesh's 468 vertices is instead matched to a fixed point of that topology: a combination of n
vertices with weights summing to 1 (`dense_landmarks.npz`, fitted on renders of training-range
subjects by scripts/calibrate_dense_landmarks.py, with each point's measured error), so the
tracker can fit the shape to all of them (`tracking.fit_landmarks(..., dense=...)`).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import ImavatarError
from .landmarks import N_MEDIAPIPE

DENSE_TABLE = Path(__file__).with_name("dense_landmarks.npz")


@dataclass(frozen=True)
class DenseTable:
    point: np.ndarray  # [D] face-mesh rows used
    index: np.ndarray  # [D, n] topology vertex ids
    weight: np.ndarray  # [D, n] float64, rows sum to 1
    rms_px: np.ndarray  # [D] held-out error of each point at 256 px (all of it)
    subject_rms_px: np.ndarray  # [D] its part common to a subject's frames (what biases the identity)
    vertices: int  # vertex count of the topology the table is for

    def reliability(self, floor_px: float = 0.5) -> np.ndarray:
        """[D] loss weights ~ 1 / (the point's identity-level error)^2, mean 1."""
        w = 1.0 / np.maximum(self.subject_rms_px.astype(np.float64), floor_px) ** 2
        return w / w.mean()

    def observe(self, mesh: np.ndarray) -> np.ndarray:
        """Face-mesh points [..., 478, 2] -> the table's observations [..., D, 2]."""
        mesh = np.asarray(mesh)
        if mesh.ndim < 2 or mesh.shape[-2] != N_MEDIAPIPE:
            raise ImavatarError(f"dense points: face mesh must be [..., {N_MEDIAPIPE}, 2], got {list(mesh.shape)}")
        return mesh[..., self.point, :]


def check_table(t: DenseTable, source: str) -> DenseTable:
    D = len(t.point)
    ok = (t.index.ndim == 2 and t.index.shape[0] == D and t.weight.shape == t.index.shape
          and t.rms_px.shape == (D,) and t.subject_rms_px.shape == (D,)
          and t.point.min(initial=0) >= 0 and t.point.max(initial=0) < N_MEDIAPIPE
          and t.index.min(initial=0) >= 0 and t.index.max(initial=0) < t.vertices
          and np.allclose(t.weight.sum(1), 1, atol=1e-5) and np.isfinite(t.weight).all())
    if not ok:
        raise ImavatarError(f"{source}: expected point [D], index and weight [D, n] (rows of weight summing to 1, "
                            f"vertex ids below {t.vertices}), rms_px [D]; got {list(t.point.shape)}, "
                            f"{list(t.index.shape)}, {list(t.weight.shape)}, {list(t.rms_px.shape)}")
    return t


@lru_cache(maxsize=None)
def dense_table(path: str | None = None) -> DenseTable:
    """The calibrated table (the package's, or the npz at `path`)."""
    p = Path(path) if path else DENSE_TABLE
    try:
        with np.load(p, allow_pickle=False) as z:
            t = DenseTable(z["point"].astype(np.int64), z["index"].astype(np.int64), z["weight"].astype(np.float64),
                           z["rms_px"].astype(np.float64), z["subject_rms_px"].astype(np.float64), int(z["vertices"]))
    except (OSError, KeyError, ValueError) as e:
        raise ImavatarError(f"{p}: cannot read the dense correspondence table ({e}); "
                            "regenerate it with scripts/calibrate_dense_landmarks.py") from e
    return check_table(t, str(p))


def fits_topology(table: DenseTable, num_vertices: int) -> bool:
    """Whether a head of `num_vertices` vertices is on the table's topology."""
    return int(num_vertices) == table.vertices
