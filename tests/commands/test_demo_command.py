"""`make demo`'s command end to end on a tiny budget: every stage runs and writes what it says."""
from __future__ import annotations

import json

import pytest
import trimesh

from imavatar.cli import main


@pytest.mark.gl
@pytest.mark.slow
def test_demo_writes_metrics_meshes_and_a_screenshot(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out), "--iters", "3", "--synth-res", "48", "--train-frames", "8",
                 "--test-frames", "3", "--res", "48", "--eval-frames", "2", "--mesh-res", "32", "--no-viewer"]) == 0
    printed = capsys.readouterr().out
    assert "[5/5] viewer screenshot" in printed and "no display" in printed
    for name in ("metrics.json", "metrics_template.json"):
        assert json.loads((out / name).read_text())["face"]["psnr"] is not None
    for name in ("canonical", "expression"):
        assert len(trimesh.load(out / f"mesh_{name}.ply").faces) > 100
    assert (out / "viewer.png").stat().st_size > 1000
