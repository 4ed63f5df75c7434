"""Trained checkpoints as avatar sources, and `open_source(SRC)`: the command line's SRC / --flame ->
a source (a ground-truth head, viewer/source.py, or a checkpoint).

`load_checkpoint_source(path)` reads a checkpoint of `imavatar train` with the library's
checked loader (missing, truncated, corrupt, foreign or incompatible files give one clear
error), then:
  1. extracts the canonical mesh (marching cubes of the canonical sdf, largest component) and
     decimates it, keeping more triangles where the surface curves (lips, eyelids, nostrils, ears:
     imavatar/export/decimate.py), to about MESH_FACES: a fine grid's features at a coarse grid's
     cost per frame (the 64^3 grid alone loses the lips' and eyelids' shape);
  2. bakes the deformation field at its vertices once: E [V, 50, 3], P [V, 36, 3],
     W [V, 5], and the texture field's colours at the canonical pose; and, for surface avatars,
     UV charts with albedo and normal maps of the implicit surface (viewer/bake.py), which the
     mesh view lights with the avatar's learned SH light when its texture has one. Colours and
     maps are read at the canonical condition (zero expression, jaw 0.2 rad): what the texture
     field makes of other expressions and jaw poses (through its expression code) the mesh view
     does not show. All of it is cached on disk under the checkpoint's content hash
     (imavatar.morphable.builtin.cache: $IMAVATAR_CACHE_DIR, else ~/.cache/imavatar);
  3. drives the bones with the checkpoint's own head (its J(psi) and theta), and renders
     the implicit view with the library's tracer in a child process (render_worker.py);
     volumetric methods (NerFACE) render by volume rendering there, and their mesh view shows
     the density level set at the neutral expression moving rigidly with the head (`mesh_label`);
  4. takes the training frames' parameters, when recorded, as the slider histograms.
"""
from __future__ import annotations

import hashlib
import os
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from imavatar.errors import ImavatarError

from .bake import SurfaceTexture, bake_surface_texture
from .distribution import ParameterDistribution
from .source import AvatarSource, BakedMesh, GroundTruthSource, HeadDrivenSource, ImplicitImage

MESH_RESOLUTION = 128  # marching-cubes grid of the viewer's mesh (--mesh-res)
MESH_FACES = 6000  # it is decimated to about this many faces (--mesh-faces; 0: all of them)
TEXTURE_SIZE = 1024  # texels a side of the mesh view's maps (--texture-size; 0: per-vertex colours); 2048: no better


def default_texture_size(mesh_resolution: int) -> int:
    """The maps' side for a mesh from a grid of `mesh_resolution`: 8 texels a cell, at most TEXTURE_SIZE
    (1024 for the default 128^3; on the demo a texture on a 64^3 mesh gives 28.9 dB, the geometry limits it)."""
    return min(TEXTURE_SIZE, 8 * max(8, int(mesh_resolution)))
BAKE_VERSION = "1"  # of what the cache holds: raise it when the bake changes
MESH_KEYS = ("vertices", "faces", "E", "P", "W", "colors")


def content_hash(path: Path) -> str:
    """sha256 of a file's bytes (about 0.1 s for a 40 MB checkpoint)."""
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            digest.update(block)
    return digest.hexdigest()


@contextmanager
def torch_threads(n: int):
    """Run heavy torch work on n threads; the viewer otherwise keeps one (app.limit_torch_threads)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(max(1, n))
    try:
        yield
    finally:
        torch.set_num_threads(before)


def can_texture(avatar) -> bool:
    """A surface avatar: an sdf whose gradient gives normals and a texture field colouring its points."""
    return all(hasattr(avatar, k) for k in ("sdf_gradient", "color_points", "geometry"))


def bake_viewer_mesh(avatar, mesh_resolution: int, mesh_faces: int, texture_size: int, where) -> dict:
    """The mesh view's arrays of an avatar: the canonical mesh (decimated to about mesh_faces, 0 = not)
    with E, P, W and colours per vertex (MESH_KEYS) and, when texture_size > 0 and the avatar has a
    surface, its texture (texture_*)."""
    import trimesh

    from imavatar.export.decimate import decimate_to
    from imavatar.extract.avatar_mesh import bake_mesh, canonical_mesh

    tm = canonical_mesh(avatar, mesh_resolution, progress=True)
    if len(tm.faces) == 0:
        raise ImavatarError(f"{where}: the avatar's canonical sdf has no surface inside the bounding cube")
    if 0 < mesh_faces < len(tm.faces):
        tm = trimesh.Trimesh(*decimate_to(np.asarray(tm.vertices), np.asarray(tm.faces), mesh_faces), process=False)
    fields = bake_mesh(avatar, tm).fields
    missing = [k for k in ("E", "P", "W") if k not in fields]
    if missing:
        raise ImavatarError(f"{where}: this avatar's deformation has no per-point {missing} (a baseline model?); "
                            "the viewer's mesh view needs IMAvatar's forward morphing")
    cpu = lambda k: fields[k].detach().cpu().numpy()  # noqa: E731
    out = {"vertices": np.asarray(tm.vertices), "faces": np.asarray(tm.faces), "E": cpu("E"), "P": cpu("P"),
           "W": cpu("W"), "colors": cpu("rgb").clip(0, 1)}
    if texture_size > 0 and can_texture(avatar):
        out.update(bake_surface_texture(avatar, out["vertices"], out["faces"], texture_size, progress=True).arrays())
    return out


class CheckpointSource(HeadDrivenSource):
    """A trained IMAvatar: baked canonical mesh for the mesh view, the tracer for the implicit view."""

    def __init__(self, trained, path: Path, mesh_resolution: int = MESH_RESOLUTION, device: str = "cpu",
                 trust: bool = False, texture_size: int = TEXTURE_SIZE, mesh_faces: int = MESH_FACES):
        from imavatar.morphable.builtin.cache import load_or_build

        from .render_worker import RenderProcess

        avatar = trained.avatar
        name = f"viewer-{content_hash(Path(path))[:24]}-mesh{mesh_resolution}-faces{mesh_faces}-tex{texture_size}"
        with torch_threads(os.cpu_count() or 1):  # before the window and the render worker start
            arrays = load_or_build(name, BAKE_VERSION,
                                   lambda: bake_viewer_mesh(avatar, mesh_resolution, mesh_faces, texture_size, path))
        texture = SurfaceTexture.from_arrays(arrays) if "texture_albedo" in arrays else None
        mesh = BakedMesh(*(arrays[k] for k in MESH_KEYS), texture=texture)
        dist = None
        if len(trained.train_expression):
            dist = ParameterDistribution(trained.train_expression, trained.train_pose)
        self.path = Path(path)
        self.step = trained.step
        self._worker = RenderProcess(path, device, trust=trust)
        # methods without per-vertex deformation say what their mesh view shows instead
        self.mesh_label = getattr(avatar, "mesh_view_note", None)
        super().__init__(f"{path} (step {trained.step})", mesh, avatar.head.spec, self._render,
                         getattr(avatar, "render_label", "implicit render (sphere tracing, fast path)"), dist)
        shading = getattr(getattr(avatar, "texture", None), "shading", None)
        if texture is None:
            self.set_lighting("fixed")  # per-vertex colours, exposure-matched to the renders (ImplicitAvatar.bake)
        elif shading is not None:
            self.set_lighting("sh", shading.coeffs.detach().cpu().numpy())
        else:
            self.set_lighting("none")  # an unshaded texture field's colour is its radiance

    def _render(self, expression, pose, camera, cancel):
        out = self._worker.render(expression, pose, camera.world_mat, camera.K(), camera.size, cancel)
        if out is None:
            return None
        rgb, normal, mask = out
        return ImplicitImage(rgb.astype(np.float32), normal.astype(np.float32), mask.astype(bool))

    def close(self) -> None:
        self._worker.close()


def load_checkpoint_source(path, mesh_resolution: int = MESH_RESOLUTION, trust: bool = False,
                           texture_size: int = TEXTURE_SIZE, mesh_faces: int = MESH_FACES) -> CheckpointSource:
    from imavatar.train.model_io import load_trained_avatar

    path = Path(path)
    if not path.exists():
        raise ImavatarError(f"{path}: not found (SRC is builtin:K, a FLAME model .pkl/.npz, a head spec .npz "
                            "or a checkpoint written by `imavatar train`)")
    if path.is_dir():
        raise ImavatarError(f"{path}: is a folder; expected a checkpoint file (e.g. {path / 'ckpt.pt'})")
    return CheckpointSource(load_trained_avatar(path, trust=trust), path, mesh_resolution, trust=trust,
                            texture_size=texture_size, mesh_faces=mesh_faces)


def open_source(src: str | None, flame: str | None = None, mesh_resolution: int | None = None,
                trust: bool = False, texture_size: int = TEXTURE_SIZE, mesh_faces: int = MESH_FACES) -> AvatarSource:
    """SRC of the command line -> a source.

    builtin:K, a FLAME .pkl/.npz or a HeadSpec .npz (or --flame PATH) -> GroundTruthSource;
    anything else is a checkpoint path, whose canonical mesh is
    extracted at `mesh_resolution` (default MESH_RESOLUTION), decimated to about `mesh_faces` (0: not)
    and textured at `texture_size` (0: per-vertex colours); `trust` opens checkpoints that need the
    full unpickler (--trust-checkpoint).
    """
    from imavatar.morphable.subject import resolve_subject

    if flame is not None:
        return GroundTruthSource(resolve_subject(flame=flame), name=Path(flame).name)
    src = src or "builtin:0"
    if src.startswith("builtin") or Path(src).suffix in (".pkl", ".npz"):
        return GroundTruthSource(resolve_subject(src), name=src)
    return load_checkpoint_source(src, mesh_resolution or MESH_RESOLUTION, trust=trust, texture_size=texture_size,
                                  mesh_faces=mesh_faces)
