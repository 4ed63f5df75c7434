"""The export rig: an avatar's mesh with its blendshapes, correctives and skeleton, as
standard glTF skinning sees them.

glTF poses a vertex as  x = sum_j w_j G_j IBM_j (v + sum_k m_k D_k)  with G_j the joint
node's global transform, IBM_j a constant inverse bind matrix and m_k morph weights.

* A FLAME head (builtin:K, FLAME files) is exactly that with v = the rest template,
  IBM_j = translate(-J_j(0)), morph weights = expression and rest-relative pose features.
* A trained IMAvatar deforms canonical points by Eq. 5,
  x_d = sum_j W_j A_j(theta, J(psi)) A_j(theta_c, J(0))^-1 (x_c + E psi + P (f(theta) - f(theta_c))).
  The per-joint constant A_j(theta_c)^-1 folds into the inverse bind matrix and
  -P f(theta_c) into the vertices, so the export stays exact: the vertices are stored in the
  canonical (bind) pose, while the skeleton's rest pose -- every joint rotation zero --
  is FLAME's (jaw closed). Re-posing the vertices into the rest pose instead would blend the
  jaw's canonical transform into its neighbours' and could not be exact where weights mix.

FLAME regresses its joints from the expressed template, J(psi) = J(0) + D psi, which glTF
joints cannot follow through morph weights. The exact correction is a translation of each
joint node: t_j = (J_j(0) - J_parent(0)) + (I - R_j) D_j psi (derivation in `joint_locals`);
it vanishes at rest rotation or zero expression. Everything here is in metres (imavatar
units / `unit`), the glTF convention.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from ..morphable import lbs as L
from ..morphable.spec import JOINT_NAMES, N_JOINTS, PARENTS

POSE_FEATURE_JOINTS = JOINT_NAMES[1:]  # the pose features are (R_j - I) of neck, jaw, eye_l, eye_r


@dataclass
class ExportRig:
    """A skinned, morphable mesh in metres. V vertices, F faces, K expressions."""

    vertices: np.ndarray  # [V, 3] bind-pose positions (morph offsets are added to these)
    faces: np.ndarray  # [F, 3]
    E: np.ndarray  # [V, K, 3] expression morph targets (weight = expression coefficient)
    P: np.ndarray  # [V, 36, 3] pose-corrective morph targets (weight = rest-relative pose feature)
    W: np.ndarray  # [V, 5] skinning weights, rows sum to 1
    colors: np.ndarray  # [V, 3] sRGB in [0, 1]
    rest_joints: np.ndarray  # [5, 3] J(0): joint locations at zero expression
    joint_expr_dirs: np.ndarray  # [5, K, 3] D: dJ / d psi
    bind: np.ndarray  # [5, 4, 4] bone transform rest -> bind pose (identity for a FLAME head)
    unit: float  # imavatar units per metre
    source: str
    bind_pose: str  # "rest" (FLAME heads) or "canonical" (trained avatars)
    canonical: np.ndarray | None = None  # [V, 3] canonical points (where texture fields are sampled)

    @property
    def num_expressions(self) -> int:
        return int(self.E.shape[1])

    def subset(self, index: np.ndarray, faces: np.ndarray) -> "ExportRig":
        """The rig on the vertices `index` [V'] with new faces [F', 3] (e.g. after UV seams split)."""
        pick = lambda a: None if a is None else a[index]  # noqa: E731
        return ExportRig(self.vertices[index], faces, self.E[index], self.P[index], self.W[index],
                         self.colors[index], self.rest_joints, self.joint_expr_dirs, self.bind, self.unit,
                         self.source, self.bind_pose, pick(self.canonical))

    def rest_offsets(self) -> np.ndarray:
        """Joint node translations of the rest pose [5, 3]: offsets from the parent joint."""
        out = self.rest_joints.copy()
        out[1:] -= self.rest_joints[PARENTS[1:]]
        return out

    def inverse_bind_matrices(self) -> np.ndarray:
        """IBM_j = translate(-J_j(0)) . bind_j^-1  [5, 4, 4] (row-major)."""
        return _translate(-self.rest_joints) @ np.linalg.inv(self.bind)


def _translate(t: np.ndarray) -> np.ndarray:
    """t: [J, 3] -> [J, 4, 4]"""
    out = np.tile(np.eye(4), (t.shape[0], 1, 1))
    out[:, :3, 3] = t
    return out


def _rotations(pose: np.ndarray) -> np.ndarray:
    """pose [15] axis-angle -> [5, 3, 3] float64"""
    rv = torch.as_tensor(np.asarray(pose, np.float64).reshape(1, N_JOINTS, 3))
    return L.batch_rodrigues(rv)[0].numpy()


def pose_feature_weights(pose: np.ndarray) -> np.ndarray:
    """Morph weights of the 36 pose-corrective targets: (R_j - I) flattened row-major for
    neck, jaw, eye_l, eye_r, i.e. FLAME's features relative to the rest pose. pose [15] -> [36]"""
    R = torch.as_tensor(_rotations(pose))[None]
    return L.pose_features(R)[0].numpy()


def joint_locals(rig: ExportRig, expression: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local rotation [5, 3, 3] and translation [5, 3] of each joint node that make glTF
    skinning equal FLAME's A_j(theta, J(psi)).

    With IBM_j = translate(-J_j(0)) . bind_j^-1 the joint's global transform must be
    G_j = A_j(theta, J(psi)) translate(J_j(0)) = [Rg_j | p_j - Rg_j dJ_j], p_j the posed joint,
    Rg_j the chained rotation, dJ = D psi. Its local part relative to the parent is the pose
    rotation R_j and the translation (J_j(0) - J_parent(0)) + (I - R_j) dJ_j.
    expression: [K] (K <= rig's), pose: [15]
    """
    expression = np.asarray(expression, np.float64)
    K = expression.shape[0]
    R = _rotations(pose)
    dJ = np.einsum("jkd,k->jd", rig.joint_expr_dirs[:, :K].astype(np.float64), expression)  # [5, 3]
    t = rig.rest_offsets().astype(np.float64) + dJ - np.einsum("jrc,jc->jr", R, dJ)
    return R, t


def morph_weights(rig: ExportRig, expression: np.ndarray, pose: np.ndarray, correctives: bool) -> np.ndarray:
    """All morph weights in target order (expressions, then pose correctives): [K (+36)]"""
    expr = np.zeros(rig.num_expressions)
    n = min(len(expression), rig.num_expressions)
    expr[:n] = np.asarray(expression, np.float64)[:n]
    return np.concatenate([expr, pose_feature_weights(pose)]) if correctives else expr


def rig_from_head(head, name: str) -> ExportRig:
    """A MorphableHead exported as itself: rest template, true E, P, W, colours."""
    s = float(head.scale)
    f = lambda t: t.detach().cpu().double().numpy()  # noqa: E731
    v = f(head.v_template)
    Jreg = f(head.j_regressor)
    return ExportRig(
        vertices=v / s, faces=head.faces.cpu().numpy().astype(np.int64), E=f(head.expr_dirs) / s,
        P=f(head.pose_dirs) / s, W=f(head.weights), colors=f(head.colors),
        rest_joints=Jreg @ v / s, joint_expr_dirs=np.einsum("jv,vkd->jkd", Jreg, f(head.expr_dirs)) / s,
        bind=np.tile(np.eye(4), (N_JOINTS, 1, 1)), unit=s, source=name, bind_pose="rest", canonical=v / s)


def rig_from_baked(head, x_c: np.ndarray, faces: np.ndarray, fields: dict, name: str) -> ExportRig:
    """A trained avatar's canonical mesh with its learned fields (Eq. 5), re-expressed for glTF.

    x_c: [V, 3] canonical vertices (imavatar units), fields: E [V, 50, 3], P [V, 36, 3],
    W [V, 5], rgb [V, 3] (torch or numpy).
    """
    s = float(head.scale)
    f = lambda t: t.detach().cpu().double().numpy() if torch.is_tensor(t) else np.asarray(t, np.float64)  # noqa: E731
    x_c, E, P, W = f(x_c), f(fields["E"]), f(fields["P"]), f(fields["W"])
    cond = head.canonical_condition(1)
    bind = f(head._bone_transforms(*cond)[0])  # A_j(theta_c, J(0)): rest -> canonical
    bind[:, :3, 3] /= s
    feat_c = pose_feature_weights(f(head.canonical_pose))
    v_t = f(head.v_template)
    Jreg = f(head.j_regressor)
    return ExportRig(
        vertices=(x_c - np.einsum("vkd,k->vd", P, feat_c)) / s, faces=np.asarray(faces, np.int64),
        E=E / s, P=P / s, W=W, colors=f(fields["rgb"]).clip(0, 1),
        rest_joints=Jreg @ v_t / s, joint_expr_dirs=np.einsum("jv,vkd->jkd", Jreg, f(head.expr_dirs)) / s,
        bind=bind, unit=s, source=name, bind_pose="canonical", canonical=x_c / s)


def truncate_expressions(rig: ExportRig, k: int) -> ExportRig:
    """Keep the first k expression components (morph targets and joint offsets)."""
    from dataclasses import replace
    return replace(rig, E=rig.E[:, :k], joint_expr_dirs=rig.joint_expr_dirs[:, :k])


def top_influences(W: np.ndarray, n: int = 4) -> tuple[np.ndarray, np.ndarray, float]:
    """The n largest skinning weights per vertex, renormalised.

    W: [V, J] -> joints [V, n] (uint8), weights [V, n] (float32, rows sum to 1), the largest
    dropped weight (what the truncation can cost, times the bone displacement)
    """
    order = np.argsort(-W, axis=1, kind="stable")
    keep = order[:, :n]
    w = np.take_along_axis(W, keep, 1).clip(0, None)
    dropped = float(np.take_along_axis(W, order[:, n:], 1).max()) if W.shape[1] > n else 0.0
    w = (w / w.sum(1, keepdims=True)).astype(np.float32)
    # float32 rows must still sum to 1: put the rounding residue on the largest weight
    w[:, 0] += np.float32(1.0) - w.sum(1, dtype=np.float32)
    keep = np.where(w > 0, keep, 0)  # glTF wants unused slots to name joint 0
    return keep.astype(np.uint8), w, dropped

