"""Writing an ExportRig as a binary glTF (.glb) with pygltflib.

Layout: node 0 is the skinned mesh, nodes 1..5 the joints global > neck > (jaw, eye_l,
eye_r); the skin lists the joints in FLAME order, so JOINTS_0 indices are FLAME joint
indices. Morph targets: expr_00.. then (optionally) pose_00..pose_35, named in the mesh's
extras.targetNames. Vertex colours are stored linear (glTF's convention), textures sRGB.

Morph targets move part of the head each: a target is stored sparse (only the vertices it
moves) where that is smaller than dense. Quantised (KHR_mesh_quantization), a target's
offsets are normalized SHORTs: offset = q / 32767 metres, a step of 31 micrometres; offsets
under half a step round to zero and are left out of the sparse lists.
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
SHORT_MAX = 32767  # a normalized SHORT q means q / 32767
QUANTIZATION = "KHR_mesh_quantization"


def expression_target_names(k: int) -> list[str]:
    return [f"expr_{i:02d}" for i in range(k)]


def pose_target_names() -> list[str]:
    return [f"pose_{i:02d}" for i in range(36)]


@dataclass
class EncodedImage:
    data: bytes
    mime: str  # image/png or image/jpeg


@dataclass
class Texture:
    color: EncodedImage  # sRGB
    uv: np.ndarray  # [V, 2] glTF UV (origin top-left of the image)
    normal: EncodedImage | None = None  # tangent-space normal map, linear (needs tangents)
    tangents: np.ndarray | None = None  # [V, 4] unit xyz along +u, w = +-1: bitangent = w * normal x tangent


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

    def view(self, data: bytes, target: int | None = None, stride: int | None = None) -> int:
        """A 4-byte aligned buffer view of `data` -> its index."""
        while len(self.data) % 4:
            self.data.append(0)
        self.gltf.bufferViews.append(G.BufferView(buffer=0, byteOffset=len(self.data), byteLength=len(data),
                                                  target=target, byteStride=stride))
        self.data += data
        return len(self.gltf.bufferViews) - 1

    def add(self, array: np.ndarray, kind: str, component: int, target: int | None = None,
            bounds: bool = False) -> int:
        array = np.ascontiguousarray(array)
        count = array.shape[0]
        acc = G.Accessor(bufferView=self.view(array.tobytes(), target), componentType=component, count=count,
                         type=kind)
        if bounds:
            acc.min, acc.max = _bounds(array.reshape(count, -1))
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1

    def add_target(self, offsets: np.ndarray, quantize: bool) -> int:
        """A morph target's POSITION offsets [V, 3] (metres) -> accessor index: dense or sparse,
        whichever is smaller; float32, or normalized SHORT (KHR_mesh_quantization)."""
        V = len(offsets)
        if quantize:
            values = np.clip(np.round(np.asarray(offsets, np.float64) * SHORT_MAX), -SHORT_MAX, SHORT_MAX).astype(np.int16)
            component, dense_bytes = G.SHORT, 8 * V  # each element padded to 4-byte alignment (stride 8)
        else:
            values, component, dense_bytes = np.asarray(offsets, np.float32), FLOAT, 12 * V
        moved = np.flatnonzero(values.any(1))
        index_type, index_size = (G.UNSIGNED_SHORT, 2) if V <= 65536 else (UINT, 4)
        acc = G.Accessor(componentType=component, normalized=True if quantize else None, count=V, type=G.VEC3,
                         byteOffset=None)
        acc.min, acc.max = _bounds(values)
        if len(moved) and len(moved) * (index_size + values.itemsize * 3) < dense_bytes:
            indices = moved.astype(np.uint16 if index_size == 2 else np.uint32)
            acc.sparse = G.Sparse(count=len(moved),
                                  indices=G.AccessorSparseIndices(bufferView=self.view(indices.tobytes()),
                                                                  componentType=index_type),
                                  values=G.AccessorSparseValues(bufferView=self.view(values[moved].tobytes())))
        elif len(moved):
            padded = np.zeros((V, 4), np.int16) if quantize else values
            if quantize:
                padded[:, :3] = values
            acc.bufferView = self.view(padded.tobytes(), G.ARRAY_BUFFER, stride=8 if quantize else None)
            acc.byteOffset = 0
        # no moved vertex: no bufferView and no sparse values, the accessor is all zeros
        self.gltf.accessors.append(acc)
        return len(self.gltf.accessors) - 1


def _bounds(flat: np.ndarray) -> tuple[list, list]:
    """Per-component min and max [C] of values [N, C], as the accessor stores them."""
    cast = int if np.issubdtype(flat.dtype, np.integer) else float
    return [cast(x) for x in flat.min(0)], [cast(x) for x in flat.max(0)]


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    c = np.clip(c, 0, 1)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def unit_normals(v: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Vertex normals [V, 3], +y where a vertex has none (glTF wants unit normals)."""
    n = vertex_normals(v, faces)
    return np.where(n.any(1, keepdims=True), n, np.array([0.0, 1.0, 0.0]))


def build_gltf(rig: ExportRig, correctives: bool, texture: Texture | None = None,
               animation: Keyframes | None = None, extras: dict | None = None, lit: bool = False,
               quantize: bool = False, normals: np.ndarray | None = None) -> tuple[G.GLTF2, dict]:
    """-> the glTF document (binary blob attached) and facts for the sidecar.

    lit: a PBR material (the colours are an albedo the scene lights) instead of KHR_materials_unlit;
    quantize: normalized SHORT morph targets; normals: [V, 3] unit vertex normals (default: the rig's faces')."""
    gltf = G.GLTF2(asset=G.Asset(generator="imavatar export", version="2.0"))
    gltf.buffers.append(G.Buffer())
    blob = _Blob(gltf)
    ARRAY, ELEMENT = G.ARRAY_BUFFER, G.ELEMENT_ARRAY_BUFFER

    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    joints, weights, dropped = top_influences(rig.W)
    attrs = G.Attributes(
        POSITION=blob.add(f32(rig.vertices), G.VEC3, FLOAT, ARRAY, bounds=True),
        NORMAL=blob.add(f32(unit_normals(rig.vertices, rig.faces) if normals is None else normals), G.VEC3, FLOAT,
                        ARRAY),
        JOINTS_0=blob.add(joints, G.VEC4, UBYTE, ARRAY),
        WEIGHTS_0=blob.add(weights, G.VEC4, FLOAT, ARRAY),
    )
    if texture is not None:
        attrs.TEXCOORD_0 = blob.add(f32(texture.uv), G.VEC2, FLOAT, ARRAY)
        if texture.tangents is not None:
            attrs.TANGENT = blob.add(f32(texture.tangents), G.VEC4, FLOAT, ARRAY)
    else:
        attrs.COLOR_0 = blob.add(f32(srgb_to_linear(rig.colors)), G.VEC3, FLOAT, ARRAY)
    indices = blob.add(np.asarray(rig.faces, np.uint32).reshape(-1), G.SCALAR, UINT, ELEMENT, bounds=True)

    names = expression_target_names(rig.num_expressions)
    dirs = [rig.E[:, k] for k in range(rig.num_expressions)]
    if correctives:
        names += pose_target_names()
        dirs += [rig.P[:, k] for k in range(rig.P.shape[1])]
    targets = [G.Attributes(POSITION=blob.add_target(d, quantize)) for d in dirs]
    if quantize and targets:
        gltf.extensionsUsed.append(QUANTIZATION)
        gltf.extensionsRequired.append(QUANTIZATION)

    gltf.materials.append(_material(gltf, blob, texture, lit))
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


def _material(gltf: G.GLTF2, blob: _Blob, texture: Texture | None, lit: bool) -> G.Material:
    """Unlit: the colours are IMAvatar's rendered radiance (shading baked in). Lit: an albedo for the
    scene's lights, rough and not metallic (Lambert-like), with the normal map where there is one."""
    pbr = G.PbrMetallicRoughness(baseColorFactor=[1.0, 1.0, 1.0, 1.0], metallicFactor=0.0, roughnessFactor=1.0)
    material = G.Material(name="avatar", pbrMetallicRoughness=pbr, doubleSided=False)
    if not lit:
        gltf.extensionsUsed.append("KHR_materials_unlit")
        material.extensions = {"KHR_materials_unlit": {}}
    if texture is not None:
        gltf.samplers.append(G.Sampler(magFilter=G.LINEAR, minFilter=G.LINEAR_MIPMAP_LINEAR,
                                       wrapS=G.CLAMP_TO_EDGE, wrapT=G.CLAMP_TO_EDGE))
        pbr.baseColorTexture = G.TextureInfo(index=_image(gltf, blob, texture.color))
        if lit and texture.normal is not None:
            material.normalTexture = G.NormalMaterialTexture(index=_image(gltf, blob, texture.normal))
    return material


def _image(gltf: G.GLTF2, blob: _Blob, image: EncodedImage) -> int:
    """Embeds an image as a texture (sampler 0) -> the texture's index."""
    gltf.images.append(G.Image(bufferView=blob.view(image.data), mimeType=image.mime))
    gltf.textures.append(G.Texture(source=len(gltf.images) - 1, sampler=0))
    return len(gltf.textures) - 1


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


def encode_image(image: np.ndarray, fmt: str = "png", quality: int = 90) -> EncodedImage:
    """image: [H, W, 3] uint8 -> PNG (lossless) or JPEG (quality 1..95) bytes"""
    from PIL import Image

    buf = io.BytesIO()
    if fmt == "jpeg":
        Image.fromarray(image).save(buf, format="JPEG", quality=quality, subsampling=0)
    else:
        Image.fromarray(image).save(buf, format="PNG", optimize=False)
    return EncodedImage(buf.getvalue(), f"image/{fmt}")
