"""FLAME pseudo ground truth for Eq. 13: E, P, W of the nearest canonical template vertex."""
from __future__ import annotations

import torch
from scipy.spatial import cKDTree
from torch import Tensor


class NearestVertexLookup:
    """Nearest-vertex queries against the canonical template of a MorphableHead."""

    def __init__(self, vertices: Tensor, E: Tensor, P: Tensor, W: Tensor, max_distance: float):
        """vertices: [V, 3], E: [V, 50, 3], P: [V, 36, 3], W: [V, 5]; max_distance in scene units."""
        self.vertices, self.E, self.P, self.W = vertices, E, P, W
        self.max_distance = max_distance
        self._tree = cKDTree(vertices.detach().cpu().double().numpy())  # the template never moves

    @classmethod
    def from_head(cls, head, max_distance: float) -> "NearestVertexLookup":
        gt = head.pseudo_gt()
        return cls(gt["vertices"], gt["E"], gt["P"], gt["W"], max_distance)

    @torch.no_grad()
    def nearest(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """points: [N, 3] -> (vertex index [N], distance [N]), on the points' device."""
        dist, idx = self._tree.query(points.detach().cpu().double().numpy(), k=1)
        return (torch.as_tensor(idx, dtype=torch.long, device=points.device),
                torch.as_tensor(dist, dtype=points.dtype, device=points.device))

    @torch.no_grad()
    def nearest_brute_force(self, points: Tensor) -> tuple[Tensor, Tensor]:
        """The readable reference of nearest(): all pairwise distances."""
        best = torch.cdist(points, self.vertices, compute_mode="donot_use_mm_for_euclid_dist").min(-1)
        return best.indices, best.values

    def __call__(self, points: Tensor) -> tuple[dict, Tensor]:
        """points: [N, 3] canonical -> ({E, P, W} of the nearest vertex, valid [N] within max_distance)."""
        idx, dist = self.nearest(points.detach())
        return dict(E=self.E[idx], P=self.P[idx], W=self.W[idx]), dist < self.max_distance


GLOBAL, NECK, JAW, EYE_L, EYE_R = range(5)  # the joints of every head (morphable/spec.py)


def head_rigid_weights(W: Tensor) -> Tensor:
    """Template skinning weights [N, 5] made rigid with the head: all of the weight goes to the neck joint.
    Hair on the scalp, beside the neck or over the ears moves with the head, not with the torso, the gaze or
    the jaw: the template's nearest surface to hair that falls beside the chin is the jaw's (0.75 of the
    weight on the jaw at builtin:1's lower hair hits when the jaw kept its share), and such hair swung open
    with the mouth. Beards are skin (preprocess/semantic.py, synth), so they keep the template's jaw weights."""
    out = torch.zeros_like(W)
    out[:, NECK] = W.sum(-1)
    return out


def class_targets(gt: dict, near: Tensor, inside: Tensor, semantic: Tensor | None) -> tuple[dict, dict]:
    """The E, P, W pseudo ground truth by semantic class (the authors' get_gt_blendshape with gt_w_seg):

        skin, eyes     the nearest template vertex's E, P, W, where the point is near the template
        mouth inside   the same, with no pose correctives (P = 0)
        hair           no blendshapes, head-rigid weights (head_rigid_weights), at any distance
        cloth          no blendshapes, all weight on the global joint (the neck's parent), at any distance
        other          nothing (hats, hands, glasses: the images decide)

    gt: E [N, 50, 3], P [N, 36, 3], W [N, 5] of the nearest vertex; near, inside: [N] bool (traced hits
    inside the GT mask); semantic: [N] class ids of data/semantics.py, or None (no classes: every hit
    near the template, as without segmentation) -> (targets, valid masks {E, P, W} [N] bool)."""
    from ..data import semantics as sem

    if semantic is None:
        valid = inside & near
        return gt, {k: valid for k in ("E", "P", "W")}
    semantic = semantic.to(near.device).long()
    templated = (semantic == sem.SKIN) | (semantic == sem.EYES) | (semantic == sem.MOUTH)
    hair, cloth, mouth = semantic == sem.HAIR, semantic == sem.CLOTH, semantic == sem.MOUTH
    E, P, W = gt["E"].clone(), gt["P"].clone(), gt["W"].clone()
    off = hair | cloth
    E[off] = 0.0
    P[off | mouth] = 0.0
    W[hair] = head_rigid_weights(gt["W"][hair])
    W[cloth] = torch.nn.functional.one_hot(torch.tensor(GLOBAL), W.shape[1]).to(W)
    valid = inside & ((templated & near) | off)
    return {"E": E, "P": P, "W": W}, {k: valid for k in ("E", "P", "W")}
