"""`imavatar head`: writes a loadable, coloured, posed mesh; --set NAME=VALUE (the older --expression/--pose still
work, with a warning); clear errors for bad arguments."""
import numpy as np
import pytest
import trimesh

from imavatar.cli import main
from imavatar.morphable import FLAME_SCALE
from imavatar.morphable.builtin import build_builtin_head


def _load(path):
    mesh = trimesh.load(path, process=False, force="mesh")
    return np.asarray(mesh.vertices), mesh


@pytest.mark.parametrize("ext", ["ply", "obj", "glb"])
def test_writes_a_coloured_mesh(tmp_path, capsys, ext):
    out = tmp_path / "sub" / f"head.{ext}"
    assert main(["head", "--out", str(out)]) == 0
    assert "wrote" in capsys.readouterr().out
    spec = build_builtin_head(0)
    verts, mesh = _load(out)
    assert verts.shape == (spec.num_vertices, 3) and len(mesh.faces) == len(spec.faces)
    assert np.allclose(verts, spec.v_template * FLAME_SCALE, atol=1e-5)  # rest pose, scaled
    colors = np.asarray(mesh.visual.vertex_colors)[:, :3]
    assert np.abs(colors - np.round(spec.colors * 255)).max() <= 1


def test_expression_pose_and_options_change_the_mesh(tmp_path):
    paths = {}
    for name, extra in {"rest": [], "smile": ["--set", "expr0=2.5"], "jaw": ["--set", "jaw_pitch=0.3"],
                        "canonical": ["--canonical-pose"], "metres": ["--no-scale"],
                        "other": ["--subject", "builtin:1"]}.items():
        paths[name] = tmp_path / f"{name}.ply"
        assert main(["head", *extra, "--out", str(paths[name])]) == 0
    v = {k: _load(p)[0] for k, p in paths.items()}
    moved = np.linalg.norm(v["smile"] - v["rest"], axis=1)
    assert 0.01 < moved.max() < 0.1 and (moved > 1e-6).mean() < 0.2  # the mouth corners, in scaled units
    assert v["jaw"][:, 1].min() < v["rest"][:, 1].min() + 1e-6 and not np.allclose(v["jaw"], v["rest"])
    assert not np.allclose(v["canonical"], v["rest"])
    assert np.allclose(v["metres"] * FLAME_SCALE, v["rest"], atol=1e-5)
    assert v["other"].shape != v["rest"].shape or not np.allclose(v["other"], v["rest"])


def test_canonical_pose_is_jaw_open(tmp_path):
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    assert main(["head", "--canonical-pose", "--out", str(a)]) == 0
    assert main(["head", "--set", "jaw_pitch=0.2", "--out", str(b)]) == 0
    assert np.allclose(_load(a)[0], _load(b)[0], atol=1e-6)


def test_set_overrides_the_canonical_jaw(tmp_path):
    a, b = tmp_path / "a.ply", tmp_path / "b.ply"
    assert main(["head", "--canonical-pose", "--set", "jaw_pitch=0", "--out", str(a)]) == 0
    assert main(["head", "--out", str(b)]) == 0
    assert np.allclose(_load(a)[0], _load(b)[0], atol=1e-6)


def test_older_flags_warn_once_each_and_pose_as_set_does(tmp_path, capsys):
    old, new, both = tmp_path / "old.ply", tmp_path / "new.ply", tmp_path / "both.ply"
    assert main(["head", "--expression", "0=2.5", "--expression", "1=1", "--pose", "jaw=0.3,0.1,0",
                 "--pose", "global=0,0.2,0", "--out", str(old)]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "deprecated" in line]
    assert len(warnings) == 2 and "--expression is deprecated here, use --set" in warnings[0]
    assert main(["head", "--set", "expr0=2.5", "--set", "expr1=1", "--set", "jaw_pitch=0.3", "--set", "jaw_yaw=0.1",
                 "--set", "head_yaw=0.2", "--out", str(new)]) == 0
    assert capsys.readouterr().err == ""
    assert np.allclose(_load(old)[0], _load(new)[0], atol=1e-6)
    # the older flags first, then --set: --set wins where both name a value
    assert main(["head", "--expression", "0=-3", "--expression", "1=1", "--set", "expr0=2.5", "--pose", "jaw=0.3,0.1,0",
                 "--pose", "global=0,0.2,0", "--out", str(both)]) == 0
    assert np.allclose(_load(both)[0], _load(new)[0], atol=1e-6)


@pytest.mark.parametrize("args, message", [
    (["--out", "x.stl"], "expected a file ending in"),
    (["--set", "expr50=1"], "--set: unknown parameter 'expr50'; valid names: expr0..expr49"),
    (["--set", "jaw_pitch"], "--set: expected NAME=VALUE"),
    (["--set", "expr3=big"], "--set expr3: 'big' is not a number"),
    (["--subject", "builtin:-1"], "non-negative integer"),
    (["--subject", "head.txt"], "expected builtin:K or a FLAME model"),
    (["--flame", "missing_model.pkl"], "not found"),
])
def test_bad_arguments_give_clear_errors(tmp_path, capsys, args, message):
    if "--out" not in args:
        args = [*args, "--out", str(tmp_path / "h.ply")]
    assert main(["head", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("args, message", [
    (["--expression", "50=1"], "index must be an integer"),
    (["--expression", "3"], "expected INDEX=VALUE"),
    (["--expression", "3=big"], "is not a number"),
    (["--pose", "nose=0,0,0"], "unknown joint"),
    (["--pose", "jaw=0.1,0"], "expected 3 comma-separated values"),
])
def test_older_flags_keep_their_errors(tmp_path, capsys, args, message):
    assert main(["head", *args, "--out", str(tmp_path / "h.ply")]) == 2
    warning, error = capsys.readouterr().err.strip().splitlines()
    assert "is deprecated here" in warning and message in error


def test_subject_and_flame_are_exclusive(tmp_path):
    with pytest.raises(SystemExit) as info:
        main(["head", "--subject", "builtin:0", "--flame", "m.pkl", "--out", str(tmp_path / "h.ply")])
    assert info.value.code == 2
