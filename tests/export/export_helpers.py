"""Fixtures of the export tests: a small FLAME-structured head, a checkpoint of it, and a
glTF reader written from the specification (so the tests do not trust the writer's library)."""
from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from chromium import CHROMIUM  # noqa: F401 (the tests' Chromium, re-exported)

from imavatar.morphable import N_EXPR, N_POSE_FEATURES, HeadSpec

WEB = Path(__file__).parent / "web"
RADIUS = 0.08  # metres


def _bump(v: np.ndarray, centre, width: float) -> np.ndarray:
    w = np.exp(-((v - np.asarray(centre) * RADIUS) ** 2).sum(1) / (2 * (width * RADIUS) ** 2))
    return np.where(w < 1e-3, 0.0, w)


def small_head_spec(seed: int = 0) -> HeadSpec:
    """An icosphere head (642 vertices): jaw skinned below the mouth, neck at the bottom, two
    eye patches; expression 0 opens the mouth corners; every pose feature has a smooth
    corrective; the joints are regressed from broad regions, so they move with expression.
    At most three joints influence a vertex (so four-influence skinning is exact)."""
    rng = np.random.default_rng(seed)
    ico = trimesh.creation.icosphere(subdivisions=3, radius=RADIUS)
    v, f = np.asarray(ico.vertices), np.asarray(ico.faces, np.int64)
    V = len(v)
    x, y, z = (v / RADIUS).T
    jaw = np.clip((-0.2 - y) / 0.3, 0, 1) * np.clip((z + 0.2) / 0.4, 0, 1)
    neck = np.clip((-0.7 - y) / 0.25, 0, 1) * (1 - jaw)
    eye_l, eye_r = (np.clip(1.4 - 5 * np.linalg.norm(v / RADIUS - [sx * 0.4, 0.35, 0.85], axis=1), 0, 1)
                    for sx in (1, -1))
    rest = np.clip(1 - jaw - neck - eye_l - eye_r, 0, None)
    W = np.stack([rest, neck, jaw, eye_l, eye_r], 1)
    W /= W.sum(1, keepdims=True)
    expr = np.zeros((V, N_EXPR, 3))
    mouth = _bump(v, [0, -0.4, 0.9], 0.3)
    expr[:, 0] = 0.012 * mouth[:, None] * np.stack([np.sign(x), np.ones(V), np.zeros(V)], 1)
    for k in range(1, N_EXPR):
        c = rng.normal(size=3)
        expr[:, k] = 0.004 * _bump(v, c / np.linalg.norm(c), 0.35)[:, None] * rng.normal(size=3)
    pose_dirs = 0.003 * rng.normal(size=(1, N_POSE_FEATURES, 3)) * _bump(v, [0, -0.5, 0.7], 0.5)[:, None, None]
    J = np.zeros((5, V))
    for j, region in enumerate([np.ones(V), neck + 0.2, jaw + mouth + 0.1, eye_l + 0.05, eye_r + 0.05]):
        J[j] = region / region.sum()
    colors = np.stack([0.75 + 0.2 * y, 0.55 + 0.2 * x, 0.45 + 0.2 * z], 1).clip(0, 1)
    lips = np.clip(2 * mouth - 0.6, 0, 1)[:, None]  # dark lips, so a screenshot shows the mouth move
    colors = (1 - lips) * colors + lips * np.array([0.45, 0.05, 0.1])
    f32 = lambda a: np.asarray(a, np.float32)  # noqa: E731
    return HeadSpec(v_template=f32(v), faces=f, expr_dirs=f32(expr), pose_dirs=f32(pose_dirs), weights=f32(W),
                    j_regressor=f32(J), lmk_faces=np.arange(68) * 13 % len(f),
                    lmk_bary=np.full((68, 3), 1 / 3, np.float32), colors=f32(colors), name="export-sphere")


@pytest.fixture(scope="session")
def head_spec() -> HeadSpec:
    return small_head_spec()


@pytest.fixture(scope="session")
def head_npz(tmp_path_factory, head_spec) -> Path:
    path = tmp_path_factory.mktemp("head") / "head.npz"
    head_spec.save_npz(path)
    return path


def make_checkpoint(path: Path, spec: HeadSpec, sparse: bool = True, seed: int = 0) -> Path:
    """A cpu-preset avatar of the spec with random (untrained) but non-trivial E, P, W.

    sparse: switch eye_r off (softmax logit -40) as training against FLAME's sparse weights
    would, so four skinning influences carry the whole weight."""
    from imavatar.methods import build_avatar
    from imavatar.render.config import TracerConfig
    from imavatar.train.checkpoint import save_checkpoint

    torch.manual_seed(seed)
    avatar = build_avatar(spec, "cpu")
    with torch.no_grad():
        for p in avatar.deformer.parameters():
            p.add_(0.05 * torch.randn_like(p))
        if sparse:
            avatar.deformer.field.skinning.bias[4] = -2.0
    state = {"head": spec.to_arrays(), "fields": avatar.config.to_dict(), "model": avatar.state_dict(),
             "tracer": TracerConfig().to_dict(), "step": 1}
    save_checkpoint(path, state)
    return path


def write_flame_params(path, expr: np.ndarray, pose: np.ndarray) -> None:
    """A flame_params.json of these frames (no images: what export --animation and mesh --frame read)."""
    frames = [{"file_path": f"./image/{i + 1}", "world_mat": np.c_[np.eye(3), [0, 0, -4]].tolist(),
               "expression": e.tolist(), "pose": p.tolist(), "bbox": [-0.5, -0.5, 0.5, 0.5],
               "flame_keypoints": np.zeros((68, 2)).tolist()} for i, (e, p) in enumerate(zip(expr, pose))]
    path.write_text(json.dumps({"frames": frames, "intrinsics": [-1.5, 1.5, 0.5, 0.5],
                                "shape_params": [0.0] * 100}))


@pytest.fixture(scope="session")
def checkpoint(tmp_path_factory, head_spec) -> Path:
    return make_checkpoint(tmp_path_factory.mktemp("run") / "ckpt.pt", head_spec)


# ------------------------------------------------------------------ reading a .glb by the spec
COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}
# glTF 2.0, "Animations" / KHR_mesh_quantization: normalized c -> max(c / (2^(b-1) - 1), -1), unsigned c / (2^b - 1)
NORMALIZED_DIVISOR = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}


class Glb:
    """The JSON chunk and accessors of a binary glTF, read from the container format."""

    def __init__(self, path: Path):
        data = Path(path).read_bytes()
        magic, version, length = struct.unpack_from("<4sII", data, 0)
        assert magic == b"glTF" and version == 2 and length == len(data)
        n, kind = struct.unpack_from("<I4s", data, 12)
        assert kind == b"JSON"
        self.json = json.loads(data[20:20 + n])
        m, kind = struct.unpack_from("<I4s", data, 20 + n)
        assert kind == b"BIN\x00"
        self.bin = data[28 + n:28 + n + m]

    def _view(self, index: int, offset: int, dtype, count: int, width: int = 1) -> np.ndarray:
        """count elements of `width` components from buffer view `index` (its byteStride honoured) [count, width]"""
        view = self.json["bufferViews"][index]
        itemsize = np.dtype(dtype).itemsize
        return np.ndarray((count, width), dtype, buffer=self.bin, offset=view.get("byteOffset", 0) + offset,
                          strides=(view.get("byteStride") or width * itemsize, itemsize))

    def accessor(self, index: int, raw: bool = False) -> np.ndarray:
        """The accessor's elements: zeros without a bufferView, sparse substitutions applied, and
        normalized integers as floats (unless raw)."""
        acc = self.json["accessors"][index]
        k, dtype = WIDTH[acc["type"]], COMPONENTS[acc["componentType"]]
        if "bufferView" in acc:
            arr = self._view(acc["bufferView"], acc.get("byteOffset", 0), dtype, acc["count"], k).copy()
        else:
            arr = np.zeros((acc["count"], k), dtype)
        if "sparse" in acc:
            sp = acc["sparse"]
            idx = self._view(sp["indices"]["bufferView"], sp["indices"].get("byteOffset", 0),
                             COMPONENTS[sp["indices"]["componentType"]], sp["count"])[:, 0]
            arr[idx.astype(np.int64)] = self._view(sp["values"]["bufferView"], sp["values"].get("byteOffset", 0),
                                                   dtype, sp["count"], k)
        if acc.get("normalized") and not raw:
            arr = np.maximum(arr / NORMALIZED_DIVISOR[acc["componentType"]], -1.0)
        return arr if k > 1 else arr[:, 0]

    def image(self, index: int) -> np.ndarray:
        """Image `index` decoded: [H, W, 3] float in [0, 1]."""
        import io

        from PIL import Image

        view = self.json["bufferViews"][self.json["images"][index]["bufferView"]]
        start = view.get("byteOffset", 0)
        data = self.bin[start:start + view["byteLength"]]
        return np.asarray(Image.open(io.BytesIO(data)).convert("RGB"), np.float64) / 255

    @property
    def primitive(self) -> dict:
        return self.json["meshes"][0]["primitives"][0]


def have_web() -> tuple[bool, str]:
    if shutil.which("node") is None:
        return False, "node is not installed (run scripts/setup_web.sh)"
    for pkg in ("three", "gltf-validator"):
        if not (WEB / "node_modules" / pkg / "package.json").is_file():
            return False, f"tests/export/web/node_modules/{pkg} is missing (run scripts/setup_web.sh)"
    return True, ""
