"""Avatar sources: what the viewer shows and drives.

A source gives the canonical mesh with per-vertex fields baked once (E [V, 50, 3],
P [V, 36, 3], W [V, 5], colours; optionally UV charts with albedo and normal maps), how the
mesh view lights it (viewer/shading.py), the bone transforms and pose features of a state
(Eq. 5), optionally an implicit render and the training distribution of the parameters.

  GroundTruthSource(spec)   the morphable head itself with its true E/P/W (debugging,
                            comparison); its "implicit" slot is a CPU reference raster of
                            the posed ground-truth mesh, labelled as such
  checkpoint sources        trained avatars, see viewer/checkpoint.py
"""
from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import torch

from imavatar.errors import ImavatarError
from imavatar.morphable import N_EXPR, N_JOINTS, N_POSE_FEATURES, HeadSpec, MorphableHead
from imavatar.morphable import lbs as L

from .bake import SurfaceTexture
from .camera import ViewCamera
from .distribution import ParameterDistribution
from .params import EXPR_NAMES, expression_labels
from .shading import LIGHTINGS, sh_uniform


@dataclass
class BakedMesh:
    """The canonical mesh with its per-vertex deformation fields, in scaled units."""

    vertices: np.ndarray  # [V, 3] canonical x_c
    faces: np.ndarray  # [F, 3]
    E: np.ndarray  # [V, 50, 3] expression blendshapes
    P: np.ndarray  # [V, 36, 3] pose correctives
    W: np.ndarray  # [V, 5] skinning weights
    colors: np.ndarray  # [V, 3] in [0, 1]
    texture: SurfaceTexture | None = None  # UV charts and maps over these vertices (None: vertex colours)

    def __post_init__(self) -> None:
        f32 = lambda a: np.ascontiguousarray(a, dtype=np.float32)  # noqa: E731
        self.vertices, self.E, self.P, self.W, self.colors = map(f32, (self.vertices, self.E, self.P, self.W, self.colors))
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32)

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    def validate(self, where: str) -> "BakedMesh":
        V = self.vertices.shape[0] if self.vertices.ndim == 2 else -1
        expect = {"vertices": (V, 3), "E": (V, N_EXPR, 3), "P": (V, N_POSE_FEATURES, 3), "W": (V, N_JOINTS),
                  "colors": (V, 3)}
        if V <= 0:
            raise ImavatarError(f"{where}: mesh has no vertices")
        for key, shape in expect.items():
            arr = getattr(self, key)
            if arr.shape != shape:
                raise ImavatarError(f"{where}: mesh field '{key}' must have shape {list(shape)}, got {list(arr.shape)}")
            if not np.isfinite(arr).all():
                raise ImavatarError(f"{where}: mesh field '{key}' contains NaN or inf")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise ImavatarError(f"{where}: mesh faces must be [F, 3] with F > 0, got {list(self.faces.shape)}")
        if self.faces.min() < 0 or self.faces.max() >= V:
            raise ImavatarError(f"{where}: mesh faces index vertices outside [0, {V})")
        if self.texture is not None:
            self.texture.validate(V, where)
            if len(self.texture.faces) != len(self.faces):
                raise ImavatarError(f"{where}: the texture's charts have {len(self.texture.faces)} faces, "
                                    f"the mesh {len(self.faces)}")
        return self


@dataclass
class ImplicitImage:
    """An implicit render of one state and camera."""

    rgb: np.ndarray  # [H, W, 3] in [0, 1]
    normal: np.ndarray  # [H, W, 3] unit camera-frame normals, 0 on background
    mask: np.ndarray  # [H, W] bool


class AvatarSource(ABC):
    """Where an avatar comes from; see the module docstring."""

    name: str = "avatar"
    #: what the implicit view shows for this source; None when it has no implicit view
    implicit_label: str | None = None
    #: a caveat about the mesh view (e.g. it cannot show expressions); None when it shows the avatar itself
    mesh_label: str | None = None
    #: the expression sliders' labels, one per coefficient
    expression_labels: tuple = EXPR_NAMES
    #: how the mesh view lights its colours, one of shading.LIGHTINGS; "sh" uses `sh_light`
    lighting: str = "fixed"
    #: [9, 3] the avatar's learned spherical-harmonics light (world frame), for lighting "sh"
    sh_light: np.ndarray | None = None

    @abstractmethod
    def mesh(self) -> BakedMesh:
        """The canonical mesh with baked E, P, W and colours."""

    @abstractmethod
    def deformation_transforms(self, expression: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """expression [50], pose [15] -> bone transforms [5, 4, 4] (canonical -> deformed), pose feature [36]."""

    def render_implicit(self, expression: np.ndarray, pose: np.ndarray, camera: ViewCamera,
                        cancel: threading.Event | None = None) -> ImplicitImage | None:
        """An implicit render at camera.size, or None when cancelled or unavailable.

        Called off the UI thread; implementations check `cancel` between chunks of work.
        """
        return None

    def training_distribution(self) -> ParameterDistribution | None:
        return None

    def close(self) -> None:
        """Release what the source holds (worker processes); the default holds nothing."""

    def posed_vertices(self, expression: np.ndarray, pose: np.ndarray) -> np.ndarray:
        """CPU reference of the GPU skinning: Eq. 5 with lbs.morph_points. -> [V, 3]"""
        mesh = self.mesh()
        T, feat = self.deformation_transforms(expression, pose)
        t = lambda a: torch.as_tensor(a)[None]  # noqa: E731
        out = L.morph_points(t(mesh.vertices), t(mesh.E), t(mesh.P), t(mesh.W),
                             t(np.asarray(expression, np.float32)), t(feat), t(T))
        return out[0].numpy()


def joint_proxy_spec(spec: HeadSpec) -> HeadSpec:
    """A 5-vertex head whose vertices are the regressed joints of `spec`.

    The bone transforms and pose features of Eq. 5 depend on the mesh only through the
    joints J(psi) = J_reg (v_template + E psi), which is linear in psi: the proxy's
    v_template = J_reg v_template, expr_dirs = J_reg E and an identity regressor give
    the same `deformation_transforms` at the cost of 5 vertices instead of V.
    """
    J = spec.j_regressor.astype(np.float64)  # [5, V]
    n = J.shape[0]
    return HeadSpec(
        v_template=(J @ spec.v_template).astype(np.float32),
        faces=np.array([[0, 1, 2]]),
        expr_dirs=np.einsum("jv,vkd->jkd", J, spec.expr_dirs).astype(np.float32),
        pose_dirs=np.zeros((n, N_POSE_FEATURES, 3), np.float32),
        weights=np.eye(n, dtype=np.float32),
        j_regressor=np.eye(n, dtype=np.float32),
        lmk_faces=np.zeros(68, np.int64),
        lmk_bary=np.full((68, 3), 1 / 3, np.float32),
        parents=spec.parents,
        name=f"{spec.name} (joints)",
    )


class HeadDrivenSource(AvatarSource):
    """An avatar whose bones are those of a morphable head (IMAvatar's J(psi) and theta).

    mesh: the canonical mesh with baked fields; spec: the head whose bone transforms and
    pose features drive Eq. 5; render_fn(expression, pose, camera, cancel) ->
    ImplicitImage | None gives the implicit view (None: no implicit view).
    """

    def __init__(self, name: str, mesh: BakedMesh, spec: HeadSpec, render_fn=None,
                 implicit_label: str | None = None, distribution: ParameterDistribution | None = None):
        self.name = name
        self.expression_labels = expression_labels(spec.name)
        self.bones = MorphableHead(joint_proxy_spec(spec)).eval()
        self._mesh = mesh.validate(name)
        self._render_fn = render_fn
        self.implicit_label = implicit_label if render_fn is not None else None
        self._distribution = distribution

    def mesh(self) -> BakedMesh:
        return self._mesh

    def set_lighting(self, lighting: str, sh_light: np.ndarray | None = None) -> None:
        if lighting not in LIGHTINGS:
            raise ImavatarError(f"{self.name}: unknown lighting '{lighting}', expected one of {list(LIGHTINGS)}")
        if lighting == "sh":
            sh_uniform(sh_light, f"{self.name}: SH light")  # checks it
        self.lighting, self.sh_light = lighting, None if sh_light is None else np.asarray(sh_light, np.float32)

    def deformation_transforms(self, expression, pose):
        with torch.no_grad():
            T, feat = self.bones.deformation_transforms(torch.as_tensor(np.asarray(expression, np.float32))[None],
                                                        torch.as_tensor(np.asarray(pose, np.float32))[None])
        return T[0].numpy(), feat[0].numpy()

    def render_implicit(self, expression, pose, camera, cancel=None):
        if self._render_fn is None:
            return None
        return self._render_fn(expression, pose, camera, cancel)

    def training_distribution(self):
        return self._distribution


class GroundTruthSource(HeadDrivenSource):
    """The morphable head itself: canonical mesh (zero expression, jaw open 0.2 rad) and its true E/P/W.

    Its implicit slot shows a CPU reference raster of the posed ground-truth mesh,
    labelled as such; a trained checkpoint shows its sphere-traced render there.
    """

    LABEL = "reference raster of the ground-truth mesh (CPU), not an implicit render"

    def __init__(self, spec: HeadSpec, name: str | None = None, distribution: ParameterDistribution | None = None):
        head = MorphableHead(spec).eval()
        with torch.no_grad():
            mesh = BakedMesh(head.canonical_mesh().numpy(), head.faces.numpy(), head.expr_dirs.numpy(),
                             head.pose_dirs.numpy(), head.weights.numpy(), head.colors.numpy().clip(0, 1))
        super().__init__(name or spec.name, mesh, spec, self._reference_render, self.LABEL, distribution)

    def _reference_render(self, expression, pose, camera, cancel):
        from .reference_raster import Cancelled, render_reference

        def check():
            if cancel is not None and cancel.is_set():
                raise Cancelled

        try:
            check()
            verts = self.posed_vertices(expression, pose)
            out = render_reference(verts, self._mesh.faces, self._mesh.colors, camera, check)
        except Cancelled:
            return None
        return ImplicitImage(out["rgb"].astype(np.float32), out["normal"].astype(np.float32), out["mask"])
