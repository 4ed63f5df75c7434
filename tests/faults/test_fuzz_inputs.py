"""Property-based fuzzing of the readers that take untrusted files (flame_params.json, FLAME pickles,
landmark embeddings, checkpoints).

Any input either loads or raises ImavatarError: never another exception, never code execution.
"""
import json
import os
import pickle
import string

import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from imavatar.data.format import read_sequence
from imavatar.errors import ImavatarError
from imavatar.morphable.flame import load_landmark_embedding, restricted_load

CANARY = "/tmp/imavatar_fuzz_canary"

json_leaf = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                      st.floats(allow_nan=True, allow_infinity=True), st.text(string.printable, max_size=8))
json_value = st.recursive(json_leaf, lambda c: st.lists(c, max_size=6) | st.dictionaries(
    st.text(string.ascii_letters + "_", max_size=10), c, max_size=6), max_leaves=30)


def _valid_frame(k: int) -> dict:
    return {"file_path": f"./image/{k}", "world_mat": [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, -4]],
            "expression": [0.0] * 50, "pose": [0.0] * 15, "bbox": [-0.5, -0.5, 0.5, 0.5],
            "flame_keypoints": [[0.0, 0.0]] * 68}


def _valid_json() -> dict:
    return {"frames": [_valid_frame(1), _valid_frame(2)], "intrinsics": [-2.5, 2.5, 0.5, 0.5],
            "shape_params": [0.0] * 100}


@st.composite
def mutated_json(draw):
    """A valid flame_params.json with a few fields replaced by arbitrary JSON values."""
    data = _valid_json()
    for _ in range(draw(st.integers(1, 3))):
        where = draw(st.sampled_from(["top", "frame"]))
        if where == "top":
            key = draw(st.sampled_from(["frames", "intrinsics", "shape_params", "extra"]))
            data[key] = draw(json_value)
        elif isinstance(data.get("frames"), list) and data["frames"]:
            frame = data["frames"][draw(st.integers(0, len(data["frames"]) - 1))]
            if isinstance(frame, dict):
                key = draw(st.sampled_from(list(_valid_frame(1)) + ["extra"]))
                frame[key] = draw(json_value)
    return data


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=mutated_json())
def test_flame_params_reader_loads_or_raises_clear_error(tmp_path, data):
    path = tmp_path / "flame_params.json"
    path.write_text(json.dumps(data, allow_nan=True))
    try:
        seq = read_sequence(tmp_path, check_images="none")
    except ImavatarError as err:
        assert str(err) and "\n" not in str(err)
    else:
        assert len(seq.frames) >= 1
        assert all(np.isfinite(f.expression).all() and f.pose.shape == (15,) for f in seq.frames)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(raw=st.binary(max_size=200))
def test_flame_params_reader_survives_arbitrary_bytes(tmp_path, raw):
    (tmp_path / "flame_params.json").write_bytes(raw)
    try:
        read_sequence(tmp_path, check_images="none")
    except ImavatarError:
        pass


class _Canary:
    def __reduce__(self):
        return (os.system, (f"touch {CANARY}",))


def _pickle_payloads():
    arrays = st.builds(lambda n: np.arange(n, dtype=np.float32), st.integers(0, 5))
    objects = st.recursive(st.one_of(json_leaf, arrays, st.just(_Canary())),
                           lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=5), c, max_size=4),
                           max_leaves=12)
    dumped = st.builds(lambda o, proto: pickle.dumps(o, protocol=proto), objects, st.integers(0, 5))

    def flip(data: bytes, pos: int, byte: int) -> bytes:
        if not data:
            return data
        pos %= len(data)
        return data[:pos] + bytes([byte]) + data[pos + 1:]

    corrupted = st.builds(flip, dumped, st.integers(0, 10**6), st.integers(0, 255))
    return st.one_of(dumped, corrupted, st.binary(max_size=120))


@settings(max_examples=300, deadline=None)
@given(payload=_pickle_payloads())
def test_restricted_unpickler_never_runs_code(payload):
    if os.path.exists(CANARY):
        os.remove(CANARY)
    try:
        restricted_load(payload, "fuzz.pkl")
    except ImavatarError as err:
        assert "fuzz.pkl" in str(err)
    assert not os.path.exists(CANARY)


def _npy(payload: bytes, header: dict | None = None) -> bytes:
    text = repr(header if header is not None else {"descr": "|O", "fortran_order": False, "shape": ()}).encode() + b"\n"
    return b"\x93NUMPY\x01\x00" + len(text).to_bytes(2, "little") + text + payload


def _npy_files():
    """.npy files as np.save writes an object array (a dict of arrays, hostile objects inside), then corrupted."""
    arrays = st.builds(lambda n: np.arange(n, dtype=np.float32), st.integers(0, 5))
    leaves = st.one_of(json_leaf, arrays, st.just(_Canary()))
    dicts = st.dictionaries(st.sampled_from(["full_lmk_faces_idx", "full_lmk_bary_coords", "lmk_faces", "lmk_bary", "x"]),
                            leaves, max_size=4)
    saved = st.builds(lambda d, proto: _npy(pickle.dumps(np.array(d, dtype=object), protocol=proto)), dicts,
                      st.integers(0, 5))
    headers = st.fixed_dictionaries({"descr": st.sampled_from(["|O", "<f4", "O", "|u1"]),
                                     "fortran_order": st.booleans(), "shape": st.tuples(st.integers(0, 3))})
    odd_header = st.builds(lambda h, b: _npy(b, h), headers, st.binary(max_size=64))

    def flip(data: bytes, pos: int, byte: int) -> bytes:
        pos %= len(data)
        return data[:pos] + bytes([byte]) + data[pos + 1:]

    corrupted = st.builds(flip, saved, st.integers(0, 10**6), st.integers(0, 255))
    return st.one_of(saved, odd_header, corrupted, st.binary(max_size=80).map(lambda b: b"\x93NUMPY" + b))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=_npy_files())
def test_landmark_loader_never_runs_code(tmp_path, data):
    if os.path.exists(CANARY):
        os.remove(CANARY)
    path = tmp_path / "landmark_embedding.npy"
    path.write_bytes(data)
    try:
        emb = load_landmark_embedding(path)
        assert emb["lmk_faces"].shape == (68,) and emb["lmk_bary"].shape == (68, 3)
    except ImavatarError as err:
        assert "landmark_embedding.npy" in str(err) and "\n" not in str(err)
    assert not os.path.exists(CANARY)
