"""A volume subject: a detailed head with the geometry no morphable template has.

Real people bring hair that stands centimetres off the skull, beards, shoulders and clothing.
`VolumeSubject` adds them to a DetailedHead (detail.py) as parts with their own rigid skinning:

    hair (a bob, a bun or hair to the shoulders)  moves with the neck joint (the head)
    torso with a collar                           moves with the global joint (the neck's parent)
    beard                                         normal offsets of the jaw's skin: it follows the jaw (class: skin)

Hair and torso are solids (smooth sdfs in the base head's rest space, metres) meshed once by
marching cubes; the head's faces hidden inside them and their faces hidden inside the head are
dropped, so the rendered surface and the GT meshes are the visible union. Every vertex carries a
semantic class (data/semantics.py ids, repeated here to keep the layer order), so the synthetic
generator can render the true class of each pixel.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from skimage.measure import marching_cubes
from torch import Tensor, nn

from ..mesh_utils import vertex_normals
from .builtin import sdf as S
from .builtin.regions import smoothstep
from .detail import DetailedHead, subject_seed
from .head import FLAME_SCALE, HeadOutput
from .spec import HeadSpec
from .template_surface import TemplateSurface

HAIR_STYLES = ("bob", "bun", "long")
# class ids of data/semantics.py (skin, eyes, mouth, hair, cloth)
SKIN, EYES, MOUTH, HAIR, CLOTH = 1, 2, 3, 4, 5
NECK, GLOBAL, JAW = 1, 0, 2  # joints the parts follow
CELL = 0.003  # marching-cubes cell of the parts (m): finer than a 128 px pixel on the head
_SEED_TAG = 977  # keeps this stream apart from the detail's


@dataclass
class VolumeParams:
    """What a subject's extra geometry looks like (metres)."""

    style: str  # one of HAIR_STYLES
    hair_thickness: float  # hair over the crown and the sides
    beard: float  # beard thickness, 0 = none
    hair_color: np.ndarray  # [3]
    shirt_color: np.ndarray  # [3]
    collar_color: np.ndarray  # [3]

    @classmethod
    def draw(cls, seed: int) -> "VolumeParams":
        rng = np.random.default_rng([_SEED_TAG, int(seed)])
        hair_palette = np.array([(0.14, 0.10, 0.07), (0.06, 0.05, 0.05), (0.62, 0.46, 0.26), (0.45, 0.22, 0.10)])
        shirts = np.array([(0.15, 0.25, 0.55), (0.55, 0.15, 0.15), (0.25, 0.45, 0.30), (0.80, 0.78, 0.72)])
        style = HAIR_STYLES[int(rng.integers(len(HAIR_STYLES)))]
        return cls(style=style, hair_thickness=float(rng.uniform(0.06, 0.075)),
                   beard=float(rng.uniform(0.008, 0.014)) if rng.random() < 0.5 else 0.0,
                   hair_color=hair_palette[int(rng.integers(len(hair_palette)))],
                   shirt_color=shirts[int(rng.integers(len(shirts)))],
                   collar_color=np.array([0.92, 0.92, 0.90]))


@dataclass
class HeadFrame:
    """Where the base head's features are (rest pose, metres), read from its vertices and landmarks."""

    skull_center: np.ndarray  # [3]
    skull_radii: np.ndarray  # [3]
    brow_y: float
    ear_z: float  # the ears' front (the jaw landmarks 0 and 16)
    chin_y: float
    mouth_y: float
    mouth_half_width: float
    neck_center: np.ndarray  # [3] at the neck's lower end
    neck_radius: float
    bottom_y: float  # the head mesh's lowest point

    @classmethod
    def of(cls, verts: np.ndarray, lmk: np.ndarray, weights: np.ndarray) -> "HeadFrame":
        """verts [V, 3], lmk [68, 3], weights [V, 5] of the rest head."""
        head = weights[:, NECK] > 0.5
        skull = verts[head & (verts[:, 1] > lmk[27, 1])]  # the cranium: above the nose's root
        lo, hi = skull.min(0), skull.max(0)
        bottom = float(verts[:, 1].min())
        ring = verts[np.abs(verts[:, 1] - (bottom + 0.025)) < 0.005]
        centre = ring.mean(0)
        return cls(skull_center=(lo + hi) / 2, skull_radii=(hi - lo) / 2, brow_y=float(lmk[19:27, 1].mean()),
                   ear_z=float(lmk[[0, 16], 2].mean()), chin_y=float(lmk[8, 1]), mouth_y=float(lmk[[62, 66], 1].mean()),
                   mouth_half_width=float(abs(lmk[54, 0] - lmk[48, 0]) / 2),
                   neck_center=np.array([0.0, bottom + 0.025, centre[2]]),
                   neck_radius=float(np.linalg.norm((ring - centre)[:, [0, 2]], axis=1).mean()), bottom_y=bottom)


def hair_solid(p: np.ndarray, f: HeadFrame, v: VolumeParams) -> np.ndarray:
    """Signed distance (bound) of the hair volume, head included; p [N, 3] -> [N]."""
    c, r, t = f.skull_center, f.skull_radii, v.hair_thickness
    back = np.array([0.0, 0.0, -0.4 * t])  # hair sits thicker at the back than over the forehead
    if v.style == "bun":
        cap = S.ellipsoid(p, c + back * 0.3, r + 0.25 * t)
        bun = S.sphere(p, c + np.array([0.0, 0.55 * r[1], -r[2] - 0.2 * t]), 0.75 * t)
        shape = S.smin(cap, bun, 0.02)
        bottom = f.brow_y - 0.01
    else:
        crown = S.ellipsoid(p, c + back, r + np.array([t, 0.8 * t, t]))
        low = f.chin_y - 0.01 if v.style == "bob" else f.bottom_y + 0.01  # "long" falls to the shoulders
        height = 0.5 * (c[1] - low)
        curtain = S.ellipsoid(p, np.array([c[0], low + height, c[2] + back[2] - 0.01]),
                              np.array([r[0] + 0.8 * t, height, r[2] + 0.8 * t]))
        shape = S.smin(crown, curtain, 0.03)
        bottom = low
    shape = S.smax(shape, bottom - p[:, 1], 0.01)  # cut level at the bottom
    # the face stays open: nothing in front of the ears below the hairline
    hairline = f.brow_y + 0.035
    face = np.maximum(f.ear_z + 0.015 - p[:, 2], p[:, 1] - hairline)  # < 0 inside the face's wedge
    return S.smax(shape, -face, 0.012)


def torso_solid(p: np.ndarray, f: HeadFrame) -> np.ndarray:
    """Signed distance (bound) of shoulders, chest and a collar; p [N, 3] -> [N]."""
    top = f.bottom_y + 0.035  # the head's neck ends inside the torso
    z = f.neck_center[2] - 0.01
    chest = S.rounded_box(p - np.array([0.0, top - 0.16, z]), np.array([0.17, 0.16, 0.10]), 0.07)
    shoulders = S.round_cone(p, (-0.15, top - 0.045, z), (0.15, top - 0.045, z), 0.055, 0.055)
    neck = S.round_cone(p, (0.0, top + 0.01, f.neck_center[2]), (0.0, top - 0.06, z), f.neck_radius + 0.004,
                        f.neck_radius + 0.02)
    body = S.smin(S.smin(chest, shoulders, 0.06), neck, 0.03)
    q = p - np.array([0.0, top - 0.005, f.neck_center[2]])
    ring = np.hypot(np.hypot(q[:, 0], q[:, 2]) - (f.neck_radius + 0.01), q[:, 1]) - 0.014  # a torus
    return S.smin(body, ring, 0.01)


def torso_colors(p: np.ndarray, f: HeadFrame, v: VolumeParams) -> np.ndarray:
    """[N, 3] a striped shirt with a light collar."""
    stripes = 0.85 + 0.15 * np.sign(np.sin(p[:, 1] * 2 * np.pi / 0.03))
    shirt = v.shirt_color[None] * stripes[:, None]
    axis = np.hypot(p[:, 0], p[:, 2] - f.neck_center[2])  # distance to the neck's axis
    collar = (smoothstep(-0.04, -0.03, p[:, 1] - (f.bottom_y + 0.035))
              * (1 - smoothstep(f.neck_radius + 0.03, f.neck_radius + 0.04, axis)))[:, None]
    return np.clip(shirt + (v.collar_color[None] - shirt) * collar, 0.0, 1.0)


def hair_colors(p: np.ndarray, v: VolumeParams, seed: int) -> np.ndarray:
    """[N, 3] the hair colour with strands: thin stripes running down, varied per subject."""
    rng = np.random.default_rng([_SEED_TAG, int(seed), 1])
    phase = rng.uniform(0, 2 * np.pi, 3)
    ang = np.arctan2(p[:, 0], p[:, 2])
    strands = 0.8 + 0.1 * np.sin(ang * 90 + phase[0]) + 0.1 * np.sin(ang * 37 + p[:, 1] * 40 + phase[1])
    return np.clip(v.hair_color[None] * strands[:, None] + 0.02, 0.0, 1.0)


def mesh_solid(fn, lo: np.ndarray, hi: np.ndarray, cell: float = CELL) -> tuple[np.ndarray, np.ndarray]:
    """The zero level set of fn (p [N, 3] -> [N]) over the box [lo, hi] -> verts [V, 3], faces [F, 3] (outward)."""
    n = np.ceil((hi - lo) / cell).astype(int) + 1
    axes = [np.linspace(lo[d], hi[d], n[d]) for d in range(3)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    values = fn(grid).reshape(*n)
    verts, faces, _, _ = marching_cubes(values, 0.0, spacing=tuple((hi - lo) / (n - 1)))
    return verts + lo, faces  # skimage winds them towards increasing values: outwards for an sdf


def keep_visible(faces: np.ndarray, hidden: np.ndarray) -> np.ndarray:
    """Faces [F, 3] with at least one vertex outside the other solids (hidden [V] bool): the faces that
    straddle an intersection stay on both sides, so the union has no cracks."""
    return faces[~hidden[faces].all(1)]


def head_signed_distance(verts: np.ndarray, faces: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Signed distance (m, negative inside) of points [N, 3] to the closed head mesh, by the nearest
    dense surface sample and its normal (exact to a few tenths of a mm near the surface)."""
    surface = TemplateSurface(torch.tensor(verts, dtype=torch.float64), torch.tensor(faces), n_dense=400_000)
    q = torch.tensor(points, dtype=torch.float64)
    near, normal = surface.nearest(q)
    d = (q - near).norm(dim=-1)
    return (torch.sign(((q - near) * normal).sum(-1)) * d).numpy()


def mouth_interior(verts: np.ndarray, lmk: np.ndarray) -> np.ndarray:
    """[V] bool: vertices inside the mouth, behind the inner lip contour (landmarks 60-67) seen from the front."""
    from matplotlib.path import Path

    inner = lmk[60:68]
    centre = inner[:, :2].mean(0)
    ring = centre + (inner[:, :2] - centre) * 1.15  # the contour lies on the lips' edge
    inside = Path(ring).contains_points(verts[:, :2])
    return inside & (verts[:, 2] < inner[:, 2].mean() - 0.002)


def head_labels(spec: HeadSpec, hair: np.ndarray | None = None) -> np.ndarray:
    """[V] classes of a head's vertices: skin, the eyeballs, the mouth's inside, hair where `hair` [V] says."""
    from .head import MorphableHead

    labels = np.full(len(spec.v_template), SKIN, np.int64)
    if hair is not None:
        labels[hair] = HAIR
    if spec.lmk_faces is not None:  # the mouth is found open, in the canonical pose (jaw 0.2 rad)
        with torch.no_grad():
            canon = MorphableHead(spec, scale=1.0).double().canonical_mesh().numpy()
        lmk = np.einsum("lkd,lk->ld", canon[spec.faces[spec.lmk_faces]], spec.lmk_bary)
        labels[mouth_interior(canon, lmk)] = MOUTH
    labels[spec.weights[:, 3:5].sum(1) > 0.5] = EYES
    return labels


def subject_labels(subject) -> np.ndarray:
    """[V] classes of any rendered subject: a VolumeSubject, a DetailedHead (its hair cap is hair) or a head."""
    if isinstance(subject, VolumeSubject):
        return subject.labels.cpu().numpy()
    if isinstance(subject, DetailedHead):
        return head_labels(subject.spec, subject.layers.hair > 0.0005)
    return head_labels(subject.spec)


class VolumeSubject(nn.Module):
    """A DetailedHead with hair, beard and torso; the interface of MorphableHead for rendering
    (`faces`, `colors`, `labels`, forward(expression, pose) -> HeadOutput)."""

    def __init__(self, spec: HeadSpec, seed: int | None = None, scale: float = FLAME_SCALE):
        super().__init__()
        seed = subject_seed(spec.name) if seed is None else seed
        self.head = DetailedHead(spec, seed=seed, scale=scale)
        self.params = v = VolumeParams.draw(seed)
        self.scale = scale
        dense = self.head.base.spec
        rest = dense.v_template.astype(np.float64)
        lmk = np.einsum("lkd,lk->ld", rest[dense.faces[dense.lmk_faces]], dense.lmk_bary)
        self.frame = frame = HeadFrame.of(rest, lmk, dense.weights)
        layers = self.head.layers
        # the beard: the jaw's skin below the mouth, grown along its normals
        beard = np.zeros(len(rest))
        if v.beard > 0:
            below = smoothstep(0.004, 0.014, frame.mouth_y - rest[:, 1] + 0.25 * np.abs(rest[:, 0]))
            front = smoothstep(frame.ear_z - 0.01, frame.ear_z + 0.02, rest[:, 2])
            neck = smoothstep(frame.chin_y - 0.03, frame.chin_y - 0.01, rest[:, 1])
            beard = v.beard * below * front * neck * (dense.weights[:, JAW] > 0.2)
        offsets = layers.offsets + beard[:, None] * layers.normals
        self.head.offsets = torch.tensor(offsets, dtype=torch.float32) * scale
        head_rest = rest + offsets
        head_colors = layers.colors.astype(np.float64)
        hair_tint = hair_colors(head_rest, v, seed)
        beard_amount = smoothstep(0.0, 0.004, beard)[:, None]
        head_colors = head_colors + (hair_tint - head_colors) * beard_amount
        # a beard is skin, as the face parser and `imavatar preprocess` label it (inside the face oval): it
        # moves with the jaw, where hair moves rigidly with the head
        labels = head_labels(dense, layers.hair > 0.0005)
        # the parts, meshed in rest space
        lo = np.array([-0.3, frame.bottom_y - 0.12, -0.25])
        hair_v, hair_f = mesh_solid(lambda p: hair_solid(p, frame, v), lo, np.array([0.3, 0.25, 0.25]))
        torso_lo = np.array([-0.32, frame.bottom_y - 0.14, -0.22])
        torso_hi = np.array([0.32, frame.bottom_y + 0.08, 0.18])
        torso_v, torso_f = mesh_solid(lambda p: torso_solid(p, frame), torso_lo, torso_hi)
        torso_f = torso_f[(torso_v[torso_f, 1] > torso_lo[1] + 2 * CELL).all(1)]  # open at the box's floor
        faces_all = dense.faces.astype(np.int64)
        inside_head = lambda p: head_signed_distance(head_rest, faces_all, p) < 0  # noqa: E731
        hair_hidden = inside_head(hair_v) | (torso_solid(hair_v, frame) < 0)
        torso_hidden = inside_head(torso_v) | (hair_solid(torso_v, frame, v) < 0)
        head_hidden = (hair_solid(head_rest, frame, v) < -0.001) | (torso_solid(head_rest, frame) < -0.001)
        parts = [(faces_all, head_hidden, len(rest)), (hair_f, hair_hidden, len(hair_v)),
                 (torso_f, torso_hidden, len(torso_v))]
        start, kept = 0, []
        for f, hidden, n in parts:
            kept.append(keep_visible(f, hidden) + start)
            start += n
        self.n_head = len(rest)
        self.register_buffer("beard", torch.tensor(beard, dtype=torch.float32))  # [n_head] its thickness, metres
        self.register_buffer("faces", torch.tensor(np.concatenate(kept)))  # [F, 3]
        colors = np.concatenate([head_colors, hair_colors(hair_v, v, seed), torso_colors(torso_v, frame, v)])
        self.register_buffer("colors", torch.tensor(colors, dtype=torch.float32))  # [V, 3]
        self.register_buffer("labels", torch.tensor(np.concatenate(
            [labels, np.full(len(hair_v), HAIR), np.full(len(torso_v), CLOTH)])))  # [V]
        self.register_buffer("hair_rest", torch.tensor(hair_v * scale, dtype=torch.float32))  # [h, 3]
        self.register_buffer("torso_rest", torch.tensor(torso_v * scale, dtype=torch.float32))  # [t, 3]

    @property
    def spec(self) -> HeadSpec:
        return self.head.spec

    @property
    def base(self):
        return self.head.base

    def landmarks(self, vertices: Tensor, needed_by: str = "this") -> Tensor:
        return self.head.landmarks(vertices[:, :self.n_head], needed_by)

    def canonical_mesh(self) -> Tensor:
        return self(*self.head.base.canonical_condition()).vertices[0]

    def solids_sdf(self, points: Tensor) -> Tensor:
        """points [N, 3] in the canonical space (scaled units) -> [N] the signed distance bound of the hair and
        the torso together (their minimum; the head's own skin is not in it): the solids the hair's and torso's
        meshes were cut from, moved as forward moves them at the canonical condition."""
        with torch.no_grad():
            A = self.head(*self.head.base.canonical_condition()).transforms[0].double()  # [5, 4, 4], as forward's
        q = points.detach().double().cpu()

        def rest(joint: int) -> np.ndarray:  # the canonical points in the part's rest frame, metres
            return (((q - A[joint, :3, 3]) @ A[joint, :3, :3]) / self.scale).numpy()

        d = np.minimum(hair_solid(rest(NECK), self.frame, self.params), torso_solid(rest(GLOBAL), self.frame))
        return torch.from_numpy(d * self.scale).to(points)

    def forward(self, expression: Tensor, pose: Tensor) -> HeadOutput:
        """expression: [B, 50], pose: [B, 15] -> every vertex posed (head, hair, torso), the head's landmarks."""
        out = self.head(expression, pose)
        A = out.transforms.to(out.vertices)  # [B, 5, 4, 4]

        def rigid(points: Tensor, joint: int) -> Tensor:
            return torch.einsum("brc,vc->bvr", A[:, joint, :3, :3], points.to(A)) + A[:, joint, None, :3, 3]

        verts = torch.cat([out.vertices, rigid(self.hair_rest, NECK), rigid(self.torso_rest, GLOBAL)], 1)
        return HeadOutput(verts, out.joints, out.transforms, out.landmarks)
