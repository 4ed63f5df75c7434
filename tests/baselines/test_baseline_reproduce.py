"""`imavatar reproduce` on a tiny grid writes the table, the plot and the image grid, and resumes."""
import json

import numpy as np
import pytest
from PIL import Image

from imavatar.eval.reproduce import parse_subjects
from imavatar.cli import main
from imavatar.errors import ImavatarError


def test_parse_subjects():
    assert parse_subjects("builtin:0..2") == ["builtin:0", "builtin:1", "builtin:2"]
    assert parse_subjects("builtin:3, builtin:5") == ["builtin:3", "builtin:5"]
    with pytest.raises(ImavatarError, match="A <= B"):
        parse_subjects("builtin:2..1")


@pytest.mark.slow
@pytest.mark.gl
def test_reproduce_tiny_grid_writes_table_plot_grid_and_skips_finished_runs(tmp_path, capsys):
    out = tmp_path / "repro"
    argv = ["reproduce", "--subjects", "builtin:0..0", "--iters-per-run", "2", "--out", str(out),
            "--methods", "imavatar,cnet", "--res", "24", "--train-frames", "4", "--test-frames", "2",
            "--eval-frames", "1", "--rays", "96", "--mesh-res", "24", "--eval-mesh-res", "24",
            "--init", "sphere", "--device", "cpu", "--quiet"]
    assert main(argv) == 0
    table = json.loads((out / "table.json").read_text())
    assert [r["method"] for r in table["rows"]] == ["imavatar", "cnet"]
    assert all(np.isfinite(r["keypoint_error_px"]) and r["steps"] == 2 for r in table["rows"])
    assert "| imavatar |" in (out / "table.md").read_text()
    assert Image.open(out / "fig4_errors.png").size[0] > 100
    grid = np.asarray(Image.open(out / "fig3_grid.png"))
    # rows: 2 methods + ground truth; columns: names, 4 colour and 4 normal tiles
    assert grid.shape == (3 * 24, 110 + 8 * 24, 3) and grid.std() > 0
    gt_colour = grid[2 * 24:, 110 + 3 * 24:110 + 4 * 24]
    assert (grid[2 * 24:, 110:110 + 24] == 255).all() and gt_colour.std() > 0  # GT only at full strength
    assert (grid[:2 * 24, :110] < 128).any()  # the method names are written
    done = out / "runs" / "builtin_0" / "cnet" / "metrics.json"
    stamp = done.stat().st_mtime_ns
    assert main(argv) == 0  # everything finished: nothing is retrained or re-evaluated
    assert done.stat().st_mtime_ns == stamp
    assert main(["reproduce", "--out", str(out), "--methods", "nope", "--iters-per-run", "1"]) == 2
    assert "unknown method" in capsys.readouterr().err
