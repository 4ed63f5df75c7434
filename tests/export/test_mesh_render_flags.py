"""`imavatar mesh` and `render` on a small checkpoint: --set NAME=VALUE, the older --expression/--pose and --res
(warned, still working) and --mesh-res, on a 16^3 grid and 8 px images."""
import numpy as np
import trimesh
from PIL import Image
from export_helpers import write_flame_params

from imavatar.cli import main


def _mesh(checkpoint, out, *extra):
    assert main(["mesh", str(checkpoint), "--out", str(out), "--device", "cpu", *extra]) == 0
    return np.asarray(trimesh.load(out, process=False).vertices)


def test_set_poses_the_mesh_as_the_older_flags_did(tmp_path, checkpoint, capsys):
    rest = _mesh(checkpoint, tmp_path / "rest.ply", "--mesh-res", "16")
    new = _mesh(checkpoint, tmp_path / "new.ply", "--mesh-res", "16", "--set", "expr0=2", "--set", "jaw_pitch=0.3")
    assert "deprecated" not in capsys.readouterr().err
    assert new.shape != rest.shape or not np.allclose(new, rest)
    old = _mesh(checkpoint, tmp_path / "old.ply", "--res", "16", "--expression", "0=2", "--pose", "jaw=0.3,0,0")
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]  # beside progress bars
    assert len(warnings) == 3 and "imavatar mesh: warning: --res is deprecated here, use --mesh-res: " in warnings[0]
    assert np.allclose(old, new, atol=1e-6)


def _sequence(folder, expr, pose):
    """A sequence folder: flame_params.json and blank images and masks."""
    folder.mkdir()
    write_flame_params(folder / "flame_params.json", expr, pose)
    for sub, mode in (("image", "RGB"), ("mask", "L")):
        (folder / sub).mkdir()
        for k in range(1, len(expr) + 1):
            Image.new(mode, (8, 8)).save(folder / sub / f"{k}.png")
    return folder


def test_set_overrides_a_frame_and_the_canonical_mesh_refuses_it(tmp_path, checkpoint, capsys):
    expr, pose = np.zeros((2, 50)), np.zeros((2, 15))
    expr[1, 1], pose[1, 6] = 1.5, 0.2  # frame 1: expr1 and the jaw opened
    data = _sequence(tmp_path / "seq", expr, pose)
    frame = _mesh(checkpoint, tmp_path / "f.ply", "--mesh-res", "16", "--data", str(data), "--frame", "1",
                  "--set", "expr0=2", "--set", "jaw_pitch=0.3")
    free = _mesh(checkpoint, tmp_path / "s.ply", "--mesh-res", "16", "--set", "expr0=2", "--set", "expr1=1.5",
                 "--set", "jaw_pitch=0.3")
    assert np.allclose(frame, free, atol=1e-6)
    canonical = tmp_path / "c.ply"
    capsys.readouterr()
    assert main(["mesh", str(checkpoint), "--canonical", "--set", "expr0=1", "--out", str(canonical)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--canonical" in err and "--set" in err and "\n" not in err and not canonical.exists()


def test_render_set_overrides_every_frame(tmp_path, checkpoint):
    expr, pose = np.zeros((2, 50)), np.zeros((2, 15))
    plain = _sequence(tmp_path / "plain", expr, pose)
    expr[:, 0], pose[:, 6] = 2.0, 0.3
    posed = _sequence(tmp_path / "posed", expr, pose)

    def render(data, out, *extra):
        assert main(["render", str(checkpoint), "--data", str(data), "--out", str(out), "--res", "8",
                     "--tracer", "dense", "--device", "cpu", *extra]) == 0
        return [np.asarray(Image.open(out / "normal" / f"{k:05d}.png")) for k in (1, 2)]

    overridden = render(plain, tmp_path / "a", "--set", "expr0=2", "--set", "jaw_pitch=0.3")
    assert all(np.array_equal(a, b) for a, b in zip(overridden, render(posed, tmp_path / "b")))
    assert not np.array_equal(overridden[0], render(plain, tmp_path / "c")[0])  # the override shows
