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
    sub = tmp_path / "nolmk"
    sub.mkdir()
    (sub / "m.pkl").write_bytes(pickle.dumps(_raw_flame(rng)))
    with pytest.raises(ImavatarError, match="landmark"):
        load_flame(sub / "m.pkl")
    with pytest.raises(ImavatarError, match="builtin:K"):
        resolve_subject("builtin:x")
    with pytest.raises(ImavatarError, match="expected builtin"):
        resolve_subject("head.obj")
