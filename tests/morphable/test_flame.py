"""FLAME reader: synthetic files shaped like generic_model.pkl (chumpy arrays, sparse regressor)."""
import os
import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse
import torch

from imavatar.errors import ImavatarError
from imavatar.morphable import MorphableHead
from imavatar.morphable.flame import load_flame, restricted_load
from imavatar.morphable.subject import resolve_subject

V, F = 60, 100


def _raw_flame(rng):
    w = rng.random((V, 5))
    w /= w.sum(1, keepdims=True)
    jr = rng.random((5, V)) * (rng.random((5, V)) < 0.2)
    jr[:, 0] += 1e-3
    jr /= jr.sum(1, keepdims=True)
    return dict(
        v_template=rng.normal(size=(V, 3)) * 0.1, f=rng.integers(0, V, (F, 3)).astype(np.uint32),
        shapedirs=rng.normal(size=(V, 3, 400)) * 1e-3, posedirs=rng.normal(size=(V, 3, 36)) * 1e-3,
        J_regressor=scipy.sparse.csc_matrix(jr), weights=w,
        kintree_table=np.array([[4294967295, 0, 1, 1, 1], [0, 1, 2, 3, 4]]), bs_style="lbs")


class _FakeCh:
    """Pickles like chumpy.ch.Ch: an object whose state dict holds the array in 'x'."""

    def __init__(self, x):
        self.x = x


def _dump_chumpy_like(raw, path):
    mod = types.ModuleType("chumpy.ch")
    _FakeCh.__module__, _FakeCh.__qualname__ = "chumpy.ch", "Ch"
    mod.Ch = _FakeCh
    sys.modules["chumpy"], sys.modules["chumpy.ch"] = types.ModuleType("chumpy"), mod
    try:
        data = dict(raw, shapedirs=_FakeCh(raw["shapedirs"]), posedirs=_FakeCh(raw["posedirs"]))
        path.write_bytes(pickle.dumps(data, protocol=2))
    finally:
        del sys.modules["chumpy"], sys.modules["chumpy.ch"]


def _embedding(path, rng):
    np.save(path / "landmark_embedding.npy", {"full_lmk_faces_idx": rng.integers(0, F, (1, 68)),
                                              "full_lmk_bary_coords": np.full((1, 68, 3), 1 / 3)},
            allow_pickle=True)


def test_chumpy_shaped_pickle_loads_without_chumpy(tmp_path):
    rng = np.random.default_rng(0)
    raw = _raw_flame(rng)
    _dump_chumpy_like(raw, tmp_path / "generic_model.pkl")
    _embedding(tmp_path, rng)
    assert "chumpy" not in sys.modules
    spec = load_flame(tmp_path / "generic_model.pkl")
    assert "chumpy" not in sys.modules
    np.testing.assert_allclose(spec.v_template, raw["v_template"], rtol=1e-6)
    np.testing.assert_allclose(spec.expr_dirs, raw["shapedirs"][:, :, 300:350].transpose(0, 2, 1), rtol=1e-5)
    np.testing.assert_allclose(spec.pose_dirs, raw["posedirs"].transpose(0, 2, 1), rtol=1e-5)
    np.testing.assert_allclose(spec.j_regressor, raw["J_regressor"].toarray(), rtol=1e-6)
    head = MorphableHead(spec)
    out = head(*head.zeros(1))
    assert torch.isfinite(out.vertices).all()


def test_shape_params_are_baked_into_the_template(tmp_path):
    rng = np.random.default_rng(1)
    raw = _raw_flame(rng)
    _dump_chumpy_like(raw, tmp_path / "generic_model.pkl")
    _embedding(tmp_path, rng)
    betas = rng.normal(size=100)
    spec = load_flame(tmp_path / "generic_model.pkl", shape_params=betas)
    np.testing.assert_allclose(spec.v_template, raw["v_template"] + raw["shapedirs"][:, :, :100] @ betas, rtol=1e-5)


def test_npz_round_trip_matches_pickle(tmp_path):
    rng = np.random.default_rng(2)
    raw = _raw_flame(rng)
    _dump_chumpy_like(raw, tmp_path / "generic_model.pkl")
    _embedding(tmp_path, rng)
    from_pkl = load_flame(tmp_path / "generic_model.pkl")
    np.savez(tmp_path / "flame.npz", **dict(raw, J_regressor=raw["J_regressor"].toarray(), bs_style=np.array("lbs")))
    from_npz = load_flame(tmp_path / "flame.npz")
    for key in ("v_template", "expr_dirs", "pose_dirs", "weights", "j_regressor", "lmk_faces"):
        np.testing.assert_allclose(getattr(from_npz, key), getattr(from_pkl, key))
    # and our own HeadSpec npz round-trips through resolve_subject
    from_pkl.save_npz(tmp_path / "spec.npz")
    again = resolve_subject(str(tmp_path / "spec.npz"))
    np.testing.assert_array_equal(again.faces, from_pkl.faces)


class _Evil:
    def __reduce__(self):
        return (os.system, ("touch /tmp/imavatar_pwned",))


def test_restricted_unpickler_refuses_code_execution(tmp_path):
    if os.path.exists("/tmp/imavatar_pwned"):
        os.remove("/tmp/imavatar_pwned")
    for payload in (pickle.dumps(_Evil()), pickle.dumps({"v_template": _Evil()}), pickle.dumps(_Evil, protocol=2)):
        with pytest.raises(ImavatarError, match="not a loadable FLAME pickle"):
            restricted_load(payload, "evil.pkl")
    assert not os.path.exists("/tmp/imavatar_pwned")


def test_bad_files_give_clear_errors(tmp_path):
    rng = np.random.default_rng(3)
    with pytest.raises(ImavatarError, match="not found"):
        load_flame(tmp_path / "missing.pkl")
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle at all")
    with pytest.raises(ImavatarError, match="junk.pkl"):
        load_flame(tmp_path / "junk.pkl")
    raw = _raw_flame(rng)
    del raw["posedirs"]
    (tmp_path / "nokey.pkl").write_bytes(pickle.dumps(raw))
    with pytest.raises(ImavatarError, match="posedirs"):
        load_flame(tmp_path / "nokey.pkl")
    raw = _raw_flame(rng)
    raw["weights"] = raw["weights"][:, :4]
    (tmp_path / "shape.pkl").write_bytes(pickle.dumps(raw))
    _embedding(tmp_path, rng)
    with pytest.raises(ImavatarError, match="weights"):
        load_flame(tmp_path / "shape.pkl")
    with pytest.raises(ImavatarError, match="missing.npy: landmark embedding file not found"):
        load_flame(tmp_path / "shape.pkl", landmark_path=tmp_path / "missing.npy")
    with pytest.raises(ImavatarError, match="builtin:K"):
        resolve_subject("builtin:x")
    with pytest.raises(ImavatarError, match="expected builtin"):
        resolve_subject("head.obj")


# ---------------------------------------------------------------- files as FLAME and DECA ship them
from flame_pickles import deca_embedding_npy, dump_real_format, pickle_globals  # noqa: E402

from imavatar.morphable.flame import load_landmark_embedding  # noqa: E402


def _rodrigues(r: np.ndarray) -> np.ndarray:
    angle = np.linalg.norm(r)
    if angle < 1e-12:
        return np.eye(3)
    k = r / angle
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(angle) * Kx + (1 - np.cos(angle)) * Kx @ Kx


def _numpy_flame(raw: dict, expression: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """FLAME's LBS written out from the raw arrays, independent of the library: posed vertices [V, 3]."""
    jr = raw["J_regressor"].toarray()
    v = raw["v_template"] + raw["shapedirs"][:, :, 300:350] @ expression
    joints = jr @ v
    R = [_rodrigues(pose[3 * j:3 * j + 3]) for j in range(5)]
    feat = np.concatenate([(R[j] - np.eye(3)).ravel() for j in range(1, 5)])
    v = v + raw["posedirs"] @ feat
    parents = [-1, 0, 1, 1, 1]
    G = []
    for j in range(5):
        local = np.eye(4)
        local[:3, :3] = R[j]
        local[:3, 3] = joints[j] - (joints[parents[j]] if parents[j] >= 0 else 0)
        G.append(local if parents[j] < 0 else G[parents[j]] @ local)
    A = np.stack(G)
    A[:, :3, 3] -= np.einsum("jab,jb->ja", A[:, :3, :3], joints)
    T = np.einsum("vj,jab->vab", raw["weights"], A)
    return np.einsum("vab,vb->va", T[:, :3, :3], v) + T[:, :3, 3]


@pytest.mark.parametrize("protocol", [2, 0])
def test_real_format_pickle_loads_and_poses_like_numpy_flame(tmp_path, protocol):
    rng = np.random.default_rng(5)
    raw = _raw_flame(rng)
    data = dump_real_format(raw, protocol)
    # what a FLAME 2020 file references: chumpy's state brings the set, Python 2 the old names
    names = pickle_globals(data)
    assert {"__builtin__.set", "chumpy.ch.Ch", "numpy.core.multiarray._reconstruct",
            "scipy.sparse.csc.csc_matrix"} <= set(names)
    (tmp_path / "generic_model.pkl").write_bytes(data)
    faces, bary = rng.integers(0, F, 68), rng.dirichlet(np.ones(3), 68)
    (tmp_path / "landmark_embedding.npy").write_bytes(deca_embedding_npy(faces, bary))
    spec = load_flame(tmp_path / "generic_model.pkl")
    np.testing.assert_array_equal(spec.lmk_faces, faces)
    np.testing.assert_allclose(spec.lmk_bary, bary, rtol=1e-6)
    head = MorphableHead(spec, scale=1.0)
    expression, pose = rng.normal(size=50), rng.normal(size=15) * 0.3
    with torch.no_grad():
        ours = head(torch.tensor(expression[None], dtype=torch.float32),
                    torch.tensor(pose[None], dtype=torch.float32)).vertices[0].numpy()
    np.testing.assert_allclose(ours, _numpy_flame(raw, expression, pose), atol=1e-4)


@pytest.mark.parametrize("old_names", [True, False])
def test_deca_landmark_embedding_loads(tmp_path, old_names):
    rng = np.random.default_rng(6)
    faces, bary = rng.integers(0, 9000, 68), rng.dirichlet(np.ones(3), 68).astype(np.float32)
    path = tmp_path / "landmark_embedding.npy"
    path.write_bytes(deca_embedding_npy(faces, bary, old_names))
    emb = load_landmark_embedding(path)
    np.testing.assert_array_equal(emb["lmk_faces"], faces)
    np.testing.assert_allclose(emb["lmk_bary"], bary)


def test_posing_needs_no_landmarks_but_their_users_name_the_file(tmp_path, capsys):
    from imavatar.cli import main

    rng = np.random.default_rng(7)
    (tmp_path / "generic_model.pkl").write_bytes(dump_real_format(_raw_flame(rng)))
    spec = load_flame(tmp_path / "generic_model.pkl")
    assert not spec.has_landmarks
    head = MorphableHead(spec)
    out = head(*head.zeros(1))
    assert out.landmarks is None and torch.isfinite(out.vertices).all()
    with pytest.raises(ImavatarError, match="landmark_embedding.npy"):
        head.landmarks(out.vertices, "keypoint error")
    again = type(spec).from_arrays(spec.to_arrays())  # checkpoints keep the note
    assert not again.has_landmarks and "landmark_embedding.npy" in again.landmark_note
    assert main(["head", "--flame", str(tmp_path / "generic_model.pkl"), "--out", str(tmp_path / "h.ply")]) == 0
    said = capsys.readouterr().out
    assert "wrote" in said and "landmark_embedding.npy" in said and "keypoint" in said
    from imavatar.preprocess.tracking import LandmarkModel  # what preprocess fits with

    with pytest.raises(ImavatarError, match="preprocess.*landmark_embedding.npy"):
        LandmarkModel(head)


def _static_embedding(path):
    path.write_bytes(pickle.dumps({"lmk_face_idx": np.arange(51), "lmk_b_coords": np.full((51, 3), 1 / 3)}, protocol=2))


def test_foreign_landmark_files_get_one_line(tmp_path):
    _static_embedding(tmp_path / "flame_static_embedding.pkl")
    with pytest.raises(ImavatarError, match="51 landmarks"):
        load_landmark_embedding(tmp_path / "flame_static_embedding.pkl")
    np.save(tmp_path / "plain.npy", np.zeros(3))
    with pytest.raises(ImavatarError, match="plain.npy: expected a dict"):
        load_landmark_embedding(tmp_path / "plain.npy")
    (tmp_path / "junk.npy").write_bytes(b"\x93NUMPY\x01\x00\x10\x00{'descr': '|O'}   \nnot a pickle")
    with pytest.raises(ImavatarError, match="junk.npy"):
        load_landmark_embedding(tmp_path / "junk.npy")
    (tmp_path / "text.npy").write_bytes(b"hello")
    with pytest.raises(ImavatarError, match="text.npy: not an .npy file"):
        load_landmark_embedding(tmp_path / "text.npy")


def _hostile_payloads(canary: str) -> dict:
    """Pickles that would create `canary` if anything they name were called."""
    cmd = f"touch {canary}"

    class Reduce:
        def __init__(self, fn, args):
            self.fn, self.args = fn, args

        def __reduce__(self):
            return self.fn, self.args

    import builtins
    return {
        "os.system": pickle.dumps(Reduce(os.system, (cmd,)), protocol=2),
        "eval": f"c__builtin__\neval\n(S'open(\"{canary}\", \"w\")'\ntR.".encode(),
        "getattr chain": (f"cbuiltins\ngetattr\n(cbuiltins\ngetattr\n(cos\npath\nS'os'\ntRS'system'\ntR(S'{cmd}'\ntR."
                          ).encode(),
        "builtins.getattr": pickle.dumps(Reduce(builtins.getattr, (Reduce(builtins.__import__, ("os",)), "system")),
                                         protocol=4),
        "inside a chumpy state": pickle.dumps({"shapedirs": Reduce(os.system, (cmd,))}, protocol=2),
        # allowed names abused: arguments that are not what real files pass
        "_reconstruct of a non-array": b"cnumpy.core.multiarray\n_reconstruct\n(cnumpy\ndtype\n(I1\ntS'b'\ntR.",
        "copy_reg of a non-stand-in": b"ccopy_reg\n_reconstructor\n(cnumpy\ndtype\nc__builtin__\nobject\nNtR.",
        "dtype of an object": b"cnumpy\ndtype\n(c__builtin__\nset\n)RtR.",
        "set of an array": b"c__builtin__\nset\n(cnumpy.core.multiarray\n_reconstruct\n(cnumpy\nndarray\n(I0\ntS'b'\ntRtR.",
        "codec trick": f"c_codecs\nencode\n(S'{cmd}'\nS'rot13'\ntR.".encode(),
        "persistent id": b"P1\n.",
    }


def test_hostile_model_and_landmark_files_run_nothing(tmp_path):
    canary = tmp_path / "pwned"
    for what, payload in _hostile_payloads(str(canary)).items():
        (tmp_path / "generic_model.pkl").write_bytes(payload)
        with pytest.raises(ImavatarError, match="generic_model.pkl: not a loadable FLAME model") as err:
            load_flame(tmp_path / "generic_model.pkl")
        assert "\n" not in str(err.value), what
        header = b"\x93NUMPY\x01\x00" + len(b"{'descr': '|O', 'fortran_order': False, 'shape': (), }\n").to_bytes(2, "little")
        npy = header + b"{'descr': '|O', 'fortran_order': False, 'shape': (), }\n" + payload
        (tmp_path / "landmark_embedding.npy").write_bytes(npy)
        with pytest.raises(ImavatarError, match="landmark_embedding.npy: not a loadable landmark embedding"):
            load_landmark_embedding(tmp_path / "landmark_embedding.npy")
        assert not canary.exists(), what
    # a real-looking DECA file with a payload among its arrays
    np.save(tmp_path / "landmark_embedding.npy", {"full_lmk_faces_idx": np.zeros((1, 68)), "x": _Evil()},
            allow_pickle=True)
    with pytest.raises(ImavatarError, match="refusing to load global"):
        load_landmark_embedding(tmp_path / "landmark_embedding.npy")
    assert not os.path.exists("/tmp/imavatar_pwned")
