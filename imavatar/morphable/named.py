"""Expression and pose values by name: the one `NAME=VALUE` vocabulary of `--set` in every command and the viewer.

Names:
  expr0 .. expr49                      expression coefficients
  <joint>_pitch / _yaw / _roll         axis-angle components about x / y / z of a joint,
                                       joint in head (FLAME's global), neck, jaw, eye_l, eye_r
  eyes_pitch / eyes_yaw / eyes_roll    both eyes at once (reads the left eye)
For a rotation about one axis the components are exactly Euler angles (radians); jaw
opening is a positive jaw_pitch. Values pass through unchanged to the head's pose vector,
so a sequence's pose round-trips exactly through named values.
"""
from __future__ import annotations

import torch

from ..errors import ImavatarError
from .params import parse_expression, parse_float, parse_pose
from .spec import JOINT_NAMES, N_EXPR

AXES = ("pitch", "yaw", "roll")  # x, y, z
JOINT_ALIASES = {"head": "global", "neck": "neck", "jaw": "jaw", "eye_l": "eye_l", "eye_r": "eye_r"}
EXPR_NAMES = tuple(f"expr{k}" for k in range(N_EXPR))
POSE_NAMES = tuple(f"{alias}_{axis}" for alias in JOINT_ALIASES for axis in AXES)
EYES_NAMES = tuple(f"eyes_{axis}" for axis in AXES)
PARAM_NAMES = EXPR_NAMES + POSE_NAMES + EYES_NAMES
NAMES_SUMMARY = "expr0..expr49, head_/neck_/jaw_/eye_l_/eye_r_/eyes_ + pitch/yaw/roll"  # for help texts


def valid_names_text() -> str:
    """A compact list of every valid parameter name, for error messages."""
    return "expr0..expr49, " + ", ".join(POSE_NAMES + EYES_NAMES)


def check_name(name: str, where: str = "--set") -> None:
    if name not in PARAM_NAMES:
        raise ImavatarError(f"{where}: unknown parameter '{name}'; valid names: {valid_names_text()}")


def pose_slots(name: str) -> list[int]:
    """Indices into the pose vector [15] written by a pose/eyes parameter name."""
    joint, _, axis = name.rpartition("_")
    a = AXES.index(axis)
    if joint == "eyes":
        return [3 * JOINT_NAMES.index("eye_l") + a, 3 * JOINT_NAMES.index("eye_r") + a]
    return [3 * JOINT_NAMES.index(JOINT_ALIASES[joint]) + a]


def get_value(expression, pose, name: str, where: str = "parameter") -> float:
    """The named value of an expression [50] and pose [15] (numpy arrays or tensors)."""
    check_name(name, where)
    if name in EXPR_NAMES:
        return float(expression[int(name[4:])])
    return float(pose[pose_slots(name)[0]])


def set_value(expression, pose, name: str, value: float, where: str = "parameter") -> None:
    """Writes the named value into expression [50] or pose [15] in place (numpy arrays or tensors)."""
    check_name(name, where)
    if name in EXPR_NAMES:
        expression[int(name[4:])] = value
    else:
        pose[pose_slots(name)] = value


def parse_sets(items: list[str] | None, where: str = "--set") -> list[tuple[str, float]]:
    """['expr0=2.5', 'jaw_pitch=0.35'] -> [(name, value)], with clear errors."""
    out = []
    for item in items or []:
        if "=" not in item:
            raise ImavatarError(f"{where}: expected NAME=VALUE, got '{item}'; valid names: {valid_names_text()}")
        name, text = (s.strip() for s in item.split("=", 1))
        check_name(name, where)
        out.append((name, parse_float(text, f"{where} {name}")))
    return out


def legacy_sets(expression: list[str] | None, pose: list[str] | None) -> list[tuple[str, float]]:
    """The older `--expression INDEX=VALUE` and `--pose JOINT=x,y,z` items as named values, in that order.

    Each item goes through parse_expression / parse_pose alone, so it keeps their checks and messages."""
    out = []
    for item in expression or []:
        vector = parse_expression([item])  # validates the item first
        k = int(item.split("=", 1)[0])
        out.append((f"expr{k}", float(vector[k])))
    by_joint = {joint: alias for alias, joint in JOINT_ALIASES.items()}
    for item in pose or []:
        vector = parse_pose([item])
        joint = item.split("=", 1)[0]
        j = JOINT_NAMES.index(joint)
        out += [(f"{by_joint[joint]}_{axis}", float(vector[3 * j + a])) for a, axis in enumerate(AXES)]
    return out


def with_sets(expression, pose, sets: list[tuple[str, float]]) -> tuple[torch.Tensor, torch.Tensor]:
    """Copies of expression [50] and pose [15] (float32 tensors) with the named values written over them."""
    expression = torch.as_tensor(expression, dtype=torch.float32).clone()
    pose = torch.as_tensor(pose, dtype=torch.float32).clone()
    for name, value in sets:
        set_value(expression, pose, name, value)
    return expression, pose
