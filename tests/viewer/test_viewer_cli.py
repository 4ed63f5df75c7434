"""`imavatar-view --headless` end to end, and the command line's error messages."""
import json

import numpy as np
import pytest
import torch
from PIL import Image

from viewer.app import main
from viewer.camera import framing_focal, parse_camera
from viewer.headless import HeadlessViewer
from viewer.params import AvatarState, apply_sets


def _png(path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"))


@pytest.mark.gl
def test_one_state_to_png_is_the_headless_viewer_render(tmp_path, spec_file, test_source, gl_ctx):
    out = tmp_path / "shot.png"
    rc = main([str(spec_file), "--headless", "--view", "mesh", "--set", "expr0=2.5", "--set", "jaw_pitch=0.35",
               "--set", "neck_yaw=-0.4", "--camera", "10,5,4", "--size", "96x80", "--out", str(out)])
    assert rc == 0
    img = _png(out)
    assert img.shape == (80, 96, 3)
    state = apply_sets(AvatarState(), [("expr0", 2.5), ("jaw_pitch", 0.35), ("neck_yaw", -0.4)])
    cam = parse_camera("10,5,4", framing_focal(test_source.mesh().vertices))
    np.testing.assert_array_equal(img, HeadlessViewer(test_source, (96, 80), ctx=gl_ctx).render(state, cam, "mesh"))


@pytest.mark.gl
def test_script_renders_numbered_pngs(tmp_path, spec_file):
    script = tmp_path / "states.json"
    script.write_text(json.dumps([{"expr0": 0.0}, {"expr0": 3.0, "jaw_pitch": 0.3}, {"view": "normals"},
                                  {"camera": [45, 0, 4]}]))
    rc = main([str(spec_file), "--headless", "--script", str(script), "--size", "64x64", "--out", str(tmp_path / "out")])
    assert rc == 0
    files = sorted((tmp_path / "out").glob("*.png"))
    assert [f.name for f in files] == ["00001.png", "00002.png", "00003.png", "00004.png"]
    imgs = [_png(f) for f in files]
    assert all(not np.array_equal(imgs[0], im) for im in imgs[1:])


@pytest.mark.gl
def test_sequence_renders_every_frame_and_honours_overrides(tmp_path, spec_file, make_sequence):
    seq = make_sequence(tmp_path / "seq", [np.eye(50)[0] * v for v in (0, 2, 2)], [np.zeros(15)] * 3)
    out = tmp_path / "frames"
    assert main([str(spec_file), "--headless", "--sequence", str(seq), "--size", "64x64", "--out", str(out)]) == 0
    a, b, c = (_png(out / f"{k:05d}.png") for k in (1, 2, 3))
    assert not np.array_equal(a, b) and np.array_equal(b, c)
    out2 = tmp_path / "frames2"
    assert main([str(spec_file), "--headless", "--sequence", str(seq.parent), "--set", "expr0=0", "--size", "64x64",
                 "--out", str(out2)]) == 0
    assert np.array_equal(_png(out2 / "00002.png"), a)  # the slider overrides the sequence
    video = tmp_path / "seq.mp4"
    assert main([str(spec_file), "--headless", "--sequence", str(seq), "--size", "64x48", "--out", str(video)]) == 0
    import imageio.v2 as imageio

    assert len(imageio.mimread(video)) == 3


def _run(capsys, argv):
    rc = main(argv)
    err = capsys.readouterr().err.strip()
    return rc, err


@pytest.mark.parametrize("argv, fragments", [
    (["--set", "smile=1"], ["unknown parameter 'smile'", "expr0..expr49", "jaw_pitch"]),
    (["--set", "jaw_pitch=open"], ["jaw_pitch", "'open' is not a number"]),
    (["--camera", "1,2"], ["--camera", "yaw,pitch,dist"]),
    (["--implicit-res", "2"], ["--implicit-res"]),
    (["--implicit-max", "3"], ["--implicit-max", "0 (the view's size)"]),
    (["--texture-size", "7"], ["--texture-size", "0 (per-vertex colours)"]),
])
def test_bad_arguments_give_one_clear_line(capsys, tmp_path, spec_file, argv, fragments):
    rc, err = _run(capsys, [str(spec_file), "--headless", "--out", str(tmp_path / "x.png")] + argv)
    assert rc == 2 and err.startswith("imavatar-view: error:") and len(err.splitlines()) == 1
    for frag in fragments:
        assert frag in err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.gl
def test_implicit_view_of_the_ground_truth_head_is_its_reference_raster(tmp_path, spec_file):
    out = tmp_path / "implicit.png"
    assert main([str(spec_file), "--headless", "--view", "implicit", "--implicit-res", "32", "--size", "64x64",
                 "--out", str(out)]) == 0
    img = _png(out)
    assert np.array_equal(img[::2, ::2], img[1::2, 1::2])  # a 32 px render shown 2x nearest-neighbour
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10


def test_checkpoint_problems_are_clear(capsys, tmp_path):
    from imavatar.train.checkpoint import save_checkpoint

    garbage = tmp_path / "corrupt.pt"
    garbage.write_bytes(b"\x00not a checkpoint" * 10)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    empty = tmp_path / "ckpt.pt"
    save_checkpoint(empty, {"step": 3})
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(empty.read_bytes()[:200])
    cases = [(tmp_path / "missing.pt", "not found"), (garbage, "corrupt"), (truncated, "corrupt"),
             (foreign, "not an imavatar checkpoint"), (empty, "not an avatar checkpoint"), (tmp_path, "is a folder")]
    for path, fragment in cases:
        rc, err = _run(capsys, [str(path), "--headless", "--out", str(tmp_path / "x.png")])
        assert rc == 2 and fragment in err and str(path) in err and len(err.splitlines()) == 1, (path, err)


def test_window_without_display_points_to_headless(capsys, monkeypatch, spec_file):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    rc, err = _run(capsys, [str(spec_file)])
    assert rc == 2 and "no display" in err and "--headless" in err


@pytest.mark.gl
def test_headless_needs_out_and_a_fitting_suffix(capsys, tmp_path, spec_file):
    rc, err = _run(capsys, [str(spec_file), "--headless"])
    assert rc == 2 and "--out" in err
    rc, err = _run(capsys, [str(spec_file), "--headless", "--out", str(tmp_path / "shot.jpg")])
    assert rc == 2 and ".png" in err
    script = tmp_path / "s.json"
    script.write_text("{not json")
    rc, err = _run(capsys, [str(spec_file), "--headless", "--script", str(script), "--out", str(tmp_path / "d")])
    assert rc == 2 and "not valid JSON" in err and "s.json" in err
