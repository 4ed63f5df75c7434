"""Layer 1: FLAME-structured morphable heads (skinning math, module, readers, built-in head)."""
from .head import FLAME_SCALE, HeadOutput, MorphableHead
from .params import canonical_pose, check_params, parse_expression, parse_pose
from .builtin import build_builtin_head
from .builtin.expressions import EXPRESSION_NAMES
from .spec import JOINT_NAMES, N_EXPR, N_JOINTS, N_LANDMARKS, N_POSE, N_POSE_FEATURES, PARENTS, HeadSpec

__all__ = [
    "build_builtin_head", "EXPRESSION_NAMES", "FLAME_SCALE", "HeadOutput", "MorphableHead", "HeadSpec", "canonical_pose", "check_params",
    "parse_expression", "parse_pose", "JOINT_NAMES", "N_EXPR", "N_JOINTS", "N_LANDMARKS", "N_POSE",
    "N_POSE_FEATURES", "PARENTS",
]
