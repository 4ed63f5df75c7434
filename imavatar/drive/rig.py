"""The landmarks of a head with a fixed identity, evaluated with few and small operations: the fast twin
of preprocess/tracking.py's LandmarkModel (its reference and test oracle), for the per-frame fit.

A landmark is a fixed combination of vertices, x_p = sum_k b_pk v_k, and skinning is linear:
v_k = sum_j W_kj A_j [v~_k; 1] with v~_k = T_k + E_k psi + P_k f(theta). Summing over k first,
    x_p = sum_j A_j [C_pj; c_pj],   C_pj = sum_k b_pk W_kj v~_k = T_pj + E_pj psi + P_pj f,   c_pj = sum_k b_pk W_kj
so the per-landmark, per-joint blends T [P, J, 3], E [P, J, 50, 3], P [P, J, 36, 3] and c [P, J] are
computed once, and an evaluation touches P x J of them instead of every vertex of every landmark.
"""
from __future__ import annotations

import torch
from torch import Tensor, nn

from ..morphable import lbs as L
from ..preprocess.tracking import LandmarkModel


def point_vertices(model: LandmarkModel) -> tuple[Tensor, Tensor]:
    """Every output point of `model` as vertex ids [P, n] and weights [P, n] (padded with zero weight):
    the 68 landmarks (barycentric), the irises (one vertex each), the dense points."""
    n = max(3, int(model.dense_index.shape[1]) if model.n_dense else 1)

    def pad(index: Tensor, weight: Tensor) -> tuple[Tensor, Tensor]:
        extra = n - index.shape[1]
        return (torch.cat([index, index[:, :1].expand(-1, extra)], 1),
                torch.cat([weight, weight.new_zeros(weight.shape[0], extra)], 1))

    parts = [pad(model.tri, model.bary), pad(model.iris[:, None], model.bary.new_ones(len(model.iris), 1)),
             pad(model.dense_index, model.dense_weight)]
    return torch.cat([p[0] for p in parts]), torch.cat([p[1] for p in parts])


class LandmarkRig(nn.Module):
    """Same outputs as LandmarkModel(expression, pose) for a model without a shape to fit."""

    def __init__(self, model: LandmarkModel, rows: Tensor | None = None):
        """rows [R]: evaluate only these of the model's output points, in this order (None: all of them)."""
        super().__init__()
        if model.n_shape:
            raise ValueError("LandmarkRig: bake the shape into the head first (its identity is fixed)")
        index, beta = point_vertices(model)  # [P, n]
        if rows is not None:
            index, beta = index[rows], beta[rows]
        Wb = beta[:, :, None] * model.weights[index]  # [P, n, J]
        P, J = index.shape[0], Wb.shape[2]
        self.register_buffer("c", Wb.sum(1))  # [P, J]
        self.register_buffer("T", torch.einsum("pkj,pkd->pjd", Wb, model.v_template[index]))  # [P, J, 3]
        E = torch.einsum("pkj,pkmd->mpjd", Wb, model.expr_dirs[index])  # [50, P, J, 3]
        F = torch.einsum("pkj,pkmd->mpjd", Wb, model.pose_dirs[index])  # [36, P, J, 3]
        self.register_buffer("E", E.reshape(E.shape[0], -1))  # [50, P*J*3]
        self.register_buffer("F", F.reshape(F.shape[0], -1))  # [36, P*J*3]
        self.register_buffer("j_template", model.j_template.clone())  # [J, 3]
        self.register_buffer("j_dirs", model.j_dirs.permute(1, 0, 2).reshape(model.j_dirs.shape[1], -1))  # [50, J*3]
        self.register_buffer("parents", model.parents.clone())
        self.shape_pj = (P, J)

    def _transforms(self, expression: Tensor, pose: Tensor) -> tuple[Tensor, Tensor]:
        """-> joint rotations [B, J, 3, 3] and skinning transforms [B, J, 4, 4]."""
        B, J = expression.shape[0], self.shape_pj[1]
        rot = L.batch_rodrigues(pose.reshape(B, -1, 3))  # [B, J, 3, 3]
        joints = self.j_template + (expression @ self.j_dirs).reshape(B, J, 3)
        return rot, L.batch_rigid_transform(rot, joints, self.parents)[1]

    def _skin(self, C: Tensor, A: Tensor) -> Tensor:
        """sum_j A_j [C_pj; c_pj]: C [B, P, J, 3], A [B, J, 4, 4] -> [B, P, 3] (the sum over j as one product
        with the stacked R_j^T)."""
        B, P, J = C.shape[:3]
        R = A[:, :, :3, :3].transpose(2, 3).reshape(B, J * 3, 3)
        return C.reshape(B, P, J * 3) @ R + self.c @ A[:, :, :3, 3]

    def linearise(self, expression: Tensor, pose: Tensor, columns: Tensor,
                  step: float) -> tuple[Tensor, Tensor, Tensor]:
        """One frame's points and their derivatives, from one batch of skinning transforms.

        expression [50], pose [15]; columns [n]: the pose values to differentiate (forward differences of
        `step`) -> points [P, 3], d points / d pose[columns] [P, 3, n], d points / d expression [P, 3, 50].
        The expression block is exact: for a fixed pose the points are affine in psi, x_p = sum_j R_j C_pj
        + c_pj t_j with C_pj affine in psi (E_pj) and the translations t_j affine in the joints, which are
        affine in psi; their slopes come from the transforms of the joints moved by each expression
        direction (the rotations unchanged).
        """
        P, J = self.shape_pj
        n, K = len(columns), self.j_dirs.shape[0]
        poses = pose.expand(1 + n, -1).clone()  # [1 + n, 15]: the frame's, then each column moved
        poses[1 + torch.arange(n), columns] += step
        rot = L.batch_rodrigues(poses.reshape(1 + n, J, 3))  # [1 + n, J, 3, 3]
        joints = self.j_template + (expression @ self.j_dirs).reshape(J, 3)
        moved = joints + self.j_dirs.reshape(K, J, 3)  # [K, J, 3]
        A = L.batch_rigid_transform(torch.cat([rot, rot[:1].expand(K, -1, -1, -1)]),
                                    torch.cat([joints.expand(1 + n, -1, -1), moved]), self.parents)[1]
        C = self.T + (expression @ self.E + L.pose_features(rot) @ self.F).reshape(1 + n, P, J, 3)
        pts = self._skin(C, A[:1 + n])  # [1 + n, P, 3]
        R0 = A[0, :, :3, :3].transpose(1, 2).reshape(J * 3, 3)
        d_expr = (self.E.reshape(K * P, J * 3) @ R0).reshape(K, P, 3) + self.c @ (A[1 + n:, :, :3, 3] - A[:1, :, :3, 3])
        return pts[0], ((pts[1:] - pts[0]) / step).permute(1, 2, 0), d_expr.permute(1, 2, 0)

    def forward(self, expression: Tensor, pose: Tensor) -> Tensor:
        """expression [B, 50], pose [B, 15] -> points [B, P, 3] (LandmarkModel's order, or the rows')."""
        B = expression.shape[0]
        P, J = self.shape_pj
        rot, A = self._transforms(expression, pose)
        return self._skin(self.T + (expression @ self.E + L.pose_features(rot) @ self.F).reshape(B, P, J, 3), A)
