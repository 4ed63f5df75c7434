"""Silhouette IoU, metrics per semantic class and the template-only floor beside a checkpoint's figures."""
from __future__ import annotations

import json
import math
import shutil

import numpy as np
import pytest
import torch
from PIL import Image

from imavatar.cli import main
from imavatar.commands.eval import figure_rows, versus
from imavatar.data import semantics as sem
from imavatar.data.locate import open_split
from imavatar.errors import ImavatarError
from imavatar.eval.binning import mean_metrics
from imavatar.eval.evaluate import FramePrediction, class_summary, frame_metrics
from imavatar.eval.regions import class_regions, silhouette_iou
from imavatar.eval.report import text_table
from imavatar.eval.template import evaluate_template
from imavatar.morphable.subject import resolve_subject

H = W = 32


def _item(mask: np.ndarray, semantic: np.ndarray | None = None) -> dict:
    """A frame's ground truth: a smooth image on the mask (white outside), normals facing the camera, 68 keypoints
    on a circle around the image centre (the face interior)."""
    rows, cols = np.mgrid[0:H, 0:W]
    image = np.stack([0.3 + 0.01 * rows, 0.2 + 0.01 * cols, np.full((H, W), 0.5)], -1)  # [H, W, 3] in [0.2, 0.8]
    image = np.where(mask[..., None], image, 1.0)
    normal = np.where(mask[..., None], np.array([0.0, 0.0, 1.0]), 0.0)
    t = np.linspace(0, 2 * np.pi, 68, endpoint=False)
    item = {"image": torch.tensor(image, dtype=torch.float32), "mask": torch.tensor(mask),
            "keypoints": torch.tensor(np.stack([0.5 * np.cos(t), 0.5 * np.sin(t)], -1), dtype=torch.float32),
            "normal": torch.tensor(normal, dtype=torch.float32), "normal_mask": torch.tensor(mask)}
    if semantic is not None:
        item["semantic"] = torch.tensor(semantic, dtype=torch.uint8)
    return item


def _block(r0: int, r1: int, c0: int, c1: int) -> np.ndarray:
    m = np.zeros((H, W), bool)
    m[r0:r1, c0:c1] = True
    return m


def _prediction(item: dict, mask: np.ndarray) -> FramePrediction:
    return FramePrediction(rgb=item["image"].numpy().copy(), normal=item["normal"].numpy().copy(), mask=mask,
                           keypoints=None)


def test_a_mask_shifted_by_k_columns_has_the_iou_of_the_overlap():
    gt = _block(6, 26, 6, 16)  # 20 rows x 10 columns
    item = _item(gt)
    for k in (0, 3, 10):
        row = frame_metrics(_prediction(item, np.roll(gt, k, axis=1)), item, "frame 0", None)
        assert row["silhouette_iou"] == pytest.approx((10 - k) / (10 + k))  # 20 (10 - k) over 20 (10 + k)
    assert silhouette_iou(np.zeros((H, W), bool), gt) == 0.0
    assert silhouette_iou(np.zeros((2, 2), bool), np.zeros((2, 2), bool)) is None  # nothing to overlap


def test_per_class_psnr_and_normal_error_against_a_hand_computed_answer():
    mask = _block(4, 28, 4, 28)
    semantic = np.where(mask, sem.SKIN, sem.BACKGROUND).astype(np.uint8)
    semantic[4:10] = np.where(mask[4:10], sem.HAIR, 0)  # 6 x 24 = 144 hair pixels
    semantic[26:28, 10:20] = sem.CLOTH  # 20 pixels: just enough to count
    semantic[15:17, 8:11] = sem.EYES  # 6 pixels: too few
    semantic[0, 0] = sem.MOUTH  # outside the GT mask: not the person
    item = _item(mask, semantic)
    pred = _prediction(item, mask & ~_block(26, 28, 0, W))  # no surface on the cloth rows
    hair = semantic == sem.HAIR
    pred.rgb[hair] -= 0.1  # 0.1 off in every channel: MSE 0.01, PSNR 20 dB
    tilt = np.radians(30.0)
    pred.normal[hair] = [0.0, np.sin(tilt), np.cos(tilt)]
    row = frame_metrics(pred, item, "frame 0", None)
    assert row["class_hair_psnr"] == pytest.approx(20.0) and row["class_hair_pixels"] == 144
    assert row["class_skin_psnr"] == math.inf and row["class_skin_pixels"] == 24 * 24 - 144 - 20 - 6
    assert row["class_hair_normal_error_deg"] == pytest.approx(30.0) and row["class_skin_normal_error_deg"] < 1e-6
    assert row["class_cloth_pixels"] == 20 and row["class_cloth_normal_error_deg"] is None  # the model has no surface
    assert not any(k.startswith(("class_eyes", "class_mouth")) for k in row)
    assert row["mask_psnr"] == pytest.approx(-10 * np.log10(0.01 * 144 / (24 * 24)))  # the classes add up


def test_without_a_semantic_map_a_frame_has_no_class_metrics():
    mask = _block(4, 28, 4, 28)
    item = _item(mask)
    row = frame_metrics(_prediction(item, mask), item, "frame 0", None)
    assert row["silhouette_iou"] == 1.0 and not any(k.startswith("class_") for k in row)


def test_the_class_summary_averages_over_the_frames_showing_each_class():
    rows = [{"class_skin_pixels": 300, "class_skin_psnr": 20.0, "class_skin_normal_error_deg": 4.0},
            {"class_skin_pixels": 200, "class_skin_psnr": 30.0, "class_skin_normal_error_deg": None,
             "class_hair_pixels": 50, "class_hair_psnr": 25.0, "class_hair_normal_error_deg": 10.0}]
    classes = class_summary(rows, mean_metrics(rows))
    assert list(classes) == list(sem.FOREGROUND)
    assert classes["skin"] == {"psnr": 25.0, "normal_error_deg": 4.0, "frames": 2}
    assert classes["hair"] == {"psnr": 25.0, "normal_error_deg": 10.0, "frames": 1}
    assert classes["eyes"] == {"psnr": None, "normal_error_deg": None, "frames": 0}


@pytest.mark.parametrize("semantic, message", [
    (np.full((H, W), 9, np.uint8), "semantic map: class 9 out of range 0-6"),
    (np.zeros((H, W + 1), np.uint8), "semantic map: expected integer classes of shape [32, 32]"),
    (np.zeros((H, W), np.float32), "semantic map: expected integer classes"),
])
def test_a_bad_semantic_map_is_one_line(semantic, message):
    with pytest.raises(ImavatarError, match=message.replace("[", r"\[").replace("]", r"\]")) as err:
        class_regions(semantic, np.ones((H, W), bool), 20, context="frame 3")
    assert str(err.value).startswith("frame 3: ") and len(str(err.value).splitlines()) == 1


def test_masks_of_different_shapes_are_one_line():
    with pytest.raises(ImavatarError, match=r"pred mask: expected a mask of shape \[32, 32\], got \[16, 16\]"):
        silhouette_iou(np.zeros((16, 16), bool), np.zeros((H, W), bool))


def test_figures_beside_the_floor_compare_scores_by_difference_and_errors_by_ratio():
    assert versus(25.0, 20.0, "-") == "+5" and versus(0.5, 0.75, "-") == "-0.25"
    assert versus(2.0, 8.0, "/") == "x0.25"
    assert versus(math.inf, math.inf, "-") is None and versus(1.0, 0.0, "/") is None and versus(None, 1.0, "-") is None
    metrics = {"face": {"psnr": 24.0, "ssim": 0.9}, "mask": {"psnr": 20.0, "ssim": 0.8}, "silhouette_iou": 0.95,
               "normal_error_deg": 6.0, "chamfer": None,
               "classes": {"skin": {"psnr": 26.0, "normal_error_deg": 5.0, "frames": 3},
                           "hair": {"psnr": None, "normal_error_deg": None, "frames": 0}}}
    floor = dict(metrics, face={"psnr": 21.0, "ssim": 0.85}, normal_error_deg=12.0,
                 classes={"skin": {"psnr": 23.5, "normal_error_deg": 10.0, "frames": 3}})
    rows = {r["metric"]: r for r in figure_rows(metrics, floor)}
    assert rows["face PSNR (dB)"] == {"metric": "face PSNR (dB)", "avatar": 24.0, "floor": 21.0, "vs floor": "+3"}
    assert rows["normal error (deg)"]["vs floor"] == "x0.5" and rows["skin normal error (deg)"]["vs floor"] == "x0.5"
    assert rows["skin PSNR (dB)"]["vs floor"] == "+2.5"
    assert "chamfer" not in rows and not any(k.startswith("hair") for k in rows)  # neither has a value


def test_the_printed_table_aligns_its_columns():
    text = text_table([{"metric": "face PSNR (dB)", "avatar": 24.0, "vs floor": "+3"},
                       {"metric": "chamfer", "avatar": None, "vs floor": "x0.5"}])
    assert text.splitlines() == ["metric          avatar  vs floor",
                                 "face PSNR (dB)      24        +3",
                                 "chamfer              -      x0.5"]


# ------------------------------------------------------------------ on a dataset (the template renders: gl)

def _sequences(root):
    return [seq for split in ("train", "test") for seq in open_split(root, split).sequences]


@pytest.fixture(scope="module")
def semantic_dataset(tiny_dataset, tmp_path_factory):
    """tiny_dataset with semantic/ maps of its own: the top third of each mask hair, the rest skin."""
    root = tmp_path_factory.mktemp("semantic_data") / "data"
    shutil.copytree(tiny_dataset, root)
    for seq in _sequences(root):
        for i in range(len(seq)):
            mask = np.array(Image.open(seq.mask_path(i)).convert("L")) > 127
            rows = np.nonzero(mask.any(1))[0]
            classes = np.where(mask, sem.SKIN, sem.BACKGROUND).astype(np.uint8)
            top = rows[0] + (rows[-1] - rows[0]) // 3
            classes[:top][mask[:top]] = sem.HAIR
            sem.write_semantic(seq.extra_path(i, sem.FOLDER, sem.SUFFIX), classes)
    return root


@pytest.fixture(scope="module")
def plain_dataset(tiny_dataset, tmp_path_factory):
    """tiny_dataset without semantic/ folders (as data written before them, or preprocessed without a parser)."""
    root = tmp_path_factory.mktemp("plain_data") / "data"
    shutil.copytree(tiny_dataset, root)
    for seq in _sequences(root):
        shutil.rmtree(seq.root / sem.FOLDER, ignore_errors=True)
    return root


@pytest.fixture(scope="module")
def untrained_checkpoint(tmp_path_factory):
    """A cpu-preset avatar of builtin:0 as `imavatar train` saves one, before any step: its figures differ
    from the floor's, which is all the floor's path needs."""
    from imavatar.methods import build_avatar
    from imavatar.render.config import TracerConfig
    from imavatar.train.checkpoint import save_checkpoint

    spec = resolve_subject("builtin:0")
    torch.manual_seed(0)
    avatar = build_avatar(spec, "cpu")
    state = {"head": spec.to_arrays(), "fields": avatar.config.to_dict(), "model": avatar.state_dict(),
             "tracer": TracerConfig(mesh_resolution=24).to_dict(), "step": 0, "config": {"resolution": 32}}
    return save_checkpoint(tmp_path_factory.mktemp("run") / "ckpt.pt", state)


@pytest.mark.gl
def test_a_dataset_with_semantic_maps_reports_its_classes(semantic_dataset):
    m = evaluate_template(resolve_subject("builtin:0"), semantic_dataset, "test", progress=False)
    assert m["silhouette_iou"] > 0.99  # the head on its own renders
    assert m["classes"]["skin"]["frames"] == m["classes"]["hair"]["frames"] == m["frames"] == 4
    assert m["classes"]["skin"]["psnr"] > 45 and m["classes"]["hair"]["normal_error_deg"] < 0.5
    assert m["classes"]["eyes"] == {"psnr": None, "normal_error_deg": None, "frames": 0}
    assert all(r["class_hair_pixels"] >= 20 for r in m["per_frame"])


@pytest.mark.gl
def test_a_dataset_without_semantic_maps_has_no_classes(plain_dataset):
    m = evaluate_template(resolve_subject("builtin:0"), plain_dataset, "test", max_frames=2, progress=False)
    assert m["classes"] == {} and m["silhouette_iou"] > 0.99
    assert not any(k.startswith("class_") for r in m["per_frame"] for k in r)


@pytest.mark.gl
def test_eval_with_floor_scores_the_checkpoints_head_on_the_same_frames(semantic_dataset, untrained_checkpoint,
                                                                        tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["eval", str(untrained_checkpoint), "--data", str(semantic_dataset), "--out", str(out), "--floor",
                 "--max-frames", "2", "--mesh-res", "16", "--quiet"]) == 0
    printed = capsys.readouterr().out
    metrics = json.loads(out.read_text())
    floor = metrics["floor"]
    alone = evaluate_template(resolve_subject("builtin:0"), semantic_dataset, "test", 32, max_frames=2, progress=False)
    assert [r["frame"] for r in floor["per_frame"]] == [r["frame"] for r in metrics["per_frame"]]
    assert floor["face"]["psnr"] == pytest.approx(alone["face"]["psnr"])
    assert floor["classes"]["hair"]["psnr"] == pytest.approx(alone["classes"]["hair"]["psnr"])
    assert set(floor) == set(alone) and set(metrics) >= set(alone)  # the floor has the avatar's structure
    assert metrics["silhouette_iou"] < floor["silhouette_iou"]  # an untrained avatar is below the floor
    for label in ("face PSNR (dB)", "mask SSIM", "silhouette IoU", "normal error (deg)", "chamfer",
                  "skin PSNR (dB)", "hair normal error (deg)"):
        assert label in printed
    assert "beside the template-only floor" in printed and "vs floor" in printed
    assert "beside the template-only floor" in out.with_suffix(".md").read_text()


@pytest.mark.gl
def test_eval_without_floor_prints_the_silhouette_and_the_classes(semantic_dataset, tmp_path, capsys):
    out = tmp_path / "m.json"
    assert main(["eval", "builtin:0", "--data", str(semantic_dataset), "--out", str(out), "--max-frames", "1",
                 "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "silhouette IoU 1" in printed and "by class: skin PSNR" in printed and "hair PSNR" in printed
    assert "floor" not in json.loads(out.read_text())
    assert "## by semantic class" in out.with_suffix(".md").read_text()


def test_a_floor_asked_of_a_head_is_one_line(tiny_dataset, tmp_path, capsys):
    assert main(["eval", "builtin:0", "--data", str(tiny_dataset), "--out", str(tmp_path / "m.json"), "--floor",
                 "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--floor: builtin:0 is a head, the floor itself" in err and len(err.splitlines()) == 1
