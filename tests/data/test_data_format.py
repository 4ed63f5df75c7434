"""The authors' sequence format: round trip, their layout and variants, and every bad input."""
from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from imavatar.data.format import parse_intrinsics, read_sequence, write_sequence
from imavatar.data.splits import load_split, subsample_positions
from imavatar.errors import ImavatarError

from data_helpers import S, frame_entry, make_sequence, write_images


def test_round_trip(tmp_path):
    seq = make_sequence(tmp_path / "seq")
    back = read_sequence(tmp_path / "seq", check_images="full")
    assert len(back) == len(seq) and back.resolution == (S, S)
    assert back.intrinsics_variant == "normalised"
    np.testing.assert_array_equal(back.intrinsics, seq.intrinsics)
    np.testing.assert_array_equal(back.shape_params, seq.shape_params)
    assert back.extra == seq.extra
    for a, b in zip(seq.frames, back.frames):
        assert a.file_path == b.file_path and a.extra == b.extra
        for key in ("world_mat", "expression", "pose", "bbox", "flame_keypoints"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
            assert getattr(b, key).dtype == np.float32
    # writing what was read gives the same file
    first = (tmp_path / "seq" / "flame_params.json").read_bytes()
    write_sequence(back, tmp_path / "copy")
    assert (tmp_path / "copy" / "flame_params.json").read_bytes() == first
    data = json.loads(first)
    assert set(data) == {"frames", "intrinsics", "shape_params", "source"}
    assert set(data["frames"][0]) == {"file_path", "world_mat", "expression", "pose", "bbox", "flame_keypoints",
                                      "note", "expression_norm"}


def test_authors_layout_old_intrinsics_and_subsample(tmp_path):
    """A dataset as the authors' preprocessing writes it: subject/sequence folders, old intrinsics."""
    rng = np.random.default_rng(3)
    root = tmp_path / "subject"
    for name, n in (("MVI_1810", 6), ("MVI_1811", 3)):
        seq_dir = root / name
        write_images(seq_dir, n, size=(32, 32))
        frames = []
        for k in range(1, n + 1):
            f = frame_entry(rng, k)
            frames.append({"file_path": f"./image/{k}", "world_mat": f.world_mat.tolist(),
                           "expression": f.expression.tolist(), "pose": f.pose.tolist(),
                           "bbox": f.bbox.tolist(), "flame_keypoints": f.flame_keypoints.tolist()})
        data = {"frames": frames, "shape_params": [0.0] * 100,
                "intrinsics": [-1500.0, 1500.0, 256.0, 260.0]}  # pixels of a 512 image
        (seq_dir / "flame_params.json").write_text(json.dumps(data, indent=4))

    split = load_split(root, ["MVI_1810", "MVI_1811"], subsample=[1, 4])
    assert [(s, f) for s, f in split.items] == [(0, 1), (0, 2), (0, 3)]
    seq = split.sequences[0]
    assert seq.intrinsics_variant == "pixels512"
    np.testing.assert_allclose(seq.intrinsics, [-1500 / 512, 1500 / 512, 0.5, 260 / 512], rtol=1e-6)
    assert any("pixels/512" in n for n in seq.notes)
    assert seq.image_path(0) == root / "MVI_1810" / "image" / "1.png"
    assert seq.mask_path(2) == root / "MVI_1810" / "mask" / "3.png"
    assert seq.frames[split.items[0][1]].image_number == 2

    # an int step runs over the concatenation of the listed sequences, like the authors' loader
    split = load_split(root, ["MVI_1810", "MVI_1811"], subsample=4)
    assert split.items == [(0, 0), (0, 4), (1, 2)]
    # an explicit list of positions (any length other than 2)
    split = load_split(root, ["MVI_1810"], subsample=[5, 0, 3])
    assert split.items == [(0, 5), (0, 0), (0, 3)]


@pytest.mark.parametrize("value, variant", [
    ([-2.6, 2.6, 0.5, 0.5], "normalised"),
    ([-2.6, 2.6, 1.2, -0.3], "normalised"),
    ([-1331.2, 1331.2, 256.0, 256.0], "pixels512"),
    ([-1331.2, 1331.2, 10.0, 500.0], "pixels512"),
])
def test_intrinsics_variants(value, variant):
    intr, got = parse_intrinsics(value, "x.json")
    assert got == variant
    scale = 512.0 if variant == "pixels512" else 1.0
    np.testing.assert_allclose(intr, np.array(value) / scale, rtol=1e-6)


def test_subsample_positions():
    assert subsample_positions(10, 1) == list(range(10))
    assert subsample_positions(10, 3) == [0, 3, 6, 9]
    assert subsample_positions(10, [2, 5]) == [2, 3, 4]
    assert subsample_positions(10, [7]) == [7]
    for bad in (0, -2, [5, 2], [0, 11], [3, 4, 12], [], "3", 1.5, True):
        with pytest.raises(ImavatarError, match="subsample"):
            subsample_positions(10, bad)


# ------------------------------------------------------------------- bad inputs
def _edit_json(fn):
    def corrupt(root: Path):
        path = root / "flame_params.json"
        data = json.loads(path.read_text())
        fn(data)
        path.write_text(json.dumps(data))
    return corrupt


def _set_frame(i, key, value):
    def fn(data):
        data["frames"][i][key] = value
    return _edit_json(fn)


def _raw_json(text_fn):
    def corrupt(root: Path):
        path = root / "flame_params.json"
        path.write_text(text_fn(path.read_text()))
    return corrupt


def _nan_expression(text: str) -> str:
    data = json.loads(text)
    data["frames"][2]["expression"][7] = float("nan")
    return json.dumps(data)  # Python writes the non-standard NaN literal, which readers accept


def _write_bytes(rel, payload: bytes):
    def corrupt(root: Path):
        (root / rel).write_bytes(payload)
    return corrupt


def _truncate(rel):
    def corrupt(root: Path):
        p = root / rel
        p.write_bytes(p.read_bytes()[:60])
    return corrupt


def _remove(rel):
    def corrupt(root: Path):
        (root / rel).unlink()
    return corrupt


def _resave(rel, size, mode="L"):
    def corrupt(root: Path):
        Image.fromarray(np.zeros((*size, 3) if mode == "RGB" else size, np.uint8)).save(root / rel)
    return corrupt


def _scaled_world_mat(data):
    data["frames"][1]["world_mat"][0][0] = 1.1


def _reflected_world_mat(data):
    data["frames"][1]["world_mat"][0][0] = -1.0


def _depth_folder_without_file(root: Path):
    (root / "depth").mkdir()
    for k in (1, 2, 4):
        np.save(root / "depth" / f"{k}.npy", np.zeros((S, S), np.float32))


F0, F1, F2, F3 = (re.escape("frame %d ('./image/%d')" % (i, i + 1)) for i in range(4))
JSON = re.escape("flame_params.json")
BAD_INPUTS = [
    ("missing image", _remove("image/2.png"), rf"{JSON}: {F1}: image file .*image/2\.png not found"),
    ("corrupt image", _write_bytes("image/3.png", b"not a png at all"), rf"{F2}: image file .*3\.png is not a readable"),
    ("truncated image", _truncate("image/1.png"), rf"{F0}: image file .*1\.png is not a readable"),
    ("missing mask", _remove("mask/4.png"), rf"{F3}: mask file .*mask/4\.png not found"),
    ("corrupt mask", _write_bytes("mask/2.png", b"\x89PNG garbage"), rf"{F1}: mask file .*is not a readable"),
    ("mask size", _resave("mask/3.png", (S, S + 2)), rf"{F2}: mask .* is 18x16 but the image is 16x16"),
    ("resolution", lambda r: (_resave("image/2.png", (S + 4, S + 4), "RGB")(r), _resave("mask/2.png", (S + 4, S + 4))(r)), rf"{F1}: .*20x20 but earlier frames are 16x16"),
    ("expression length", _set_frame(1, "expression", [0.0] * 49), rf"{F1}: field 'expression' must have shape \[50\]"),
    ("pose length", _set_frame(3, "pose", [0.0] * 14), rf"{F3}: field 'pose' must have shape \[15\]"),
    ("pose not numbers", _set_frame(0, "pose", ["a"] * 15), rf"{F0}: field 'pose' must be numbers"),
    ("NaN", _raw_json(_nan_expression), rf"{F2}: field 'expression' contains NaN or inf"),
    ("inf", _edit_json(lambda d: d["frames"][0]["world_mat"][0].__setitem__(3, float("inf"))),
     rf"{F0}: field 'world_mat' contains NaN or inf"),
    ("world_mat shape", _set_frame(2, "world_mat", [[1, 0, 0], [0, 1, 0], [0, 0, 1]]),
     rf"{F2}: field 'world_mat' must have shape \[3, 4\]"),
    ("world_mat scaled", _edit_json(_scaled_world_mat), rf"{F1}: field 'world_mat' is not a rigid transform"),
    ("world_mat reflected", _edit_json(_reflected_world_mat), rf"{F1}: field 'world_mat' is not a rigid .*det R = -1"),
    ("keypoints", _set_frame(0, "flame_keypoints", [[0.0, 0.0]] * 67), rf"{F0}: field 'flame_keypoints' must have 68 or 70"),
    ("bbox inverted", _set_frame(2, "bbox", [0.5, 0.5, -0.5, 0.6]), rf"{F2}: field 'bbox' must be \[x0, y0, x1, y1\]"),
    ("missing key", _edit_json(lambda d: d["frames"][3].pop("pose")), rf"{F3}: missing key\(s\) \['pose'\]"),
    ("file_path", _set_frame(1, "file_path", "./image/two"), r"frame 1 \('./image/two'\): field 'file_path' must end"),
    ("duplicate", _set_frame(3, "file_path", "./image/1"), r"frame 3 \('./image/1'\): image number 1 is also used by frame 0"),
    ("empty frames", _edit_json(lambda d: d.update(frames=[])), rf"{JSON}: 'frames' must be a non-empty list"),
    ("missing top key", _edit_json(lambda d: d.pop("intrinsics")), rf"{JSON}: missing top-level key\(s\) \['intrinsics'\]"),
    ("intrinsics length", _edit_json(lambda d: d.update(intrinsics=[1.0, 2.0])), rf"{JSON}: field 'intrinsics' must have shape \[4\]"),
    ("ambiguous intrinsics", _edit_json(lambda d: d.update(intrinsics=[-2.5, 2.5, 0.5, 256.0])), "ambiguous"),
    ("invalid json", _raw_json(lambda t: t[:-20]), rf"{JSON}: not valid JSON"),
    ("json not object", _raw_json(lambda t: "[1, 2]"), rf"{JSON}: expected a JSON object"),
    ("missing json", _remove("flame_params.json"), rf"{JSON}: file not found"),
    ("depth missing", _depth_folder_without_file, rf"{F2}: depth file .*depth/3\.npy not found"),
    ("depth corrupt", lambda r: (_depth_folder_without_file(r), (r / "depth" / "3.npy").write_bytes(b"xx")),
     rf"{F2}: depth file .*3\.npy is not a readable"),
]


@pytest.fixture(scope="module")
def good_sequence(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("good") / "seq"
    make_sequence(root)
    read_sequence(root, check_images="full")  # the untouched fixture is valid
    return root


@pytest.mark.parametrize("name, corrupt, pattern", BAD_INPUTS, ids=[b[0] for b in BAD_INPUTS])
def test_bad_input_raises_one_clear_error(tmp_path, good_sequence, name, corrupt, pattern):
    root = tmp_path / "seq"
    shutil.copytree(good_sequence, root)
    corrupt(root)
    with pytest.raises(ImavatarError, match=pattern) as info:
        read_sequence(root, check_images="full")
    message = str(info.value)
    assert "\n" not in message and str(root) in message


def test_header_check_is_enough_for_missing_and_mismatched_files(tmp_path, good_sequence):
    root = tmp_path / "seq"
    shutil.copytree(good_sequence, root)
    _resave("mask/3.png", (S, S + 2))(root)
    with pytest.raises(ImavatarError, match=r"frame 2 .* mask .* is 18x16"):
        read_sequence(root, check_images="header")


def test_missing_sequence_folder(tmp_path):
    with pytest.raises(ImavatarError, match="sequence folder not found"):
        read_sequence(tmp_path / "nope")
    with pytest.raises(ImavatarError, match="at least one sequence"):
        load_split(tmp_path, [])
