import json
import math

import numpy as np
import pytest
import torch

from imavatar.errors import ImavatarError
from imavatar.eval import binning, report


def frames_with(values):
    return [{"l1": v / 10, "psnr": 30 - v} for v in values]


def test_equal_width_bins():
    v = np.array([0.0, 0.1, 0.9, 1.0, 2.0, 2.9, 3.0])
    out = binning.bin_metrics(frames_with(v), v, bins=3)
    assert [(b["lo"], b["hi"]) for b in out] == [(0, 1), (1, 2), (2, 3)]
    assert [b["count"] for b in out] == [3, 1, 3]  # 3.0 goes to the last bin
    assert out[0]["mean"]["l1"] == pytest.approx(np.mean([0.0, 0.01, 0.09]))
    assert out[2]["mean"]["psnr"] == pytest.approx(np.mean([28.0, 27.1, 27.0]))


def test_given_edges_empty_bins_and_outside_values():
    v = np.array([0.5, 0.6, 5.0, -1.0])
    out = binning.bin_metrics(frames_with(v), v, bins=[0, 1, 2, 3])
    assert [b["count"] for b in out] == [2, 0, 0]
    assert out[1]["mean"] == {"l1": None, "psnr": None}


def test_missing_values_and_inf():
    frames = [{"psnr": math.inf, "lpips": None}, {"psnr": 20.0}, {"psnr": 30.0, "lpips": 0.2}]
    out = binning.bin_metrics(frames, [0.0, 0.0, 1.0], bins=2)
    assert out[0]["mean"]["psnr"] == math.inf and out[0]["mean"]["lpips"] is None
    assert out[1]["mean"] == {"psnr": 30.0, "lpips": 0.2}
    assert binning.mean_metrics(frames[1:]) == {"psnr": 25.0, "lpips": 0.2}


def test_constant_values_make_one_unit_span():
    out = binning.bin_metrics(frames_with([2.0, 2.0]), [2.0, 2.0], bins=2)
    assert out[0]["lo"] == 1.5 and out[-1]["hi"] == 2.5 and sum(b["count"] for b in out) == 2


def test_frame_scalars():
    e = np.zeros((2, 50))
    e[1, :2] = [3, 4]
    p = np.zeros((2, 15))
    p[0, 6:9] = [0.2, 0, 0]  # jaw
    p[1, 3:6] = [0, 0.3, 0.4]  # neck
    s = binning.frame_scalars(e, p)
    assert np.allclose(s["expression_norm"], [0, 5])
    assert np.allclose(s["jaw_magnitude"], [0.2, 0])
    assert np.allclose(s["neck_magnitude"], [0, 0.5])


@pytest.mark.parametrize("values, bins, match", [
    ([0.0], 2, "one value per frame"),
    ([0.0, np.nan], 2, "NaN"),
    ([0.0, 1.0], 0, "positive number"),
    ([0.0, 1.0], [1, 0], "strictly increasing"),
])
def test_bad_binning(values, bins, match):
    with pytest.raises(ImavatarError, match=match):
        binning.bin_metrics(frames_with([0, 1]), values, bins)


def test_json_roundtrip_with_inf_nan_numpy_torch(tmp_path):
    data = {"psnr": math.inf, "neg": -math.inf, "bad": math.nan, "l1": np.float32(0.25),
            "count": np.int64(3), "arr": np.array([1.0, np.inf]), "t": torch.tensor(0.5), "none": None,
            "bins": [{"lo": 0.0, "hi": 1.0, "mean": {"psnr": math.inf}}]}
    path = report.write_metrics_json(tmp_path / "sub" / "metrics.json", data)
    text = path.read_text()
    # strictly valid JSON: no Infinity / NaN tokens
    json.loads(text, parse_constant=lambda c: (_ for _ in ()).throw(ValueError(c)))
    back = report.read_metrics_json(path)
    assert back["psnr"] == math.inf and back["neg"] == -math.inf and back["bad"] is None
    assert back["l1"] == 0.25 and back["count"] == 3 and back["arr"] == [1.0, math.inf]
    assert back["t"] == 0.5 and back["none"] is None and back["bins"][0]["mean"]["psnr"] == math.inf


def test_json_errors(tmp_path):
    with pytest.raises(ImavatarError, match="cannot write a value of type object"):
        report.write_metrics_json(tmp_path / "m.json", {"x": object()})
    with pytest.raises(ImavatarError, match="not found"):
        report.read_metrics_json(tmp_path / "missing.json")
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(ImavatarError, match="not a valid metrics JSON"):
        report.read_metrics_json(tmp_path / "bad.json")


def test_markdown_tables():
    text = report.markdown_table([{"name": "a", "psnr": math.inf, "l1": 0.012345}, {"name": "b", "l1": None}])
    assert text.splitlines() == ["| name | psnr | l1 |", "|---|---|---|", "| a | inf | 0.01235 |", "| b | - | - |"]
    v = np.array([0.0, 1.0, 2.0])
    bins = binning.bin_metrics(frames_with(v), v, bins=2)
    table = report.binned_table(bins, "jaw (rad)")
    assert table.splitlines()[0] == "| jaw (rad) | count | l1 | psnr |"
    assert table.splitlines()[2] == "| [0, 1] | 1 | 0 | 30 |"
    assert table.splitlines()[3] == "| [1, 2] | 2 | 0.15 | 28.5 |"
