"""Posing the exported glTF with standard glTF skinning (written here from the specification)
reproduces the library: the FLAME head itself for head exports, `imavatar mesh` for checkpoints.

Compared: every vertex position, in imavatar units (glTF metres x 4); tolerance 1e-4 of the
reference mesh's largest bounding-box side.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh
from export_helpers import Glb, make_checkpoint, write_flame_params
from scipy.spatial.transform import Rotation

from imavatar.cli import main
from imavatar.morphable.head import MorphableHead

TOL = 1e-4
UNIT = 4.0  # imavatar units per glTF metre
# vertex for vertex comparisons: no UV seams splitting vertices, float morph targets
EXACT = ("--texture", "vertex", "--no-quantize")


def gltf_posed(glb: Glb, side: dict, expression: np.ndarray, pose: np.ndarray, compensate: bool = True,
               keyframe: int | None = None) -> np.ndarray:
    """glTF 2.0 skinning: x = sum_k w_k (G_joint . IBM_joint) (POSITION + sum_t m_t TARGET_t).

    Morph weights: expr_KK = expression[KK]; pose_KK from the sidecar's mapping.
    Joint nodes: rotation = axis-angle pose, translation = default + the sidecar's expression
    compensation (or the animation's keys when `keyframe` is given). -> [V, 3] glTF units
    """
    prim = glb.primitive
    names = glb.json["meshes"][0]["extras"]["targetNames"]
    nodes, skin = glb.json["nodes"], glb.json["skins"][0]
    mapping = {m["target"]: m for m in (side["pose_correctives"] or {"mapping": []})["mapping"]}
    rot = [Rotation.from_rotvec(pose[3 * j:3 * j + 3]).as_matrix() for j in range(5)]
    weights = []
    for name in names:
        if name.startswith("expr_"):
            weights.append(expression[int(name[5:])])
        else:
            m = mapping[name]
            R = rot[side["joints"].index(m["joint"])]
            weights.append(R[m["row"], m["col"]] - float(m["row"] == m["col"]))
    D = np.asarray(side["joint_translation"]["D"])  # [5, K, 3]
    anim = {}
    if keyframe is not None:
        a = glb.json["animations"][0]
        for ch in a["channels"]:
            out = glb.accessor(a["samplers"][ch["sampler"]]["output"])
            anim[(ch["target"]["node"], ch["target"]["path"])] = out
        weights = list(anim[(0, "weights")].reshape(-1, len(names))[keyframe])

    v = glb.accessor(prim["attributes"]["POSITION"]).astype(np.float64).copy()
    for w, target in zip(weights, prim.get("targets", [])):
        v += w * glb.accessor(target["POSITION"])

    local = {}
    for j, n in enumerate(skin["joints"]):
        M = np.eye(4)
        if keyframe is None:
            M[:3, :3] = rot[j]
            t = np.asarray(nodes[n]["translation"], np.float64)
            if compensate:
                t = t + (np.eye(3) - rot[j]) @ (D[j].T @ expression[:D.shape[1]])
        else:
            M[:3, :3] = Rotation.from_quat(anim[(n, "rotation")][keyframe]).as_matrix()
            t = anim[(n, "translation")][keyframe]
        M[:3, 3] = t
        local[n] = M
    parent = {c: i for i, node in enumerate(nodes) for c in node.get("children", [])}

    def world(n: int) -> np.ndarray:
        return world(parent[n]) @ local[n] if n in parent else local[n]

    ibm = glb.accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)  # column-major
    joint_mats = np.stack([world(n) @ ibm[j] for j, n in enumerate(skin["joints"])])
    J = glb.accessor(prim["attributes"]["JOINTS_0"]).astype(np.int64)
    Wt = glb.accessor(prim["attributes"]["WEIGHTS_0"]).astype(np.float64)
    T = np.einsum("vk,vkrc->vrc", Wt, joint_mats[J])
    return np.einsum("vrc,vc->vr", T[:, :3, :3], v) + T[:, :3, 3]


def export(src, out, *extra) -> tuple[Glb, dict]:
    assert main(["export", str(src), "--out", str(out), *extra]) == 0
    return Glb(out), json.loads(out.with_suffix(".rig.json").read_text())


def relative_error(a: np.ndarray, ref: np.ndarray) -> float:
    return float(np.abs(a - ref).max() / np.ptp(ref, axis=0).max())


def params(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    expr = rng.normal(size=50) * 1.5
    pose = rng.normal(size=15) * 0.15
    pose[6] = abs(pose[6]) + 0.25  # jaw open
    return expr, pose


def head_reference(spec, expr, pose) -> np.ndarray:
    head = MorphableHead(spec).double()
    return head(torch.tensor(expr)[None], torch.tensor(pose)[None]).vertices[0].numpy()


def test_head_export_matches_flame(tmp_path, head_spec, head_npz):
    glb, side = export(head_npz, tmp_path / "head.glb", "--expressions", "50", *EXACT)
    assert len(glb.primitive["targets"]) == 86 and side["bind_pose"] == "rest"
    for seed in range(3):
        expr, pose = params(seed)
        ref = head_reference(head_spec, expr, pose)
        err = relative_error(gltf_posed(glb, side, expr, pose) * UNIT, ref)
        rotations_only = relative_error(gltf_posed(glb, side, expr, pose, compensate=False) * UNIT, ref)
        print(f"seed {seed}: relative error {err:.2e}; without the joint translations {rotations_only:.2e}")
        assert err < TOL
        # the test head's joints move with expression: leaving them out is visibly wrong
        assert rotations_only > 10 * TOL
    zero = np.zeros(50), np.zeros(15)
    assert relative_error(gltf_posed(glb, side, *zero) * UNIT, head_reference(head_spec, *zero)) < 1e-6


def test_checkpoint_export_matches_mesh_command(tmp_path, checkpoint):
    glb, side = export(checkpoint, tmp_path / "ckpt.glb", "--mesh-res", "32", "--device", "cpu", *EXACT)
    assert side["bind_pose"] == "canonical" and side["skin"]["max_dropped_weight"] < 1e-12
    for seed in (0, 1):
        expr, pose = params(seed)
        ply = tmp_path / f"mesh{seed}.ply"
        args = ["mesh", str(checkpoint), "--out", str(ply), "--mesh-res", "32", "--device", "cpu"]
        args += [f"--set=expr{k}={float(expr[k])!r}" for k in range(50)]
        args += [f"--set={'head' if n == 'global' else n}_{axis}={float(pose[3 * j + a])!r}"
                 for j, n in enumerate(side["joints"]) for a, axis in enumerate(("pitch", "yaw", "roll"))]
        assert main(args) == 0
        ref = np.asarray(trimesh.load(ply, process=False).vertices, np.float64)
        mine = gltf_posed(glb, side, expr.astype(np.float32), pose.astype(np.float32)) * UNIT
        assert mine.shape == ref.shape
        err = relative_error(mine, ref)
        print(f"checkpoint seed {seed}: relative error {err:.2e} over {len(ref)} vertices")
        assert err < TOL


def test_four_influences_cost_at_most_the_dropped_weight(tmp_path, head_spec):
    """Without the sparse skinning the fifth weight is dropped: the error stays within
    max dropped weight x the spread of the bones' displacements (w5 |y5 - sum W' y|)."""
    from imavatar.extract.avatar_mesh import bake_mesh, canonical_mesh, posed_vertices
    from imavatar.train.model_io import load_trained_avatar

    ckpt = make_checkpoint(tmp_path / "dense.pt", head_spec, sparse=False, seed=1)
    glb, side = export(ckpt, tmp_path / "dense.glb", "--mesh-res", "24", "--device", "cpu", *EXACT)
    avatar = load_trained_avatar(ckpt).avatar
    baked = bake_mesh(avatar, canonical_mesh(avatar, 24, progress=False))
    W = baked.fields["W"].double().numpy()
    fifth = np.sort(W, 1)[:, 0]
    assert side["skin"]["max_dropped_weight"] == pytest.approx(fifth.max(), rel=1e-5)
    expr, pose = params(3)
    cond = avatar.condition(torch.tensor(expr, dtype=torch.float32)[None], torch.tensor(pose, dtype=torch.float32)[None])
    ref = posed_vertices(avatar, baked, cond).double().numpy()
    # each bone alone moving the morphed canonical point: the spread bounds what a lost weight shifts
    offset = torch.einsum("k,vkd->vd", torch.cat([cond.expression[0], cond.pose_feature[0]]).double(),
                          baked.deform["bases"].double())
    x = baked.vertices.double() + offset
    T = cond.transforms[0].double()
    y = torch.einsum("jrc,vc->vjr", T[:, :3, :3], x) + T[:, :3, 3]
    spread = (y.amax(1) - y.amin(1)).norm(dim=-1).numpy()
    err = np.linalg.norm(gltf_posed(glb, side, expr, pose) * UNIT - ref, axis=1)
    print(f"dense weights: max dropped {fifth.max():.3f}, max error {err.max():.2e}")
    assert (err <= fifth * spread * 1.01 + 1e-5).all()


def test_expression_subset_and_no_correctives(tmp_path, head_spec, head_npz):
    glb, side = export(head_npz, tmp_path / "e10.glb", "--expressions", "10", "--pose-correctives", "none", *EXACT)
    names = glb.json["meshes"][0]["extras"]["targetNames"]
    assert names == [f"expr_{k:02d}" for k in range(10)] and side["pose_correctives"] is None
    expr = np.zeros(50)
    expr[:10] = params(4)[0][:10]
    pose = np.zeros(15)
    pose[:3] = [0.1, -0.2, 0.05]  # only the global joint turns: no pose feature, no corrective
    assert relative_error(gltf_posed(glb, side, expr, pose) * UNIT, head_reference(head_spec, expr, pose)) < TOL


def test_animation_keys_reproduce_the_sequence(tmp_path, head_spec, head_npz):
    seq = [params(10 + t) for t in range(3)]
    expr, pose = np.stack([s[0] for s in seq]), np.stack([s[1] for s in seq])
    write_flame_params(tmp_path / "flame_params.json", expr, pose)
    glb, side = export(head_npz, tmp_path / "anim.glb", "--animation", str(tmp_path / "flame_params.json"), *EXACT)
    anim = glb.json["animations"][0]
    times = glb.accessor(anim["samplers"][0]["input"])
    np.testing.assert_allclose(times, np.arange(3) / 25.0, atol=1e-6)
    assert len(anim["channels"]) == 1 + 2 * 5 and side["animation"]["fps"] == 25.0
    for t in range(3):
        e, p = expr[t].astype(np.float32).astype(np.float64), pose[t].astype(np.float32).astype(np.float64)
        posed = gltf_posed(glb, side, e, p, keyframe=t) * UNIT
        assert relative_error(posed, head_reference(head_spec, e, p)) < TOL


def test_uv_texture_matches_vertex_colours(tmp_path, head_spec, head_npz):
    glb, _ = export(head_npz, tmp_path / "uv.glb", "--texture-size", "128", "--image-format", "png", "--no-quantize")
    prim = glb.primitive
    assert "COLOR_0" not in prim["attributes"]
    image = glb.image(0)
    uv = glb.accessor(prim["attributes"]["TEXCOORD_0"])
    # every exported vertex copies an original one: find it by position, compare its colour
    pos = glb.accessor(prim["attributes"]["POSITION"]) * UNIT
    v_orig = MorphableHead(head_spec).v_template.numpy()
    idx = np.linalg.norm(pos[:, None] - v_orig[None], axis=-1).argmin(1)
    S = image.shape[0]
    px = image[np.clip((uv[:, 1] * S).astype(int), 0, S - 1), np.clip((uv[:, 0] * S).astype(int), 0, S - 1)]
    err = np.abs(px - head_spec.colors[idx]).max(1)
    assert np.median(err) < 0.03 and np.mean(err < 0.1) > 0.95


@pytest.mark.parametrize("flag", ["--faces", "--decimate"])  # --decimate: the older name, warned
def test_decimation_reaches_about_the_face_count(tmp_path, head_npz, capsys, flag):
    glb, _ = export(head_npz, tmp_path / "dec.glb", flag, "400", *EXACT)
    faces = glb.accessor(glb.primitive["indices"]).size // 3
    assert 300 <= faces <= 500
    assert ("--decimate is deprecated here, use --faces" in capsys.readouterr().err) == (flag == "--decimate")


@pytest.mark.parametrize("extra, message", [
    (["--expressions", "60"], "--expressions 60"),
    (["--faces", "2"], "--faces 2"),
    (["--texture-size", "4"], "--texture-size 4"),
    (["--html", "--three", "/nonexistent/three"], "--three /nonexistent/three: three.js not found"),
])
def test_bad_options_are_clear_errors(tmp_path, head_npz, capsys, extra, message):
    assert main(["export", str(head_npz), "--out", str(tmp_path / "x.glb"), *extra]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err
    assert not list(tmp_path.iterdir())  # nothing written


def test_bad_sources_are_clear_errors(tmp_path, head_npz, capsys):
    assert main(["export", str(tmp_path / "missing.pt"), "--out", str(tmp_path / "x.glb")]) == 2
    assert "missing.pt: checkpoint not found" in capsys.readouterr().err
    assert main(["export", str(head_npz), "--out", str(tmp_path / "x.obj")]) == 2
    assert "expected a .glb file" in capsys.readouterr().err
