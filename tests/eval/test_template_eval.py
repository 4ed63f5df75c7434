"""The template-only floor: the head itself scored with the avatar metrics (`imavatar eval builtin:K`)."""
from __future__ import annotations

import json

import pytest

from imavatar.cli import main
from imavatar.data.synth import SynthConfig, generate
from imavatar.eval.template import evaluate_template
from imavatar.morphable import build_builtin_head

pytestmark = pytest.mark.gl


@pytest.fixture(scope="module")
def datasets(tmp_path_factory) -> dict:
    out = {}
    for detail in ("none", "full"):
        root = tmp_path_factory.mktemp(f"detail_{detail}")
        generate(root, build_builtin_head(0), SynthConfig(resolution=48, train_frames=1, test_frames=3, detail=detail),
                 progress=False)
        out[detail] = root
    return out


def test_head_on_its_own_renders_scores_zero(datasets):
    """A check of the metrics themselves: on data of the plain head every error is ~0."""
    m = evaluate_template(build_builtin_head(0), datasets["none"], "test", progress=False)
    assert m["frames"] == 3
    assert m["normal_error_deg"] < 0.5  # 8-bit normal maps
    assert m["keypoint_error_px"] < 1e-3 and m["chamfer"] < 1e-5
    assert m["face"]["psnr"] > 45 and m["mask"]["psnr"] > 45


def test_head_on_a_detailed_subject_is_the_floor_to_beat(datasets):
    m = evaluate_template(build_builtin_head(0), datasets["full"], "test", progress=False)
    assert m["normal_error_deg"] > 1.5 and m["chamfer"] > 1e-3
    assert m["face"]["psnr"] < 45 and m["keypoint_error_px"] is not None


def test_cli_evaluates_a_head(datasets, tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["eval", "builtin:0", "--data", str(datasets["full"]), "--split", "test", "--out", str(out),
                 "--quiet"]) == 0
    assert "normal error" in capsys.readouterr().out
    metrics = json.loads(out.read_text())
    assert metrics["frames"] == 3 and metrics["normal_error_deg"] > 1.5
    assert out.with_suffix(".md").is_file()


@pytest.mark.parametrize("head, data, message", [
    ("builtin:abc", None, "subject 'builtin:abc': expected builtin:K"),
    ("builtin:0", "missing", "dataset folder not found"),
])
def test_bad_input_gets_one_line(datasets, tmp_path, capsys, head, data, message):
    data_dir = str(datasets["none"]) if data is None else str(tmp_path / data)
    assert main(["eval", head, "--data", data_dir, "--out", str(tmp_path / "m.json"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
