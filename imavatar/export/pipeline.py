"""imavatar export, as a function: source -> rig -> (decimation, UV texture, animation) -> .glb + sidecar."""
from __future__ import annotations

import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import torch

from ..errors import ImavatarError, check_choices, choice
from ..morphable.spec import JOINT_NAMES, N_EXPR, PARENTS
from .decimate import closest_surface_points, decimate_to, interpolate
from .gltf import Texture, build_gltf, encode_png, to_glb_bytes
from .rig import POSE_FEATURE_JOINTS, ExportRig, rig_from_baked, rig_from_head, truncate_expressions
from .uv import bake_texture, unwrap


@dataclass
class ExportOptions:
    mesh_res: int = 256
    """marching-cubes grid resolution (checkpoints)"""
    expressions: int = N_EXPR
    """number of expression morph targets"""
    texture: str = choice("vertex", ("vertex", "uv"))
    """vertex colours, or a UV texture (xatlas unwrap)"""
    texture_size: int = 1024
    """UV texture width and height"""
    pose_correctives: str = choice("morph", ("morph", "none"))
    """36 pose-corrective morph targets driven by the joint rotations (see the sidecar)"""
    decimate: int | None = None
    """decimate to about this many faces"""
    animation: str | None = None
    """flame_params.json (or its folder): adds keyframed morph weights and joint rotations at 25 fps"""
    device: str = "cpu"
    progress: bool = True
    trust: bool = False  # open checkpoints that need the full unpickler (--trust-checkpoint)

    def check(self) -> None:
        if not 0 <= self.expressions <= N_EXPR:
            raise ImavatarError(f"--expressions {self.expressions}: expected 0..{N_EXPR}")
        check_choices(self)
        if self.mesh_res < 8:
            raise ImavatarError(f"--mesh-res {self.mesh_res}: expected a grid resolution of at least 8")
        if not 8 <= self.texture_size <= 8192:
            raise ImavatarError(f"--texture-size {self.texture_size}: expected 8..8192")


@dataclass
class ExportResult:
    glb: Path
    sidecar: Path
    vertices: int
    faces: int
    targets: int
    max_dropped_weight: float


def is_builtin_source(src: str) -> bool:
    """builtin:K or a FLAME model file (exported as itself), as opposed to a checkpoint."""
    return src.startswith("builtin") or src.endswith((".pkl", ".npz"))


def sidecar_path(glb: Path) -> Path:
    return glb.with_suffix(".rig.json")


# ---------------------------------------------------------------------------- sources
def head_source(src: str, opts: ExportOptions):
    """builtin:K or a FLAME file -> (rig, colour sampler)"""
    from ..morphable.head import MorphableHead
    from ..morphable.subject import resolve_subject

    head = MorphableHead(resolve_subject(src)).double()
    rig = rig_from_head(head, src)
    if opts.decimate:
        v, f = decimate_to(rig.vertices, rig.faces, opts.decimate)
        _, face, bary = closest_surface_points(rig.vertices, rig.faces, v)
        rig = transfer(rig, face, bary, f)

    def sampler(r: ExportRig):
        return lambda face, bary: interpolate(r.colors, r.faces, face, bary)

    return rig, sampler


def checkpoint_source(src: str, opts: ExportOptions):
    """ckpt.pt -> (rig, colour sampler evaluating the texture field at canonical points)"""
    from ..extract.avatar_mesh import bake_mesh, canonical_mesh
    from ..train.model_io import load_trained_avatar, resolve_device

    trained = load_trained_avatar(src, resolve_device(opts.device), trust=opts.trust)
    avatar = trained.avatar
    if getattr(avatar, "per_condition_geometry", False):
        raise ImavatarError(f"{src}: a {trained.method} avatar's expressions live in a conditioned field, which "
                            "glTF morph targets cannot hold; use `imavatar mesh` for per-frame meshes")
    mesh = canonical_mesh(avatar, opts.mesh_res, progress=opts.progress)
    if opts.decimate:
        v, f = decimate_to(np.asarray(mesh.vertices), np.asarray(mesh.faces), opts.decimate)
        pos, _, _ = closest_surface_points(np.asarray(mesh.vertices), np.asarray(mesh.faces), v)
        import trimesh
        mesh = trimesh.Trimesh(pos, f, process=False)
    baked = bake_mesh(avatar, mesh)
    missing = [k for k in ("E", "P", "W") if k not in baked.fields]
    if missing:
        raise ImavatarError(f"{src}: the avatar's deformer has no {missing} fields; only IMAvatar's "
                            "morphing deformer can be exported as blendshapes and skinning")
    rig = rig_from_baked(avatar.head, baked.vertices, baked.faces, baked.fields, src)

    def sampler(r: ExportRig):
        def color_at(face, bary):
            pts = torch.as_tensor(interpolate(r.canonical, r.faces, face, bary) * r.unit, dtype=avatar.dtype)
            return avatar.bake(pts.to(avatar.device))["rgb"].clamp(0, 1).cpu().double().numpy()
        return color_at

    return rig, sampler


def transfer(rig: ExportRig, face: np.ndarray, bary: np.ndarray, new_faces: np.ndarray) -> ExportRig:
    """The rig's per-vertex attributes at surface points (face [N], bary [N, 3]) -> a rig on them."""
    f = rig.faces
    at = lambda a: interpolate(a, f, face, bary)  # noqa: E731
    W = at(rig.W)
    return replace(rig, vertices=at(rig.vertices), faces=new_faces, E=at(rig.E), P=at(rig.P),
                   W=W / W.sum(1, keepdims=True), colors=at(rig.colors), canonical=at(rig.canonical))


# ---------------------------------------------------------------------------- export
def export_avatar(src: str, out: str | Path, opts: ExportOptions | None = None) -> ExportResult:
    from .animation import keyframes, read_flame_params

    opts = opts or ExportOptions()
    opts.check()
    out = Path(out)
    if out.suffix.lower() != ".glb":
        raise ImavatarError(f"--out {out}: expected a .glb file")
    if not is_builtin_source(src) and not Path(src).is_file():
        raise ImavatarError(f"{src}: checkpoint not found (expected RUN/ckpt.pt or builtin:K)")
    anim = read_flame_params(opts.animation) if opts.animation else None
    rig, sampler = (head_source if is_builtin_source(src) else checkpoint_source)(src, opts)
    rig = truncate_expressions(rig, opts.expressions)
    texture = None
    if opts.texture == "uv":
        vmap, faces, uv = unwrap(rig.vertices, rig.faces)
        rig = rig.subset(vmap, faces)  # seams split vertices; their attributes are copied
        image = bake_texture(uv, rig.faces, opts.texture_size, sampler(rig))
        texture = Texture(encode_png(image), uv)
    correctives = opts.pose_correctives == "morph"
    kf = keyframes(rig, anim[0], anim[1], correctives) if anim is not None else None
    gltf, facts = build_gltf(rig, correctives, texture, kf)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_bytes(to_glb_bytes(gltf))
    side = sidecar_path(out)
    side.write_text(json.dumps(sidecar(rig, facts, correctives, kf is not None), indent=1))
    return ExportResult(out, side, len(rig.vertices), len(rig.faces), len(facts["target_names"]),
                        facts["max_dropped_weight"])


def sidecar(rig: ExportRig, facts: dict, correctives: bool, animated: bool) -> dict:
    """How to drive the export from FLAME parameters (the glTF cannot say it itself)."""
    mapping = [{"target": f"pose_{9 * i + 3 * r + c:02d}", "joint": name, "row": r, "col": c,
                "weight": f"R_{name}[{r}][{c}]" + (" - 1" if r == c else "")}
               for i, name in enumerate(POSE_FEATURE_JOINTS) for r in range(3) for c in range(3)]
    return {
        "format": "imavatar-gltf-rig", "version": 1, "source": rig.source,
        "units": "metres (imavatar units / 4)", "imavatar_units_per_metre": rig.unit,
        "up": "+y", "facing": "+z",
        "bind_pose": rig.bind_pose,
        "rest_pose": "FLAME rest: every joint rotation zero (jaw closed), zero expression",
        "joints": list(JOINT_NAMES), "parents": [int(p) for p in PARENTS],
        "rest_joints": rig.rest_joints.tolist(),
        "morph_targets": facts["target_names"],
        "expression_weights": "weight of expr_KK = FLAME expression coefficient KK",
        "pose_correctives": (
            {"weight": "pose_KK = (R_j - I)[row][col], R_j the joint's local rotation (axis-angle pose "
                       "-> matrix), joints neck, jaw, eye_l, eye_r, relative to the rest pose",
             "mapping": mapping} if correctives else None),
        "joint_rotation": "local rotation of joint node j = axis-angle pose[3j:3j+3] (radians)",
        "joint_translation": {
            "formula": "t_j = rest_offset_j + (I - R_j) (D_j . expression); rest_offset_j = "
                       "rest_joints[j] - rest_joints[parent[j]] (the glTF default translation)",
            "why": "FLAME's joints move with the expression; this keeps glTF skinning exact. "
                   "Setting rotations only leaves an error of |(I - R_j) D_j . expression|",
            "D": rig.joint_expr_dirs.tolist(),
            "max_offset_per_unit_expression": float(np.linalg.norm(rig.joint_expr_dirs, axis=-1).max(initial=0)),
        },
        "skin": {"influences": 4, "max_dropped_weight": facts["max_dropped_weight"]},
        "animation": {"fps": 25.0, "channels": "mesh weights, joint rotation and translation"} if animated else None,
    }
