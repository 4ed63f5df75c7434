"""One flag vocabulary: --res an image size, --mesh-res a marching-cubes grid, --set NAME=VALUE for expression and
pose. The older flags still parse, each with one warning line; no flag is taken by its abbreviation."""
import numpy as np
import pytest
import torch

from imavatar.cli import build_parser
from imavatar.morphable import named


def _parse(argv, capsys):
    args = build_parser().parse_args(argv)
    return args, [line for line in capsys.readouterr().err.splitlines() if line]


def test_train_res_is_the_image_size_and_not_resume(capsys):
    args, err = _parse(["train", "--data", "d", "--out", "o", "--res", "128", "--mesh-res", "32"], capsys)
    assert (args.resolution, args.resume, vars(args)["tracing.mesh_resolution"], err) == (128, False, 32, [])


@pytest.mark.parametrize("argv, dest, value, warning", [
    (["train", "--data", "d", "--out", "o", "--resolution", "96"], "resolution", 96,
     "imavatar train: warning: --resolution is deprecated here, use --res: an image size is --res in every command"),
    (["train", "--data", "d", "--out", "o", "--mesh-resolution", "24"], "tracing.mesh_resolution", 24,
     "imavatar train: warning: --mesh-resolution is deprecated here, use --mesh-res: "),
    (["reproduce", "--out", "o", "--mesh-resolution", "24"], "train.tracing.mesh_resolution", 24,
     "imavatar reproduce: warning: --mesh-resolution is deprecated here, use --mesh-res: "),
    (["mesh", "c.pt", "--out", "m.ply", "--res", "24"], "mesh_res", 24,
     "imavatar mesh: warning: --res is deprecated here, use --mesh-res: "),
    (["export", "c.pt", "--out", "a.glb", "--res", "24"], "mesh_res", 24,
     "imavatar export: warning: --res is deprecated here, use --mesh-res: "),
])
def test_older_flags_warn_in_one_line_and_still_work(capsys, argv, dest, value, warning):
    args, err = _parse(argv, capsys)
    assert vars(args)[dest] == value
    assert len(err) == 1 and err[0].startswith(warning)


def test_new_names_keep_their_defaults_and_parse_silently(capsys):
    args, err = _parse(["mesh", "c.pt", "--out", "m.ply"], capsys)
    assert (args.mesh_res, args.set, args.expression, args.pose, err) == (256, [], [], [], [])
    args, err = _parse(["export", "c.pt", "--out", "a.glb", "--mesh-res", "64"], capsys)
    assert (args.mesh_res, err) == (64, [])


def test_a_repeated_older_flag_warns_once(capsys):
    args, err = _parse(["head", "--out", "h.ply", "--expression", "0=1", "--expression", "2=1", "--pose", "jaw=0.1,0,0"],
                       capsys)
    assert args.expression == ["0=1", "2=1"] and args.pose == ["jaw=0.1,0,0"]
    assert len(err) == 2 and "--expression is deprecated" in err[0] and "--pose is deprecated" in err[1]


@pytest.mark.parametrize("argv", [
    ["train", "--data", "d", "--out", "o", "--resum"],
    ["train", "--data", "d", "--out", "o", "--resol", "64"],
    ["reproduce", "--out", "o", "--method", "imavatar"],
    ["mesh", "c.pt", "--out", "m.ply", "--mesh", "32"],
])
def test_abbreviations_are_refused(capsys, argv):
    with pytest.raises(SystemExit):
        build_parser().parse_args(argv)
    assert "unrecognized arguments" in capsys.readouterr().err


@pytest.mark.parametrize("command", ["head", "mesh", "render"])
def test_help_shows_set_and_hides_the_older_flags(command):
    parser = build_parser()
    text = parser._subparsers._group_actions[0].choices[command].format_help()
    assert "--set NAME=VALUE" in text and "expr0..expr49" in text
    assert "--expression" not in text and "--pose " not in text and "--resolution" not in text


def test_older_items_become_named_values():
    assert named.legacy_sets(["3=1.5"], ["global=0.1,0,-0.2", "eye_r=0,0.25,0"]) == [
        ("expr3", 1.5), ("head_pitch", pytest.approx(0.1)), ("head_yaw", 0.0), ("head_roll", pytest.approx(-0.2)),
        ("eye_r_pitch", 0.0), ("eye_r_yaw", 0.25), ("eye_r_roll", 0.0)]


def test_with_sets_overrides_a_copy():
    expression, pose = np.arange(50, dtype=np.float32), np.zeros(15, np.float32)
    e, p = named.with_sets(expression, pose, named.parse_sets(["expr1=-2", "eyes_yaw=0.3"]))
    assert isinstance(e, torch.Tensor) and e[1] == -2 and e[2] == 2 and expression[1] == 1  # the input is untouched
    assert p[3 * 3 + 1] == p[3 * 4 + 1] == pytest.approx(0.3) and not pose.any()


def test_the_viewer_uses_the_librarys_names():
    import viewer.params

    assert viewer.params.PARAM_NAMES is named.PARAM_NAMES and viewer.params.parse_sets is named.parse_sets
