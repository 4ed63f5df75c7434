"""Trained checkpoints as avatar sources, and `open_source(SRC)`: the command line's SRC / --flame ->
a source (a ground-truth head, viewer/source.py, or a checkpoint).

`load_checkpoint_source(path)` reads a checkpoint of `imavatar train` with the library's
checked loader (missing, truncated, corrupt, foreign or incompatible files give one clear
error), then:
  1. extracts the canonical mesh (marching cubes of the canonical sdf, largest component);
  2. bakes the deformation field at its vertices once: E [V, 50, 3], P [V, 36, 3],
     W [V, 5], and the texture field's colours at the canonical pose;
  3. drives the bones with the checkpoint's own head (its J(psi) and theta), and renders
     the implicit view with the library's tracer in a child process (render_worker.py);
     volumetric methods (NerFACE) render by volume rendering there, and their mesh view shows
     the density level set at the neutral expression moving rigidly with the head (`mesh_label`);
  4. takes the training frames' parameters, when recorded, as the slider histograms.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from imavatar.errors import ImavatarError

from .distribution import ParameterDistribution
from .source import AvatarSource, BakedMesh, GroundTruthSource, HeadDrivenSource, ImplicitImage

MESH_RESOLUTION = 64  # marching-cubes grid of the viewer's mesh (--mesh-res); 128 takes ~1 min on 2 CPU cores


class CheckpointSource(HeadDrivenSource):
    """A trained IMAvatar: baked canonical mesh for the mesh view, the tracer for the implicit view."""

    def __init__(self, trained, path: Path, mesh_resolution: int = MESH_RESOLUTION, device: str = "cpu",
                 trust: bool = False):
        from imavatar.extract.avatar_mesh import bake_mesh, canonical_mesh

        from .render_worker import RenderProcess

        avatar = trained.avatar
        tm = canonical_mesh(avatar, mesh_resolution, progress=True)
        if len(tm.faces) == 0:
            raise ImavatarError(f"{path}: the avatar's canonical sdf has no surface inside the bounding cube")
        fields = bake_mesh(avatar, tm).fields
        missing = [k for k in ("E", "P", "W") if k not in fields]
        if missing:
            raise ImavatarError(f"{path}: this avatar's deformation has no per-point {missing} (a baseline model?); "
                                "the viewer's mesh view needs IMAvatar's forward morphing")
        cpu = lambda k: fields[k].detach().cpu().numpy()  # noqa: E731
        mesh = BakedMesh(np.asarray(tm.vertices), np.asarray(tm.faces), cpu("E"), cpu("P"), cpu("W"),
                         cpu("rgb").clip(0, 1))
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

    def _render(self, expression, pose, camera, cancel):
        out = self._worker.render(expression, pose, camera.world_mat, camera.K(), camera.size, cancel)
        if out is None:
            return None
        rgb, normal, mask = out
        return ImplicitImage(rgb.astype(np.float32), normal.astype(np.float32), mask.astype(bool))

    def close(self) -> None:
        self._worker.close()


def load_checkpoint_source(path, mesh_resolution: int = MESH_RESOLUTION, trust: bool = False) -> CheckpointSource:
    from imavatar.train.model_io import load_trained_avatar

    path = Path(path)
    if not path.exists():
        raise ImavatarError(f"{path}: not found (SRC is builtin:K, a FLAME model .pkl/.npz, a head spec .npz "
                            "or a checkpoint written by `imavatar train`)")
    if path.is_dir():
        raise ImavatarError(f"{path}: is a folder; expected a checkpoint file (e.g. {path / 'ckpt.pt'})")
    return CheckpointSource(load_trained_avatar(path, trust=trust), path, mesh_resolution, trust=trust)


def open_source(src: str | None, flame: str | None = None, mesh_resolution: int | None = None,
                trust: bool = False) -> AvatarSource:
    """SRC of the command line -> a source.

    builtin:K, a FLAME .pkl/.npz or a HeadSpec .npz (or --flame PATH) -> GroundTruthSource;
    anything else is a checkpoint path, whose canonical mesh is
    extracted at `mesh_resolution` (default MESH_RESOLUTION); `trust` opens
    checkpoints that need the full unpickler (--trust-checkpoint).
    """
    from imavatar.morphable.subject import resolve_subject

    if flame is not None:
        return GroundTruthSource(resolve_subject(flame=flame), name=Path(flame).name)
    src = src or "builtin:0"
    if src.startswith("builtin") or Path(src).suffix in (".pkl", ".npz"):
        return GroundTruthSource(resolve_subject(src), name=src)
    return load_checkpoint_source(src, mesh_resolution or MESH_RESOLUTION, trust=trust)
