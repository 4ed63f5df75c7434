"""Semantic class maps: the face parser's ids and ours, the files, the dataset and ray batches carrying them."""
from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from PIL import Image

from imavatar.data import semantics as sem
from imavatar.data.dataset import FrameDataset
from imavatar.data.format import read_sequence
from imavatar.data.ray_sampling import sample_rays
from imavatar.errors import ImavatarError


def test_parser_ids_merge_as_the_authors_do():
    # the authors' load_semantic: skin, nose, ears, neck -> skin; eyes; mouth; hair (+ earrings); cloth (+ necklace)
    names = dict(zip(sem.PARSER_NAMES, sem.PARSER_TO_CLASS))
    for name in ("skin", "nose", "l_ear", "r_ear", "neck", "l_brow", "u_lip", "l_lip"):
        assert names[name] == sem.SKIN
    assert names["l_eye"] == names["r_eye"] == sem.EYES and names["mouth"] == sem.MOUTH
    assert names["hair"] == sem.HAIR and names["cloth"] == names["neck_l"] == sem.CLOTH
    assert names["background"] == sem.BACKGROUND and names["hat"] == names["eye_g"] == sem.OTHER


def test_written_ids_read_back_as_the_same_classes(tmp_path):
    classes = np.arange(len(sem.CLASSES), dtype=np.uint8).repeat(3).reshape(3, 7)
    sem.write_semantic(tmp_path / "semantic" / "1.png", classes)
    ids = np.array(Image.open(tmp_path / "semantic" / "1.png"))
    assert ids.dtype == np.uint8 and ids.ndim == 2 and ids.max() <= 18  # what the authors' parser writes
    np.testing.assert_array_equal(sem.read_semantic(tmp_path / "semantic" / "1.png", "frame 1"), classes)


@pytest.mark.parametrize("bad, message", [
    (lambda p: Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(p), "RGB image"),
    (lambda p: Image.fromarray(np.full((4, 4), 40, np.uint8)).save(p), "label 40"),
    (lambda p: p.write_bytes(b"not a png"), "cannot read"),
])
def test_bad_semantic_files_fail_in_one_line(tmp_path, bad, message):
    path = tmp_path / "1.png"
    bad(path)
    with pytest.raises(ImavatarError, match=message) as err:
        sem.read_semantic(path, "frame 1 of seq")
    assert "frame 1 of seq" in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ImavatarError, match="missing"):
        sem.read_semantic(tmp_path / "2.png", "frame 2")


def test_colorize_and_fractions():
    classes = np.array([[sem.BACKGROUND, sem.SKIN], [sem.HAIR, sem.HAIR]])
    assert sem.colorize(classes).shape == (2, 2, 3)
    np.testing.assert_array_equal(sem.colorize(classes)[1, 0], sem.PALETTE[sem.HAIR])
    f = sem.class_fractions(classes)
    assert f["hair"] == pytest.approx(2 / 3) and f["skin"] == pytest.approx(1 / 3) and "background" not in f


@pytest.mark.gl
def test_dataset_and_rays_carry_the_classes(tiny_dataset, tmp_path):
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset, data)
    seq = read_sequence(data / "train")
    assert seq.has_folder("semantic")  # the synthetic generator writes the true classes
    ds = FrameDataset(seq, load_extras=False, progress=False)
    item = ds[0]
    assert item["semantic"].dtype == torch.uint8 and item["semantic"].shape == item["mask"].shape
    # the classes' foreground is the silhouette, and the head shows skin and eyes
    np.testing.assert_array_equal((item["semantic"] != sem.BACKGROUND).numpy(), item["mask"].numpy())
    assert {sem.SKIN}.issubset(set(item["semantic"].unique().tolist()))
    rays = sample_rays(item, 64, torch.Generator().manual_seed(0))
    assert rays.extras["semantic"].shape == (64,)
    np.testing.assert_array_equal(rays.extras["semantic"].numpy(),
                                  item["semantic"].reshape(-1)[rays.pixel_index].numpy())
    # resized datasets keep labels whole (nearest), and a dataset without the folder has none
    small = FrameDataset(seq, resolution=8, load_extras=False, progress=False)[0]["semantic"]
    assert set(small.unique().tolist()) <= set(range(len(sem.CLASSES)))
    assert "semantic" not in FrameDataset(seq, load_semantic=False, progress=False)[0]
    shutil.rmtree(data / "train" / "semantic")
    assert "semantic" not in FrameDataset(read_sequence(data / "train"), progress=False)[0]


def test_beyond_band_is_the_background_within_the_radius_of_hair_or_clothing():
    rng = np.random.default_rng(0)
    classes = rng.choice([sem.BACKGROUND] * 6 + [sem.SKIN, sem.HAIR, sem.CLOTH, sem.OTHER], size=(23, 17))
    classes[:, :8] = np.where(classes[:, :8] == sem.SKIN, sem.SKIN, sem.BACKGROUND)  # room for wide bands
    for radius in (0, 1, 3, 5):
        band = sem.beyond_band(classes, radius)
        expect = np.zeros_like(band)  # the slow reference: a square window round every background pixel
        for y, x in zip(*np.nonzero(classes == sem.BACKGROUND)):
            window = classes[max(y - radius, 0):y + radius + 1, max(x - radius, 0):x + radius + 1]
            expect[y, x] = radius > 0 and np.isin(window, sem.BEYOND).any()
        np.testing.assert_array_equal(band, expect)
        assert band.any() == (radius > 0)
    assert not sem.beyond_band(np.full((4, 4), sem.SKIN), 2).any()  # skin alone borders nothing beyond


def _closing_reference(mask: np.ndarray, radius: int) -> np.ndarray:
    """Slow closing: dilate, then erode with everything beyond the image counted as foreground."""
    H, W = mask.shape
    grown = np.zeros_like(mask)
    for y in range(H):
        for x in range(W):
            grown[y, x] = mask[max(y - radius, 0):y + radius + 1, max(x - radius, 0):x + radius + 1].any()
    closed = np.zeros_like(mask)
    for y in range(H):
        for x in range(W):
            inside = [grown[j, i] for j in range(y - radius, y + radius + 1) for i in range(x - radius, x + radius + 1)
                      if 0 <= j < H and 0 <= i < W]
            closed[y, x] = all(inside)
    return closed


def test_mask_concavities_are_what_the_closing_fills():
    rng = np.random.default_rng(1)
    for radius in (1, 2, 4):
        mask = rng.random((19, 23)) < 0.55
        mask[:, :5] = False  # some plain background beside it
        gap = sem.mask_concavities(mask, radius)
        np.testing.assert_array_equal(gap, _closing_reference(mask, radius) & ~mask)
    # the gap between two shoulders of hair over a torso the frame's bottom edge cuts: filled up to their tops
    person = np.zeros((20, 20), dtype=bool)
    person[5:15, 3:7] = person[5:15, 10:14] = person[12:, 3:14] = True
    gap = sem.mask_concavities(person, 2)
    expect = np.zeros_like(gap)
    expect[5:12, 7:10] = True
    np.testing.assert_array_equal(gap, expect)  # nothing opened at the image's edge, nothing outside the U
    assert not sem.mask_concavities(person, 1).any()  # a 3 px gap stays open at radius 1 (a 3 px square)
    assert not sem.mask_concavities(person, 0).any() and not sem.mask_concavities(np.zeros((4, 4), bool), 3).any()
