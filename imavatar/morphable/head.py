"""MorphableHead: a FLAME-structured head as a torch module.

Holds a HeadSpec as buffers (scaled by IMAvatar's factor 4) and exposes what
the rest of the library needs: posed meshes and landmarks, the canonical mesh
(zero expression, jaw opened 0.2 rad), the bone transforms from canonical to
deformed space for Eq. 5, and per-vertex E, P, W for the FLAME pseudo-GT loss.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from ..errors import ImavatarError
from . import lbs as L
from .params import canonical_pose, check_params
from .spec import N_EXPR, N_POSE, HeadSpec

FLAME_SCALE = 4.0


@dataclass
class HeadOutput:
    vertices: Tensor  # [B, V, 3]
    joints: Tensor  # [B, 5, 3] posed joint locations
    transforms: Tensor  # [B, 5, 4, 4] rest -> posed bone transforms
    landmarks: Tensor | None  # [B, 68, 3]; None for a head without a landmark embedding


class MorphableHead(nn.Module):
    """A morphable head; all outputs are in scaled units (FLAME x `scale`)."""

    def __init__(self, spec: HeadSpec, scale: float = FLAME_SCALE):
        super().__init__()
        self.spec = spec
        self.scale = float(scale)
        f = lambda a: torch.tensor(np.array(a), dtype=torch.float32)  # noqa: E731  (copies: specs may be read-only)
        self.register_buffer("v_template", f(spec.v_template) * self.scale)  # [V, 3]
        self.register_buffer("expr_dirs", f(spec.expr_dirs) * self.scale)  # [V, 50, 3]
        self.register_buffer("pose_dirs", f(spec.pose_dirs) * self.scale)  # [V, 36, 3]
        self.register_buffer("weights", f(spec.weights))  # [V, 5]
        self.register_buffer("j_regressor", f(spec.j_regressor))  # [5, V]
        self.register_buffer("faces", torch.as_tensor(spec.faces, dtype=torch.long))  # [F, 3]
        # [68] and [68, 3]; empty for a head without an embedding (its landmarks() says why)
        lmk_faces, lmk_bary = (spec.lmk_faces, spec.lmk_bary) if spec.has_landmarks else (np.zeros(0), np.zeros((0, 3)))
        self.register_buffer("lmk_faces", torch.as_tensor(lmk_faces, dtype=torch.long))
        self.register_buffer("lmk_bary", f(lmk_bary))
        self.register_buffer("parents", torch.as_tensor(spec.parents, dtype=torch.long))  # [5]
        colors = spec.colors if spec.colors is not None else np.full((spec.num_vertices, 3), 0.7)
        self.register_buffer("colors", f(colors))  # [V, 3]
        self.register_buffer("canonical_pose", canonical_pose())  # [15]

    # ------------------------------------------------------------------ FLAME
    def forward(self, expression: Tensor, pose: Tensor) -> HeadOutput:
        """expression: [B, 50], pose: [B, 15] -> posed head (FLAME, Eq. 1-2)."""
        check_params(expression, pose)
        verts, joints, A = L.lbs(expression, pose, self.v_template, self.expr_dirs, self.pose_dirs,
                                 self.j_regressor, self.parents, self.weights)
        return HeadOutput(verts, joints, A, self.landmarks(verts) if self.spec.has_landmarks else None)

    def landmarks(self, vertices: Tensor, needed_by: str = "this") -> Tensor:
        """vertices: [B, V, 3] -> landmarks [B, 68, 3] from the barycentric embedding."""
        if not self.spec.has_landmarks:
            raise ImavatarError(self.spec.missing_landmarks(needed_by))
        tri = vertices[:, self.faces[self.lmk_faces]]  # [B, 68, 3, 3]
        return torch.einsum("blkd,lk->bld", tri, self.lmk_bary.to(vertices.dtype))

    def zeros(self, batch: int = 1) -> tuple[Tensor, Tensor]:
        """Zero expression [B, 50] and pose [B, 15] on this module's device and dtype."""
        d = dict(device=self.v_template.device, dtype=self.v_template.dtype)
        return torch.zeros(batch, N_EXPR, **d), torch.zeros(batch, N_POSE, **d)

    # ------------------------------------------------------- IMAvatar canonical
    def canonical_condition(self, batch: int = 1) -> tuple[Tensor, Tensor]:
        expr, _ = self.zeros(batch)
        return expr, self.canonical_pose.to(expr).expand(batch, -1).clone()

    def canonical_mesh(self) -> Tensor:
        """Canonical vertices [V, 3]: zero expression, jaw opened 0.2 rad."""
        return self(*self.canonical_condition()).vertices[0]

    def deformation_transforms(self, expression: Tensor, pose: Tensor) -> tuple[Tensor, Tensor]:
        """Bone transforms and pose features that morph canonical points (Eq. 5).

        expression: [B, 50], pose: [B, 15] ->
          transforms [B, 5, 4, 4] = A_j(theta, J(psi)) . A_j(theta_c, J(0))^-1
          pose_feature [B, 36] = features(theta) - features(theta_c)
        """
        check_params(expression, pose)
        B = expression.shape[0]
        A = self._bone_transforms(expression, pose)
        A_c = self._bone_transforms(*self.canonical_condition(1))
        rel = A @ torch.linalg.inv(A_c)
        feat = L.pose_features(L.batch_rodrigues(pose.reshape(B, -1, 3)))
        feat_c = L.pose_features(L.batch_rodrigues(self.canonical_pose.to(pose).reshape(1, -1, 3)))
        return rel, feat - feat_c

    def _bone_transforms(self, expression: Tensor, pose: Tensor) -> Tensor:
        B = expression.shape[0]
        v_shaped = self.v_template + L.blend_shapes(expression, self.expr_dirs)
        joints = L.vertices2joints(self.j_regressor, v_shaped)
        _, A = L.batch_rigid_transform(L.batch_rodrigues(pose.reshape(B, -1, 3)), joints, self.parents)
        return A

    def inverse_bone_transforms(self, expression: Tensor, pose: Tensor, bones=(0, 1, 2)) -> Tensor:
        """Inverses of the canonical->deformed transforms of the given bones.

        These give the correspondence search its initial guesses
        x_c0 = T_j^-1 x_d (global, neck, jaw).  -> [B, len(bones), 4, 4]
        """
        rel, _ = self.deformation_transforms(expression, pose)
        return torch.linalg.inv(rel[:, list(bones)])

    def pseudo_gt(self) -> dict:
        """Canonical vertices with their E, P, W: the FLAME loss's pseudo ground truth."""
        return dict(vertices=self.canonical_mesh().detach(), E=self.expr_dirs, P=self.pose_dirs, W=self.weights)
