"""A detailed subject: a morphable head plus per-vertex detail it cannot express, carried by its rig.

The base head is subdivided once (subdivide.py: ~1.7 mm edges on the built-in face, fine
enough for 1 mm folds) and every dense rest vertex gets an offset o = h n along its rest
normal (detail_fields.py). Posing:

    x(theta, psi) = LBS_base(v; theta, psi) + R(v; theta, psi) o

with R the 3x3 part of the vertex's blended skinning transform sum_j W_j A_j. Adding the
offset after skinning, rather than into the template before it, keeps the base head's joints,
blendshapes and correctives exactly as they are: the base head stays the best FLAME-structured
fit of the subject (what a tracker would give), and the detail rides on the skin as real
relief and hair do. The offsets are in the scaled units of MorphableHead (FLAME x 4).
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from ..errors import ImavatarError
from ..mesh_utils import vertex_normals
from . import detail_fields as df
from .builtin.regions import smoothstep
from .head import FLAME_SCALE, HeadOutput, MorphableHead
from .spec import HeadSpec
from .subdivide import subdivide

DETAIL_LEVELS = ("full", "none")
HEIGHT_LAYERS = ("identity", "relief", "hair")  # DetailLayers' height fields, in the order they add up
_SEED_TAG = 151  # keeps the detail's random stream apart from other users of the subject's seed


@dataclass
class DetailLayers:
    """Per dense rest vertex, metres (unscaled): the three height fields and the new albedo."""

    normals: np.ndarray  # [V, 3] unit rest normals of the dense base surface
    identity: np.ndarray  # [V]
    relief: np.ndarray  # [V]
    hair: np.ndarray  # [V] cap thickness (>= 0)
    colors: np.ndarray  # [V, 3] base albedo with the hair cap coloured

    @property
    def offsets(self) -> np.ndarray:
        """[V, 3] rest-pose offsets (metres)."""
        return self.offsets_of(HEIGHT_LAYERS)

    def offsets_of(self, layers) -> np.ndarray:
        """layers: names from HEIGHT_LAYERS -> [V, 3] rest-pose offsets (metres) of those layers alone."""
        unknown = [k for k in layers if k not in HEIGHT_LAYERS]
        if unknown:
            raise ImavatarError(f"detail layers: unknown {unknown}, expected some of {list(HEIGHT_LAYERS)}")
        layers = list(layers)
        height = getattr(self, layers[0]) if layers else np.zeros(len(self.normals))
        for k in layers[1:]:  # summed in HEIGHT_LAYERS' order: all of them give the offsets bit for bit
            height = height + getattr(self, k)
        return height[:, None] * self.normals


def subject_seed(name: str) -> int:
    """A stable seed from the subject's name (builtin:K, a file name): the same detail every run."""
    return zlib.crc32(name.encode("utf-8"))


def _eyeball_clearance(verts: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """[V] 0 on and next to the eyeballs, 1 from 6 mm beyond them: lids keep their fit to the eye."""
    fade = np.ones(len(verts))
    for j in (3, 4):  # eye_l, eye_r
        eye = weights[:, j] > 0.5
        if not eye.any():
            continue
        c = verts[eye].mean(0)
        r = float(np.linalg.norm(verts[eye] - c, axis=1).mean())
        fade = np.minimum(fade, smoothstep(r + 0.001, r + 0.006, np.linalg.norm(verts - c, axis=1)))
    return fade


def detail_layers(dense: HeadSpec, seed: int) -> DetailLayers:
    """Detail of a (subdivided) head spec, deterministic in `seed`."""
    rng = np.random.default_rng([_SEED_TAG, int(seed)])
    p = dense.v_template.astype(np.float64)
    skin_w = 1.0 - dense.weights[:, 3:5].sum(1)  # eyeballs follow the eye joints and get no detail
    skin = skin_w > 0.5
    lmk = np.einsum("lkd,lk->ld", p[dense.faces[dense.lmk_faces]], dense.lmk_bary)
    face = df.face_anchors(lmk, p, skin)
    fade = _eyeball_clearance(p, dense.weights) * skin_w
    identity = df.identity_height(p, face, rng) * fade
    relief = df.relief_height(p, face, rng) * fade
    cover = df.hair_cover(p, face, rng) * skin_w
    hair = rng.uniform(*df.HAIR_MM) * df.MM * cover
    base = dense.colors if dense.colors is not None else np.full((len(p), 3), 0.7)
    tint = df.hair_color(dense.colors, p, skin, face, rng)
    amount = smoothstep(0.0, 0.15, cover)[:, None]
    colors = np.clip(base + (tint - base) * amount, 0.0, 1.0)
    return DetailLayers(normals=vertex_normals(p, dense.faces), identity=identity, relief=relief, hair=hair,
                        colors=colors.astype(np.float32))


class DetailedHead(nn.Module):
    """A subject = a base head (subdivided) + detail; the same interface as MorphableHead for rendering:
    `faces`, `colors` and forward(expression, pose) -> HeadOutput."""

    def __init__(self, spec: HeadSpec, seed: int | None = None, scale: float = FLAME_SCALE):
        super().__init__()
        if spec.lmk_faces is None:  # the detail is placed by the landmarks
            raise ImavatarError(f"head '{spec.name}': --detail full needs a 68-landmark embedding; "
                                f"use --detail none for this head")
        dense = subdivide(spec)
        self.layers = detail_layers(dense, subject_seed(spec.name) if seed is None else seed)
        self.base = MorphableHead(dense, scale)
        self.register_buffer("faces", self.base.faces)  # [F, 3]
        self.register_buffer("colors", torch.tensor(self.layers.colors))  # [V, 3]
        self.register_buffer("offsets", torch.tensor(self.layers.offsets, dtype=torch.float32) * scale)  # [V, 3]

    def with_layers(self, layers) -> "DetailedHead":
        """A copy carrying only the named height layers (HEIGHT_LAYERS; none: the dense base head itself),
        the colours unchanged: what learning just those layers of the subject would give."""
        import copy

        head = copy.deepcopy(self)
        head.offsets = torch.tensor(self.layers.offsets_of(layers), dtype=self.offsets.dtype,
                                    device=self.offsets.device) * self.base.scale
        return head

    @property
    def spec(self) -> HeadSpec:
        """The dense base head's spec (its landmark embedding places the detail)."""
        return self.base.spec

    def landmarks(self, vertices: Tensor, needed_by: str = "this") -> Tensor:
        """vertices [B, V, 3] of this subject -> landmarks [B, 68, 3] on its surface."""
        return self.base.landmarks(vertices, needed_by)

    def canonical_mesh(self) -> Tensor:
        """The detailed subject's vertices [V, 3] at the base head's canonical condition (zero
        expression, jaw opened 0.2 rad): the surface a perfect canonical sdf would have."""
        return self(*self.base.canonical_condition()).vertices[0]

    def skinning_rotations(self, transforms: Tensor) -> Tensor:
        """transforms [B, 5, 4, 4] -> each vertex's blended 3x3 skinning part [B, V, 3, 3]."""
        return torch.einsum("vj,bjrc->bvrc", self.base.weights.to(transforms), transforms[..., :3, :3])

    def forward(self, expression: Tensor, pose: Tensor) -> HeadOutput:
        """expression: [B, 50], pose: [B, 15] -> the posed subject (landmarks on its detailed surface)."""
        out = self.base(expression, pose)
        R = self.skinning_rotations(out.transforms)
        verts = out.vertices + torch.einsum("bvrc,vc->bvr", R, self.offsets.to(R))
        return HeadOutput(verts, out.joints, out.transforms, self.base.landmarks(verts))
