"""Keyframes from a FLAME parameter sequence (the authors' flame_params.json)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..errors import ImavatarError
from .gltf import Keyframes
from .rig import ExportRig, joint_locals, morph_weights

FPS = 25.0


def read_flame_params(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """A flame_params.json file (or the sequence folder holding one) ->
    expression [T, 50], pose [T, 15] in float64; images are not needed."""
    from ..data.format import read_parameters

    try:
        expr, pose = read_parameters(path)
    except ImavatarError as err:
        raise ImavatarError(f"--animation: {err}") from None
    return expr.astype(np.float64), pose.astype(np.float64)


def continuous_quaternions(R: np.ndarray) -> np.ndarray:
    """Rotation matrices [T, 3, 3] -> quaternions [T, 4] (x, y, z, w), signs chosen so
    consecutive keys are on the same hemisphere (no flips under interpolation)."""
    q = Rotation.from_matrix(R).as_quat()
    for t in range(1, len(q)):
        if np.dot(q[t], q[t - 1]) < 0:
            q[t] = -q[t]
    return q


def keyframes(rig: ExportRig, expression: np.ndarray, pose: np.ndarray, correctives: bool,
              fps: float = FPS) -> Keyframes:
    """expression [T, >=K], pose [T, 15] -> one key per frame at `fps`."""
    if expression.ndim != 2 or pose.ndim != 2 or pose.shape[1] != 15 or len(expression) != len(pose):
        raise ImavatarError(f"animation: expected expression [T, 50] and pose [T, 15], got "
                            f"{list(expression.shape)} and {list(pose.shape)}")
    T = len(pose)
    rots, trans, weights = np.zeros((T, 5, 3, 3)), np.zeros((T, 5, 3)), []
    for t in range(T):
        e = expression[t, :rig.num_expressions]
        rots[t], trans[t] = joint_locals(rig, e, pose[t])
        weights.append(morph_weights(rig, e, pose[t], correctives))
    quats = np.stack([continuous_quaternions(rots[:, j]) for j in range(5)], 1)  # [T, 5, 4]
    return Keyframes(times=np.arange(T) / fps, weights=np.stack(weights), rotations=quats, translations=trans)
