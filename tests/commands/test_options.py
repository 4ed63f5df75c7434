"""One --flag per config field: nested settings, renamed flags, defaults from the dataclass, declared choices."""
import argparse

import pytest

from imavatar.commands import synth, train
from imavatar.commands._options import config_from_args
from imavatar.errors import ImavatarError
from imavatar.render.config import TracerConfig
from imavatar.train.config import TrainConfig


def _parse(command, argv):
    parser = argparse.ArgumentParser()
    command.add_arguments(parser)
    return parser, parser.parse_args(argv)


def test_train_flags_reach_the_nested_tracer_settings():
    _, args = _parse(train, ["--data", "d", "--out", "o", "--rays", "96", "--init", "sphere", "--refine-pose",
                             "--mesh-refresh-every", "4", "--bounding-center", "0", "0.1", "0"])
    cfg = config_from_args(args, TrainConfig())
    assert cfg == TrainConfig(rays=96, init="sphere", refine_pose=True,
                              tracing=TracerConfig(mesh_refresh_every=4, bounding_center=(0.0, 0.1, 0.0)))
    _, args = _parse(train, ["--data", "d", "--out", "o"])
    assert config_from_args(args, TrainConfig()) == TrainConfig()  # training refreshes every 100 steps, not 200


def test_help_and_choices_come_from_the_dataclass(capsys):
    parser, _ = _parse(train, ["--data", "d", "--out", "o"])
    text = " ".join(parser.format_help().split())
    assert "lambda_M of Eq. 14 (default 2.0)" in text and "training calls between coarse-mesh refreshes (default 100)" in text
    with pytest.raises(SystemExit):
        parser.parse_args(["--data", "d", "--out", "o", "--init", "mesh"])
    assert "--init: invalid choice: 'mesh'" in capsys.readouterr().err
    with pytest.raises(ImavatarError, match="--rasterizer must be one of gl, cpu, got 'vulkan'"):
        TrainConfig(tracing=TracerConfig(rasterizer="vulkan")).validate()


def test_synth_keeps_its_flag_names_and_the_commands_default_detail():
    _, args = _parse(synth, ["--out", "o", "--res", "24", "--train-expr-norm", "0.5", "--test-jaw", "0.2", "0.3"])
    cfg = config_from_args(args, synth.defaults())
    assert (cfg.resolution, cfg.detail, cfg.motion.train_expr_norm, cfg.motion.test_jaw) == (24, "full", 0.5, (0.2, 0.3))
