"""The mesh view's texture maps: an implicit avatar's canonical surface baked over a UV-unwrapped mesh.

A marching-cubes mesh only approximates the level set, the more so the coarser it is: every texel's
point on its triangle is first moved onto the implicit surface by Newton steps along the sdf
gradient, and the texture field's colour and the sdf's normal are read there, so that a coarse mesh
carries the fine surface's colour and relief instead of its own. A shaded texture (SH light, the
cpu recipe) gives its albedo; an unshaded one its colour under the canonical normal. Everything is
evaluated at one condition, the canonical one by default (zero expression, jaw open 0.2 rad), as
the per-vertex colours of `ImplicitAvatar.bake` are.

The UV charts, the texel rasteriser and the seam fill are imavatar/export/uv.py's (this module sits
above the export layer, so it lives with its one user, the viewer).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor
from tqdm.auto import tqdm

from imavatar.errors import ImavatarError

NEWTON_STEPS = 2  # from a marching-cubes point (|sdf| well under a cell) two steps reach ~1e-6
MAX_STEP_RATIO = 2.0  # a Newton step moves at most this multiple of |sdf| (a near-zero gradient cannot throw it)
LATTICE = 4  # Newton projections per triangle edge (see _TexelSamples)
CHUNK = 16384


@dataclass
class SurfaceTexture:
    """UV charts over a mesh and its baked maps (texture rows follow v: row 0 at v = 0)."""

    vertex: np.ndarray  # [V'] the mesh vertex each UV vertex copies (charts split vertices at seams)
    faces: np.ndarray  # [F, 3] the mesh's faces, into the UV vertices
    uv: np.ndarray  # [V', 2] in [0, 1]
    albedo: np.ndarray  # [S, S, 3] uint8: the colour at each texel's surface point
    normal: np.ndarray  # [S, S, 3] uint8: its unit canonical normal as (n + 1) / 2

    @property
    def size(self) -> int:
        return int(self.albedo.shape[0])

    def arrays(self, prefix: str = "texture_") -> dict:
        return {prefix + k: getattr(self, k) for k in ("vertex", "faces", "uv", "albedo", "normal")}

    @classmethod
    def from_arrays(cls, arrays: dict, prefix: str = "texture_") -> "SurfaceTexture":
        return cls(*(np.asarray(arrays[prefix + k]) for k in ("vertex", "faces", "uv", "albedo", "normal")))

    def validate(self, num_vertices: int, where: str) -> "SurfaceTexture":
        S = self.albedo.shape[0] if self.albedo.ndim == 3 else -1
        n = self.uv.shape[0] if self.uv.ndim == 2 else -1
        expect = {"vertex": (n,), "faces": (self.faces.shape[0], 3), "uv": (n, 2), "albedo": (S, S, 3),
                  "normal": (S, S, 3)}
        for key, shape in expect.items():
            arr = getattr(self, key)
            if arr.shape != shape or min(shape) <= 0:
                raise ImavatarError(f"{where}: texture field '{key}' must have shape {list(shape)} (non-empty), "
                                    f"got {list(arr.shape)}")
        if self.albedo.dtype != np.uint8 or self.normal.dtype != np.uint8:
            raise ImavatarError(f"{where}: texture maps must be uint8 images")
        if self.vertex.min() < 0 or self.vertex.max() >= num_vertices:
            raise ImavatarError(f"{where}: texture vertices copy mesh vertices outside [0, {num_vertices})")
        if np.unique(self.vertex).size != num_vertices:
            raise ImavatarError(f"{where}: texture vertices copy {np.unique(self.vertex).size} of the mesh's "
                                f"{num_vertices} vertices; every vertex needs a copy")
        if self.faces.min() < 0 or self.faces.max() >= n:
            raise ImavatarError(f"{where}: texture faces index UV vertices outside [0, {n})")
        if not np.isfinite(self.uv).all():
            raise ImavatarError(f"{where}: texture uv contains NaN or inf")
        return self


def newton_step(x: Tensor, sdf: Tensor, grad: Tensor, max_ratio: float = MAX_STEP_RATIO) -> Tensor:
    """One Newton step of sdf(x) = 0 along the gradient, x - sdf grad / |grad|^2, its length
    |sdf| / |grad| capped at max_ratio |sdf|. x, grad: [N, 3], sdf: [N] -> [N, 3]"""
    length = grad.norm(dim=-1)
    direction = grad / length.clamp(min=1e-12)[:, None]
    return x - (sdf / length.clamp(min=1.0 / max_ratio))[:, None] * direction


def surface_samples(avatar, points: Tensor, cond=None, steps: int = NEWTON_STEPS, chunk: int = CHUNK,
                    progress: bool | None = None, shade: bool = True, desc: str = "baking texture") -> dict:
    """Points near the canonical surface [N, 3] -> x [N, 3] on it (after `steps` Newton steps), sdf [N]
    left there and, with `shade`, normal [N, 3] (unit canonical) and colour [N, 3] (a shaded texture's
    albedo) under `cond`."""
    cond = cond if cond is not None else avatar.canonical_condition()
    out: dict = {}
    for s in tqdm(range(0, points.shape[0], chunk), desc=desc, unit="chunk", disable=progress is False, leave=False):
        x = points[s:s + chunk].to(avatar.device, avatar.dtype)
        frame = torch.zeros(x.shape[0], dtype=torch.long, device=x.device)
        for _ in range(steps):
            sdf, _, grad = avatar.sdf_gradient(x, frame, cond)
            x = newton_step(x, sdf.detach(), grad.detach()).detach()
        if shade:
            sdf, feature, grad = avatar.sdf_gradient(x, frame, cond)
            normal = torch.nn.functional.normalize(grad.detach(), dim=-1)
            with torch.no_grad():
                colour = avatar.color_points(x, normal, feature.detach(), frame, cond, lit=False)
            part = {"x": x, "sdf": sdf, "normal": normal, "colour": colour}
        else:
            with torch.no_grad():
                part = {"x": x, "sdf": avatar.sdf_points(x, frame, cond)}
        for key, value in part.items():
            out.setdefault(key, []).append(value.detach().cpu())
    return {k: torch.cat(v).numpy() for k, v in out.items()}


def lattice_bary(k: int) -> np.ndarray:
    """Barycentrics of a triangle's k-lattice, the points (i, j) with i + j <= k ordered by i then j:
    [(k + 1)(k + 2) / 2, 3], point (i, j) = ((k - i - j) / k, i / k, j / k)."""
    ij = np.array([(i, j) for i in range(k + 1) for j in range(k + 1 - i)], np.float64)
    return np.stack([k - ij.sum(1), ij[:, 0], ij[:, 1]], 1) / k


def lattice_weights(bary: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Where barycentrics [N, 3] fall on the k-lattice of their triangle: the three lattice points of the
    sub-triangle holding each (indices [N, 3] into lattice_bary(k)) and their weights [N, 3] (sum 1)."""
    b = np.clip(bary, 0.0, None)
    b = b / b.sum(1, keepdims=True)
    s, t = k * b[:, 1], k * b[:, 2]
    i = np.minimum(np.floor(s), k - 1).astype(np.int64)
    j = np.minimum(np.floor(t), k - 1 - i).astype(np.int64)
    fs, ft = s - i, t - j
    upper = (fs + ft > 1.0) & (i + j <= k - 2)  # the sub-triangle (i+1, j+1), (i, j+1), (i+1, j)

    def index(a, c):  # lattice point (a, c) -> its row in lattice_bary(k)
        return a * (k + 1) - a * (a - 1) // 2 + c

    lower_idx = np.stack([index(i, j), index(i + 1, j), index(i, j + 1)], 1)
    upper_idx = np.stack([index(i + 1, j + 1), index(i, j + 1), index(i + 1, j)], 1)
    lower_w = np.stack([1.0 - fs - ft, fs, ft], 1)
    upper_w = np.stack([fs + ft - 1.0, 1.0 - fs, 1.0 - ft], 1)
    return np.where(upper[:, None], upper_idx, lower_idx), np.where(upper[:, None], upper_w, lower_w)


class TexelSurface:
    """Where texels of a mesh's charts lie on the implicit surface, and what is read there.

    Projecting every texel by Newton steps costs `steps` more sdf gradients per texel. The projection
    is smooth over a triangle, so where there are more texels than lattice points it is made on a
    k-lattice of each triangle (k = LATTICE) instead, and a texel's point interpolates its
    sub-triangle's projected corners, off the surface by the sub-triangle's sagitta (about
    (edge / k)^2 / (8 radius of curvature): well under a pixel). The texel's own sdf gradient and
    colour are then read at that point."""

    def __init__(self, avatar, corners: np.ndarray, faces: np.ndarray, cond=None, steps: int = NEWTON_STEPS,
                 lattice: int = LATTICE, progress: bool | None = None):
        """corners: [V', 3] canonical positions of the chart vertices, faces: [F, 3] into them"""
        self.avatar, self.cond, self.steps, self.lattice, self.progress = avatar, cond, steps, int(lattice), progress
        self.tri = np.asarray(corners, np.float64)[faces]  # [F, 3, 3]
        self._projected: np.ndarray | None = None

    def lattice_points(self) -> int:
        return len(self.tri) * len(lattice_bary(self.lattice))

    def projected(self) -> np.ndarray:
        """The lattice points of every triangle on the surface: [F, L, 3] (computed once)."""
        if self._projected is None:
            points = np.einsum("lk,fkd->fld", lattice_bary(self.lattice), self.tri)
            flat = torch.as_tensor(points.reshape(-1, 3), dtype=torch.float32)
            projected = surface_samples(self.avatar, flat, self.cond, self.steps, progress=self.progress,
                                        shade=False, desc="projecting onto the surface")["x"]
            self._projected = projected.reshape(points.shape)
        return self._projected

    def points(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """texels' faces [N] and barycentrics [N, 3] -> their points, on the surface from the lattice [N, 3]"""
        idx, w = lattice_weights(bary, self.lattice)
        return np.einsum("nk,nkd->nd", w, self.projected()[face[:, None], idx])

    def sample(self, face: np.ndarray, bary: np.ndarray) -> np.ndarray:
        """bake_texture's sampler: -> [N, 6] colour and normal as (n + 1) / 2, in [0, 1]"""
        if len(face) > self.lattice_points():
            points, steps = self.points(face, bary), 0
        else:  # fewer texels than lattice points: project the texels themselves
            points, steps = np.einsum("nk,nkd->nd", bary, self.tri[face]), self.steps
        s = surface_samples(self.avatar, torch.as_tensor(points, dtype=torch.float32), self.cond, steps,
                            progress=self.progress)
        return np.concatenate([s["colour"], 0.5 * (s["normal"] + 1.0)], 1)


def bake_surface_texture(avatar, vertices: np.ndarray, faces: np.ndarray, size: int, cond=None,
                         steps: int = NEWTON_STEPS, lattice: int = LATTICE,
                         progress: bool | None = None) -> SurfaceTexture:
    """UV charts of a canonical mesh (vertices [V, 3], faces [F, 3]) and its albedo and normal maps
    (size x size texels), read from the avatar's implicit surface; see the module docstring."""
    from imavatar.export.uv import bake_texture, unwrap  # deferred: a source without a texture never needs it

    if int(size) < 8:
        raise ImavatarError(f"texture bake: size must be at least 8 texels, got {size}")
    vertices = np.asarray(vertices, np.float64)
    vmapping, uv_faces, uv = unwrap(vertices, np.asarray(faces))
    surface = TexelSurface(avatar, vertices[vmapping], uv_faces, cond, steps, lattice, progress)
    maps = bake_texture(uv, uv_faces, int(size), surface.sample)
    return SurfaceTexture(vmapping, uv_faces, uv, np.ascontiguousarray(maps[..., :3]),
                          np.ascontiguousarray(maps[..., 3:]))
