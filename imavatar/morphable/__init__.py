"""Layer 1: FLAME-structured morphable heads (skinning math, module, readers, built-in head).

The built-in head (`build_builtin_head`, `EXPRESSION_NAMES`) is imported on first use, so the
skinning math and the module load without its mesh tools (scikit-image).
"""
from .head import FLAME_SCALE, HeadOutput, MorphableHead
from .params import canonical_pose, check_params, parse_expression, parse_pose
from .spec import JOINT_NAMES, N_EXPR, N_JOINTS, N_LANDMARKS, N_POSE, N_POSE_FEATURES, PARENTS, HeadSpec

__all__ = [
    "build_builtin_head", "EXPRESSION_NAMES", "FLAME_SCALE", "HeadOutput", "MorphableHead", "HeadSpec", "canonical_pose", "check_params",
    "parse_expression", "parse_pose", "JOINT_NAMES", "N_EXPR", "N_JOINTS", "N_LANDMARKS", "N_POSE",
    "N_POSE_FEATURES", "PARENTS",
]


def __getattr__(name: str):
    if name == "build_builtin_head":
        from .builtin import build_builtin_head
        return build_builtin_head
    if name == "EXPRESSION_NAMES":
        from .builtin.expressions import EXPRESSION_NAMES
        return EXPRESSION_NAMES
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
