"""Slider state: the 50 expression coefficients and the 15 pose values, by name.

Names (used by `--set`, scripts, the UI and the status file):
  expr0 .. expr49                      expression coefficients
  <joint>_pitch / _yaw / _roll         axis-angle components about x / y / z of a joint,
                                       joint in head (FLAME's global), neck, jaw, eye_l, eye_r
  eyes_pitch / eyes_yaw / eyes_roll    both eyes at once (reads the left eye)
For a rotation about one axis the components are exactly Euler angles (radians); jaw
opening is a positive jaw_pitch. Values pass through unchanged to the head's pose vector,
so a sequence's pose round-trips exactly through the sliders.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from imavatar.errors import ImavatarError
from imavatar.morphable import EXPRESSION_NAMES, JOINT_NAMES, N_EXPR, N_POSE
from imavatar.morphable.params import parse_float

AXES = ("pitch", "yaw", "roll")  # x, y, z
JOINT_ALIASES = {"head": "global", "neck": "neck", "jaw": "jaw", "eye_l": "eye_l", "eye_r": "eye_r"}
EXPR_NAMES = tuple(f"expr{k}" for k in range(N_EXPR))
POSE_NAMES = tuple(f"{alias}_{axis}" for alias in JOINT_ALIASES for axis in AXES)
EYES_NAMES = tuple(f"eyes_{axis}" for axis in AXES)
PARAM_NAMES = EXPR_NAMES + POSE_NAMES + EYES_NAMES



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


def valid_names_text() -> str:
    """A compact list of every valid parameter name, for error messages."""
    return "expr0..expr49, " + ", ".join(POSE_NAMES + EYES_NAMES)


def _pose_slots(name: str) -> list[int]:
    """Indices into the pose vector [15] written by a pose/eyes parameter name."""
    joint, _, axis = name.rpartition("_")
    a = AXES.index(axis)
    if joint == "eyes":
        return [3 * JOINT_NAMES.index("eye_l") + a, 3 * JOINT_NAMES.index("eye_r") + a]
    return [3 * JOINT_NAMES.index(JOINT_ALIASES[joint]) + a]


def check_name(name: str, where: str = "--set") -> None:
    if name not in PARAM_NAMES:
        raise ImavatarError(f"{where}: unknown parameter '{name}'; valid names: {valid_names_text()}")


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
        check_name(name, "parameter")
        if name in EXPR_NAMES:
            return float(self.expression[int(name[4:])])
        return float(self.pose[_pose_slots(name)[0]])

    def set(self, name: str, value: float) -> None:
        check_name(name, "parameter")
        if name in EXPR_NAMES:
            self.expression[int(name[4:])] = value
        else:
            self.pose[_pose_slots(name)] = value

    def values(self) -> dict[str, float]:
        return {n: self.get(n) for n in EXPR_NAMES + POSE_NAMES}


def parse_value(text: str, name: str, where: str = "--set") -> float:
    return parse_float(text, f"{where} {name}")


def parse_sets(items: list[str] | None) -> list[tuple[str, float]]:
    """['expr0=2.5', 'jaw_pitch=0.35'] -> [(name, value)], with clear errors."""
    out = []
    for item in items or []:
        if "=" not in item:
            raise ImavatarError(f"--set: expected NAME=VALUE, got '{item}'; valid names: {valid_names_text()}")
        name, text = (s.strip() for s in item.split("=", 1))
        check_name(name)
        out.append((name, parse_value(text, name)))
    return out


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
