"""Expression/pose parameter conventions, parsing and validation."""
from __future__ import annotations

import math

import torch
from torch import Tensor

from ..errors import ImavatarError
from .spec import JOINT_NAMES, N_EXPR, N_POSE

CANONICAL_JAW_OPEN = 0.2  # rad; IMAvatar's canonical pose opens the jaw (pitch about x)


def canonical_pose() -> Tensor:
    """IMAvatar canonical pose [15]: everything zero but the jaw opened 0.2 rad."""
    pose = torch.zeros(N_POSE)
    pose[3 * JOINT_NAMES.index("jaw")] = CANONICAL_JAW_OPEN
    return pose


def check_params(expression: Tensor, pose: Tensor, where: str = "parameters") -> None:
    """Raise a clear error for wrong shapes or non-finite values."""
    if expression.dim() != 2 or expression.shape[1] != N_EXPR:
        raise ImavatarError(f"{where}: 'expression' must be [B, {N_EXPR}], got {list(expression.shape)}")
    if pose.dim() != 2 or pose.shape[1] != N_POSE:
        raise ImavatarError(f"{where}: 'pose' must be [B, {N_POSE}] (5 joints x axis-angle), got {list(pose.shape)}")
    if expression.shape[0] != pose.shape[0]:
        raise ImavatarError(f"{where}: batch sizes differ (expression {expression.shape[0]}, pose {pose.shape[0]})")
    if not torch.isfinite(expression).all():
        raise ImavatarError(f"{where}: 'expression' contains NaN or inf")
    if not torch.isfinite(pose).all():
        raise ImavatarError(f"{where}: 'pose' contains NaN or inf")


def parse_float(text: str, what: str) -> float:
    """A finite number from CLI text; the error names `what`."""
    try:
        value = float(text)
    except ValueError:
        raise ImavatarError(f"{what}: '{text}' is not a number") from None
    if not math.isfinite(value):
        raise ImavatarError(f"{what}: value must be finite, got '{text}'")
    return value


def parse_expression(items: list[str] | None) -> Tensor:
    """['0=2.5', '3=-1'] -> expression [50]."""
    expr = torch.zeros(N_EXPR)
    for item in items or []:
        if "=" not in item:
            raise ImavatarError(f"--expression: expected INDEX=VALUE, got '{item}'")
        k, v = item.split("=", 1)
        if not k.strip().isdigit() or not 0 <= int(k) < N_EXPR:
            raise ImavatarError(f"--expression: index must be an integer in [0, {N_EXPR}), got '{k}'")
        expr[int(k)] = parse_float(v, f"--expression {k}")
    return expr


def parse_pose(items: list[str] | None, base: Tensor | None = None) -> Tensor:
    """['jaw=0.3,0,0', 'neck=0,0.2,0'] -> pose [15] (axis-angle per joint)."""
    pose = torch.zeros(N_POSE) if base is None else base.clone()
    for item in items or []:
        if "=" not in item:
            raise ImavatarError(f"--pose: expected JOINT=x,y,z with JOINT in {list(JOINT_NAMES)}, got '{item}'")
        name, vals = item.split("=", 1)
        if name not in JOINT_NAMES:
            raise ImavatarError(f"--pose: unknown joint '{name}', expected one of {list(JOINT_NAMES)}")
        parts = vals.split(",")
        if len(parts) != 3:
            raise ImavatarError(f"--pose {name}: expected 3 comma-separated values, got '{vals}'")
        j = JOINT_NAMES.index(name)
        pose[3 * j:3 * j + 3] = torch.tensor([parse_float(p, f"--pose {name}") for p in parts])
    return pose
