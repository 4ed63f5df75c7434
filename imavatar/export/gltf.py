"""Writing an ExportRig as a binary glTF (.glb) with pygltflib.

Layout: node 0 is the skinned mesh, nodes 1..5 the joints global > neck > (jaw, eye_l,
eye_r); the skin lists the joints in FLAME order, so JOINTS_0 indices are FLAME joint
indices. Morph targets: expr_00.. then (optionally) pose_00..pose_35, named in the mesh's
extras.targetNames. Vertex colours are stored linear (glTF's convention), textures sRGB.
"""
from __future__ import annotations

import io
from dataclasses import dataclass, field

import numpy as np
import pygltflib as G

from ..mesh_utils import vertex_normals
from ..morphable.spec import JOINT_NAMES, PARENTS
from .rig import ExportRig, top_influences

MESH_NODE = 0
JOINT_NODES = list(range(1, 1 + len(JOINT_NAMES)))
FLOAT, UBYTE, UINT = G.FLOAT, G.UNSIGNED_BYTE, G.UNSIGNED_INT


def expression_target_names(k: int) -> list[str]:
    return [f"expr_{i:02d}" for i in range(k)]


def pose_target_names() -> list[str]:
    return [f"pose_{i:02d}" for i in range(36)]


@dataclass
class Texture:
    png: bytes  # sRGB PNG
    uv: np.ndarray  # [V, 2] glTF UV (origin top-left of the image)


@dataclass
class Keyframes:
    """A sampled animation: per frame morph weights and joint-node local TRS."""

    times: np.ndarray  # [T] seconds
    weights: np.ndarray  # [T, M] morph weights in target order
    rotations: np.ndarray  # [T, 5, 4] quaternions (x, y, z, w)
    translations: np.ndarray  # [T, 5, 3]
    name: str = "flame_params"


@dataclass
class _Blob:
    """Accumulates the binary buffer and its views/accessors."""

    gltf: G.GLTF2
    data: bytearray = field(default_factory=bytearray)

    def add(self, array: np.ndarray, kind: str, component: int, target: int | None = None,
            bounds: bool = False) -> int:
        array = np.ascontiguousarray(array)
        while len(self.data) % 4:
            self.data.append(0)
        offset = len(self.data)
        self.data += array.tobytes()
        self.gltf.bufferViews.append(G.BufferView(buffer=0, byteOffset=offset, byteLength=array.nbytes,
                                                  target=target))
        count = array.shape[0]
        acc = G.Accessor(bufferView=len(self.gltf.bufferViews) - 1, componentType=component, count=count,
                         type=kind)
        if bounds:
            flat = array.reshape(count, -1)
            acc.min = [float(x) for x in flat.min(0)]
            acc.max = [float(x) for x in flat.max(0)]
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0, 1)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def unit_normals(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Vertex normals [V, 3], +y where a vertex has none (glTF wants unit normals)."""
    n = vertex_normals(v, faces)
    return np.where(n.any(1, keepdims=True), n, np.array([0.0, 1.0, 0.0]))


def build_gltf(rig: ExportRig, correctives: bool, texture: Texture | None = None,
               animation: Keyframes | None = None, extras: dict | None = None) -> tuple[G.GLTF2, dict]:
    """-> the glTF document (binary blob attached) and facts for the sidecar."""
    gltf = G.GLTF2(asset=G.Asset(generator="imavatar export", version="2.0"))
    gltf.buffers.append(G.Buffer())
    blob = _Blob(gltf)
    ARRAY, ELEMENT = G.ARRAY_BUFFER, G.ELEMENT_ARRAY_BUFFER

    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    joints, weights, dropped = top_influences(rig.W)
    attrs = G.Attributes(
        POSITION=blob.add(f32(rig.vertices), G.VEC3, FLOAT, ARRAY, bounds=True),
        NORMAL=blob.add(f32(unit_normals(rig.vertices, rig.faces)), G.VEC3, FLOAT, ARRAY),
        JOINTS_0=blob.add(joints, G.VEC4, UBYTE, ARRAY),
        WEIGHTS_0=blob.add(weights, G.VEC4, FLOAT, ARRAY),
    )
    if texture is not None:
        attrs.TEXCOORD_0 = blob.add(f32(texture.uv), G.VEC2, FLOAT, ARRAY)
    else:
        attrs.COLOR_0 = blob.add(f32(srgb_to_linear(rig.colors)), G.VEC3, FLOAT, ARRAY)
    indices = blob.add(np.asarray(rig.faces, np.uint32).reshape(-1), G.SCALAR, UINT, ELEMENT, bounds=True)

    names = expression_target_names(rig.num_expressions)
    dirs = [rig.E[:, k] for k in range(rig.num_expressions)]
    if correctives:
        names += pose_target_names()
        dirs += [rig.P[:, k] for k in range(rig.P.shape[1])]
    targets = [G.Attributes(POSITION=blob.add(f32(d), G.VEC3, FLOAT, ARRAY, bounds=True)) for d in dirs]

    gltf.materials.append(_material(gltf, blob, texture))
    prim = G.Primitive(attributes=attrs, indices=indices, material=0, mode=G.TRIANGLES,
                       targets=targets or None)
    gltf.meshes.append(G.Mesh(name="head", primitives=[prim], weights=[0.0] * len(targets) or None,
                              extras={"targetNames": names} if names else {}))

    gltf.nodes.append(G.Node(name="head", mesh=0, skin=0))
    offsets = rig.rest_offsets()
    for j, name in enumerate(JOINT_NAMES):
        children = [JOINT_NODES[c] for c in range(len(JOINT_NAMES)) if PARENTS[c] == j]
        gltf.nodes.append(G.Node(name=name, translation=[float(x) for x in offsets[j]],
                                 children=children or None))
    ibm = rig.inverse_bind_matrices().transpose(0, 2, 1)  # glTF matrices are column-major
    gltf.skins.append(G.Skin(name="flame", joints=JOINT_NODES, skeleton=JOINT_NODES[0],
                             inverseBindMatrices=blob.add(f32(ibm), G.MAT4, FLOAT)))
    gltf.scenes.append(G.Scene(name="avatar", nodes=[MESH_NODE, JOINT_NODES[0]]))
    gltf.scene = 0
    if animation is not None:
        _add_animation(gltf, blob, animation)
    if extras:
        gltf.extras = extras
    gltf.buffers[0].byteLength = len(blob.data)
    gltf.set_binary_blob(bytes(blob.data))
    return gltf, {"target_names": names, "max_dropped_weight": dropped}


def _material(gltf: G.GLTF2, blob: _Blob, texture: Texture | None) -> G.Material:
    # the colours are IMAvatar's rendered radiance (shading baked in): show them unlit
    gltf.extensionsUsed = ["KHR_materials_unlit"]
    pbr = G.PbrMetallicRoughness(baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=0.0, roughnessFactor=1.0)
    if texture is not None:
        while len(blob.data) % 4:
            blob.data.append(0)
        offset = len(blob.data)
        blob.data += texture.png
        gltf.bufferViews.append(G.BufferView(buffer=0, byteOffset=offset, byteLength=len(texture.png)))
        gltf.images.append(G.Image(bufferView=len(gltf.bufferViews) - 1, mimeType="image/png"))
        gltf.samplers.append(G.Sampler(magFilter=G.LINEAR, minFilter=G.LINEAR_MIPMAP_LINEAR,
                                       wrapS=G.CLAMP_TO_EDGE, wrapT=G.CLAMP_TO_EDGE))
        gltf.textures.append(G.Texture(source=0, sampler=0))
        pbr.baseColorTexture = G.TextureInfo(index=0)
    return G.Material(name="avatar", pbrMetallicRoughness=pbr, doubleSided=False,
                      extensions={"KHR_materials_unlit": {}})


def _add_animation(gltf: G.GLTF2, blob: _Blob, kf: Keyframes) -> None:
    times = blob.add(np.asarray(kf.times, np.float32), G.SCALAR, FLOAT, bounds=True)
    samplers, channels = [], []

    def channel(node: int, path: str, values: np.ndarray, kind: str) -> None:
        samplers.append(G.AnimationSampler(input=times, output=blob.add(values, kind, FLOAT),
                                           interpolation=G.ANIM_LINEAR))
        channels.append(G.AnimationChannel(sampler=len(samplers) - 1,
                                           target=G.AnimationChannelTarget(node=node, path=path)))

    if kf.weights.shape[1]:
        channel(MESH_NODE, G.WEIGHTS, np.asarray(kf.weights, np.float32).reshape(-1), G.SCALAR)
    for j, node in enumerate(JOINT_NODES):
        channel(node, G.ROTATION, np.asarray(kf.rotations[:, j], np.float32), G.VEC4)
        channel(node, G.TRANSLATION, np.asarray(kf.translations[:, j], np.float32), G.VEC3)
    gltf.animations.append(G.Animation(name=kf.name, samplers=samplers, channels=channels))


def to_glb_bytes(gltf: G.GLTF2) -> bytes:
    return b"".join(gltf.save_to_bytes())


def encode_png(image: np.ndarray) -> bytes:
    """image: [H, W, 3] uint8 -> PNG bytes"""
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()
