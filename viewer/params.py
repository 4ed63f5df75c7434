"""Slider state: the 50 expression coefficients and the 15 pose values, by name.

The names (used by `--set`, scripts, the UI and the status file) are the library's:
imavatar.morphable.named, which every `imavatar` command with `--set` shares.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from imavatar.errors import ImavatarError
from imavatar.morphable import EXPRESSION_NAMES, N_EXPR, N_POSE
from imavatar.morphable.named import (EXPR_NAMES, PARAM_NAMES, POSE_NAMES, check_name, get_value, parse_sets,
                                      set_value, valid_names_text)

__all__ = ["AvatarState", "EXPR_NAMES", "PARAM_NAMES", "POSE_NAMES", "apply_sets", "check_name", "expression_labels",
           "parse_sets", "random_expression", "slider_range", "state_from_entry", "valid_names_text"]


def expression_labels(head_name: str) -> tuple[str, ...]:
    """Slider labels of the 50 coefficients: the built-in heads' components have names
    ('expr0 smile'); FLAME's are unnamed PCA directions ('expr0')."""
    if head_name.startswith("builtin:"):
        return tuple(f"{n} {label}" for n, label in zip(EXPR_NAMES, EXPRESSION_NAMES))
    return EXPR_NAMES


# Slider ranges without a training distribution. Expression coefficients are in units of
# the blendshape basis (FLAME's are roughly unit variance); poses in radians. Chosen well
# beyond what faces normally do so extrapolation can be explored.
DEFAULT_EXPR_RANGE = (-4.0, 4.0)
DEFAULT_POSE_RANGES = {
    "head": (-1.2, 1.2), "neck": (-1.0, 1.0), "jaw": (-0.3, 0.9), "eye_l": (-0.6, 0.6),
    "eye_r": (-0.6, 0.6), "eyes": (-0.6, 0.6),
}
JAW_NON_PITCH_RANGE = (-0.3, 0.3)
EXTRAPOLATION_FACTOR = 2.0  # slider half-width = this x the training range's half-width


@dataclass
class AvatarState:
    """What the sliders show: expression [50] and pose [15] (float32)."""

    expression: np.ndarray = field(default_factory=lambda: np.zeros(N_EXPR, np.float32))
    pose: np.ndarray = field(default_factory=lambda: np.zeros(N_POSE, np.float32))

    def __post_init__(self) -> None:
        self.expression = np.asarray(self.expression, np.float32).reshape(N_EXPR).copy()
        self.pose = np.asarray(self.pose, np.float32).reshape(N_POSE).copy()

    def copy(self) -> "AvatarState":
        return AvatarState(self.expression, self.pose)

    def key(self) -> bytes:
        """Exact identity of the state (equal keys -> identical renders)."""
        return self.expression.tobytes() + self.pose.tobytes()

    def get(self, name: str) -> float:
        return get_value(self.expression, self.pose, name)

    def set(self, name: str, value: float) -> None:
        set_value(self.expression, self.pose, name, value)

    def values(self) -> dict[str, float]:
        return {n: self.get(n) for n in EXPR_NAMES + POSE_NAMES}


def apply_sets(state: AvatarState, sets: list[tuple[str, float]]) -> AvatarState:
    state = state.copy()
    for name, value in sets:
        state.set(name, value)
    return state


def state_from_entry(entry: dict, base: AvatarState, where: str) -> AvatarState:
    """A script entry {"expr0": 2.5, ..., "expression": [50], "pose": [15]} on top of `base`.

    Full vectors are applied first, then named values; other keys are the caller's
    (camera, view) and are ignored here.
    """
    state = base.copy()
    for key, n in (("expression", N_EXPR), ("pose", N_POSE)):
        if key in entry:
            arr = np.asarray(entry[key], dtype=np.float64) if isinstance(entry[key], list) else None
            if arr is None or arr.shape != (n,) or not np.isfinite(arr).all():
                raise ImavatarError(f"{where}: field '{key}' must be a list of {n} finite numbers")
            setattr(state, key, arr.astype(np.float32))
    for name, value in entry.items():
        if name in ("expression", "pose", "camera", "view"):
            continue
        check_name(name, where)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ImavatarError(f"{where}: parameter '{name}' must be a finite number, got {value!r}")
        state.set(name, float(value))
    return state


def default_range(name: str) -> tuple[float, float]:
    if name in EXPR_NAMES:
        return DEFAULT_EXPR_RANGE
    joint, _, axis = name.rpartition("_")
    if joint == "jaw" and axis != "pitch":
        return JAW_NON_PITCH_RANGE
    return DEFAULT_POSE_RANGES[joint]


def slider_range(name: str, training: tuple[float, float] | None) -> tuple[float, float]:
    """The slider's range: the default range, widened to EXTRAPOLATION_FACTOR x the training range."""
    lo, hi = default_range(name)
    if training is not None:
        t_lo, t_hi = training
        mid, half = 0.5 * (t_lo + t_hi), 0.5 * (t_hi - t_lo)
        lo, hi = min(lo, mid - EXTRAPOLATION_FACTOR * half), max(hi, mid + EXTRAPOLATION_FACTOR * half)
    return float(lo), float(hi)


def random_expression(rng: np.random.Generator, count: int, std: np.ndarray | None) -> np.ndarray:
    """count coefficients ~ N(0, std): the training spread when known, else unit variance."""
    scale = np.ones(count) if std is None else np.maximum(np.asarray(std)[:count], 1e-3)
    return (rng.normal(size=count) * scale).astype(np.float32)
