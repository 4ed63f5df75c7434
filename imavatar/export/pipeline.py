"""imavatar export, as a function: source -> rig (decimated) -> UV textures baked from the full surface
-> (animation) -> .glb + sidecar, and the web page."""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import ImavatarError, check_choices, choice
from ..morphable.spec import JOINT_NAMES, N_EXPR, PARENTS
from .bake import MeshOnSurface, bake_maps
from .gltf import Texture, build_gltf, encode_image, to_glb_bytes, unit_normals
from .rig import POSE_FEATURE_JOINTS, ExportRig, truncate_expressions
from .sources import Source, checkpoint_source, head_source
from .tangents import vertex_tangents
from .uv import unwrap

WEB_FACES = 20000


@dataclass
class ExportOptions:
    mesh_res: int = 256
    """marching-cubes grid resolution (checkpoints)"""
    faces: int = WEB_FACES
    """decimate to about this many faces (a web page or game engine's size)"""
    full: bool = False
    """keep every face of the extracted mesh (or of the head's own mesh): no decimation, no normal map"""
    expressions: int = N_EXPR
    """number of expression morph targets"""
    texture: str = choice("uv", ("uv", "vertex"))
    """a UV texture (xatlas unwrap) baked from the full-resolution surface, or vertex colours"""
    texture_size: int = 1024
    """UV texture width and height"""
    image_format: str = choice("jpeg", ("jpeg", "png"))
    """the colour texture's encoding (the normal map is always PNG)"""
    normal_map: bool = True
    """a tangent-space normal map of the full-resolution surface, when the mesh is decimated and lit"""
    material: str = choice("auto", ("auto", "lit", "unlit"))
    """lit: an albedo the scene's lights shade (with the normal map); unlit: shading baked in; auto: lit unless
    the avatar's texture is radiance (a texture field without shading)"""
    quantize: bool = True
    """morph targets as normalized SHORTs (KHR_mesh_quantization, 31 micrometre steps)"""
    pose_correctives: str = choice("morph", ("morph", "none"))
    """36 pose-corrective morph targets driven by the joint rotations (see the sidecar)"""
    animation: str | None = None
    """flame_params.json (or its folder): adds keyframed morph weights and joint rotations at 25 fps"""
    html: bool = False
    """also write a self-contained web page with sliders beside the .glb (--out PAGE.html writes only the page)"""
    three: str | None = None
    """the npm package three (its folder) the page inlines; default: where scripts/setup_three.sh puts it"""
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
        if self.faces < 4:
            raise ImavatarError(f"--faces {self.faces}: expected a face count of at least 4")


@dataclass
class ExportResult:
    glb: Path | None  # None when only a page was written
    sidecar: Path | None
    html: Path | None
    vertices: int
    faces: int
    targets: int
    max_dropped_weight: float
    glb_bytes: int
    texture: str  # e.g. "1024 px jpeg + normal map", "vertex colours"


def is_builtin_source(src: str) -> bool:
    """builtin:K or a FLAME model file (exported as itself), as opposed to a checkpoint."""
    return src.startswith("builtin") or src.endswith((".pkl", ".npz"))


def sidecar_path(glb: Path) -> Path:
    return glb.with_suffix(".rig.json")


def write_atomic(path: Path, data: bytes) -> None:
    """Readers never see half a file, and a failed write leaves the old one."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        tmp.write_bytes(data)
        os.replace(tmp, path)
    except OSError as err:
        raise ImavatarError(f"{path}: could not write the file ({err.strerror or err})") from None


def is_lit(opts: ExportOptions, source: Source) -> bool:
    return opts.material == "lit" or (opts.material == "auto" and source.albedo)


def textured(rig: ExportRig, source: Source, opts: ExportOptions, lit: bool) -> tuple[ExportRig, np.ndarray, Texture]:
    """UV-unwrap the export mesh and bake its textures from the full surface -> the rig on the split
    vertices, their normals [V', 3] and the texture."""
    normals = unit_normals(rig.vertices, rig.faces)  # before the seams split vertices: no lighting seams
    vmap, faces, uv = unwrap(rig.vertices, rig.faces)
    rig, normals = rig.subset(vmap, faces), normals[vmap]
    tangents = vertex_tangents(rig.vertices, normals, uv, faces) if (
        lit and source.decimated and opts.normal_map) else None
    mesh = MeshOnSurface(rig.canonical, faces, uv, normals, tangents, on_fine=not source.decimated)
    color, normal = bake_maps(mesh, source.fine, opts.texture_size, progress=opts.progress)
    texture = Texture(encode_image(color, opts.image_format), uv,
                      None if normal is None else encode_image(normal, "png"), tangents)
    return rig, normals, texture


def output_paths(out: Path, html: bool) -> tuple[Path | None, Path | None]:
    """--out (and --html) -> the .glb to write (None: only a page) and the page (None: no page)."""
    suffix = out.suffix.lower()
    if suffix not in (".glb", ".html"):
        raise ImavatarError(f"--out {out}: expected a .glb file (or a .html page)")
    if suffix == ".html":
        return None, out
    return out, (out.with_suffix(".html") if html else None)


# ---------------------------------------------------------------------------- export
def export_avatar(src: str, out: str | Path, opts: ExportOptions | None = None) -> ExportResult:
    from .animation import keyframes, read_flame_params

    opts = opts or ExportOptions()
    opts.check()
    glb_path, html_path = output_paths(Path(out), opts.html)
    if not is_builtin_source(src) and not Path(src).is_file():
        raise ImavatarError(f"{src}: checkpoint not found (expected RUN/ckpt.pt or builtin:K)")
    three = None
    if html_path is not None:
        from .web import find_three
        three = find_three(opts.three)  # before the slow part: a missing three.js is one line, at once
    anim = read_flame_params(opts.animation) if opts.animation else None
    source = (head_source if is_builtin_source(src) else checkpoint_source)(src, opts)
    rig = truncate_expressions(source.rig, opts.expressions)
    lit = is_lit(opts, source)
    texture, normals = None, None
    if opts.texture == "uv":
        rig, normals, texture = textured(rig, source, opts, lit)
    correctives = opts.pose_correctives == "morph"
    kf = keyframes(rig, anim[0], anim[1], correctives) if anim is not None else None
    gltf, facts = build_gltf(rig, correctives, texture, kf, lit=lit, quantize=opts.quantize, normals=normals)
    glb = to_glb_bytes(gltf)
    side = sidecar(rig, facts, correctives, kf is not None, lit, source.light)
    if glb_path is not None:
        write_atomic(glb_path, glb)
        write_atomic(sidecar_path(glb_path), json.dumps(side, indent=1).encode())
    if html_path is not None:
        from .web import page_html
        write_atomic(html_path, page_html(glb, side, three).encode())
    kind = "vertex colours" if texture is None else (
        f"{opts.texture_size} px {opts.image_format}" + (" + normal map" if texture.normal else ""))
    return ExportResult(glb_path, None if glb_path is None else sidecar_path(glb_path), html_path,
                        len(rig.vertices), len(rig.faces), len(facts["target_names"]), facts["max_dropped_weight"],
                        len(glb), kind)


def sidecar(rig: ExportRig, facts: dict, correctives: bool, animated: bool, lit: bool,
            light: np.ndarray | None = None) -> dict:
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
        "material": "lit: an albedo for the scene's lights" if lit else "unlit: shading baked into the colours",
        "lighting": None if light is None else {
            "model": "sh9", "coefficients": np.asarray(light).tolist(),
            "formula": "rgb = baseColor * sum_k coefficients[k] * Y_k(n): the avatar's learned irradiance, Y_k the "
                       "real spherical harmonics of degree <= 2 (imavatar/fields/shading.py sh_basis order), n the "
                       "unit normal in the glTF frame; the renders' light, for the exported albedo"},
        "animation": {"fps": 25.0, "channels": "mesh weights, joint rotation and translation"} if animated else None,
    }
