"""From the driver's fitted parameters to what the avatar receives.

relative (default): the avatar's neutral plus the driver's change from its own neutral,
    expression = avatar_expression + scale (psi - psi_neutral),  jaw = avatar_jaw + (jaw - jaw_neutral);
    the driver's neutral is the mean over its first frames (the first second by default), so a
    driver whose resting face is not the morphable head's zero still gives a resting avatar.
absolute: expression = scale psi, jaw = the driver's jaw.
In both, the head rotation (which the tracker puts in the neck, the global rotation staying zero)
drives the avatar's neck, the camera stays where the viewer puts it, and the gaze is copied.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import ImavatarError, check_choices, choice
from ..morphable.spec import N_EXPR, N_POSE

MODES = ("relative", "absolute")
NECK, JAW, EYES = slice(3, 6), slice(6, 9), slice(9, 15)  # in the 15 pose values


@dataclass
class RetargetConfig:
    mode: str = choice("relative", MODES)
    """relative: the driver's change from its own neutral, added to the avatar's neutral; absolute: copied"""
    expression_scale: float = 1.0
    """multiplies the transferred expression (relative: the change from the neutral)"""
    neutral_seconds: float = 1.0
    """relative: the driver's neutral is its mean expression and jaw over this many seconds of first frames"""

    def check(self) -> "RetargetConfig":
        check_choices(self)
        if not np.isfinite(self.expression_scale):
            raise ImavatarError(f"--expression-scale must be a finite number, got {self.expression_scale}")
        if not self.neutral_seconds > 0:
            raise ImavatarError(f"--neutral-seconds must be positive, got {self.neutral_seconds}")
        return self


@dataclass(frozen=True)
class Neutral:
    expression: np.ndarray  # [50]
    pose: np.ndarray  # [15] (only the jaw is used)


def zero_neutral() -> Neutral:
    return Neutral(np.zeros(N_EXPR, np.float32), np.zeros(N_POSE, np.float32))


def mean_neutral(expression: np.ndarray, pose: np.ndarray) -> Neutral:
    """The neutral of frames expression [N, 50], pose [N, 15]: their mean."""
    if len(expression) == 0:
        raise ImavatarError("retargeting: the neutral needs at least one frame with a face")
    return Neutral(np.asarray(expression, np.float64).mean(0), np.asarray(pose, np.float64).mean(0))


def retarget(expression: np.ndarray, pose: np.ndarray, cfg: RetargetConfig, driver_neutral: Neutral,
             avatar_neutral: Neutral) -> tuple[np.ndarray, np.ndarray]:
    """The driver's expression [50] and pose [15] -> the avatar's (expression [50], pose [15]) float32."""
    expression, pose = np.asarray(expression, np.float64), np.asarray(pose, np.float64)
    out_pose = np.zeros(N_POSE)
    out_pose[NECK], out_pose[EYES] = pose[NECK], pose[EYES]
    if cfg.mode == "relative":
        out_expr = avatar_neutral.expression + cfg.expression_scale * (expression - driver_neutral.expression)
        out_pose[JAW] = avatar_neutral.pose[JAW] + pose[JAW] - driver_neutral.pose[JAW]
    else:
        out_expr = cfg.expression_scale * expression
        out_pose[JAW] = pose[JAW]
    return out_expr.astype(np.float32), out_pose.astype(np.float32)
