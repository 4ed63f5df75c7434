"""FrameDataset (tensors, resizing, caches, extras) and the ray sampler."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from imavatar.data.camera import intrinsics_matrix, project
from imavatar.data.dataset import FrameDataset
from imavatar.data.format import read_sequence
from imavatar.data.images import encode_normals
from imavatar.data.ray_sampling import (all_rays, bbox_pixel_range, sample_pixel_indices, sample_rays,
                                        silhouette_band)
from imavatar.data.splits import load_split
from imavatar.errors import ImavatarError

from data_helpers import S, make_sequence


@pytest.fixture
def seq_dir(tmp_path):
    make_sequence(tmp_path / "seq", n=4)
    return tmp_path / "seq"


def test_item_tensors(seq_dir):
    seq = read_sequence(seq_dir)
    ds = FrameDataset(seq, progress=False)
    assert len(ds) == 4
    item = ds[2]
    assert item["image"].shape == (S, S, 3) and item["image"].dtype == torch.float32
    assert item["mask"].shape == (S, S) and item["mask"].dtype == torch.bool
    assert item["K"].shape == (3, 3) and item["world_mat"].shape == (3, 4)
    assert item["expression"].shape == (50,) and item["pose"].shape == (15,)
    assert item["keypoints"].shape == (68, 2)
    assert int(item["index"]) == 2 and int(item["image_number"]) == 3 and item["sequence"] == "seq"
    np.testing.assert_array_equal(item["expression"].numpy(), seq.frames[2].expression)
    # the image is the file's pixels inside the mask, white outside (as the authors' loader)
    raw = np.asarray(Image.open(seq_dir / "image" / "3.png")) / 255.0
    m = np.asarray(Image.open(seq_dir / "mask" / "3.png")) > 127
    np.testing.assert_allclose(item["image"].numpy()[m], raw[m], atol=1e-6)
    assert (item["image"].numpy()[~m] == 1).all()
    np.testing.assert_array_equal(item["mask"].numpy(), m)
    # bbox in pixels
    np.testing.assert_allclose(item["bbox"].numpy(), (seq.frames[2].bbox + 1) * S / 2, rtol=1e-6)
    assert "normal" not in item and "depth" not in item
    # batches collate with the default collate function
    batch = next(iter(torch.utils.data.DataLoader(ds, batch_size=3)))
    assert batch["image"].shape == (3, S, S, 3) and batch["sequence"] == ["seq"] * 3


def test_resize_intrinsics_and_uncached(seq_dir):
    seq = read_sequence(seq_dir)
    ds = FrameDataset(seq, resolution=8, progress=False)
    item = ds[1]
    assert item["image"].shape == (8, 8, 3) and item["mask"].shape == (8, 8)
    np.testing.assert_allclose(item["K"].numpy(), intrinsics_matrix(torch.from_numpy(seq.intrinsics), 8).numpy())
    assert item["K"][0, 0] == pytest.approx(-2.5 * 8)
    # the centre block of the 16 px mask survives downsampling exactly
    assert item["mask"].numpy()[2:6, 2:6].all() and not item["mask"].numpy()[0].any()
    lazy = FrameDataset(seq, resolution=(8, 8), cache=False, progress=False)
    for key in ("image", "mask", "K", "bbox"):
        assert torch.equal(lazy[1][key], item[key])
    assert lazy._cache is None


def test_auto_cache_follows_the_memory_budget(seq_dir):
    seq = read_sequence(seq_dir)
    ds = FrameDataset(seq, resolution=8, load_extras=False, progress=False)
    assert ds.cache_bytes() == 4 * 8 * 8 * 4  # rgb + mask bytes x frames
    assert ds.cached  # tiny: the default caches
    over = FrameDataset(seq, resolution=8, load_extras=False, progress=False, cache_budget_gb=255 / 2 ** 30)
    assert not over.cached and over._cache is None
    for key in ("image", "mask"):
        assert torch.equal(over[3][key], ds[3][key])
    with pytest.raises(ImavatarError, match="cache must be"):
        FrameDataset(seq, cache="yes", progress=False)


def test_extras_loaded_when_present(seq_dir):
    rng = np.random.default_rng(0)
    (seq_dir / "normal").mkdir()
    (seq_dir / "depth").mkdir()
    normals = {}
    for k in range(1, 5):
        n = rng.normal(size=(S, S, 3))
        n[..., 2] = np.abs(n[..., 2])
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        valid = np.zeros((S, S), bool)
        valid[4:12, 4:12] = True
        normals[k] = (n, valid)
        Image.fromarray(encode_normals(n, valid)).save(seq_dir / "normal" / f"{k}.png")
        np.save(seq_dir / "depth" / f"{k}.npy", np.where(valid, 3.5, 0.0).astype(np.float32))
    ds = FrameDataset(read_sequence(seq_dir, check_images="full"), progress=False)
    item = ds[0]
    n, valid = normals[1]
    np.testing.assert_array_equal(item["normal_mask"].numpy(), valid)
    # 8-bit quantisation: under a degree
    cos = (item["normal"].numpy()[valid] * n[valid]).sum(-1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1.0
    assert (item["normal"].numpy()[~valid] == 0).all()
    np.testing.assert_array_equal(item["depth"].numpy(), np.where(valid, 3.5, 0.0))
    assert FrameDataset(read_sequence(seq_dir), load_extras=False, progress=False)[0].keys().isdisjoint({"normal"})


def test_decode_errors_surface_from_the_dataset(seq_dir):
    seq = read_sequence(seq_dir, check_images="none")
    (seq_dir / "image" / "2.png").write_bytes(b"broken")
    with pytest.raises(ImavatarError, match=r"frame 1 \('./image/2'\): image file .* not a readable image"):
        FrameDataset(seq, progress=False)
    with pytest.raises(ImavatarError, match="resolution must be positive"):
        FrameDataset(seq, resolution=0, progress=False)


def test_ray_sampler_halves_and_values(seq_dir):
    ds = FrameDataset(read_sequence(seq_dir), progress=False)
    item = ds[3]
    g = torch.Generator().manual_seed(0)
    n = 101
    batch = sample_rays(item, n, generator=g)
    assert len(batch) == n and batch.origins.shape == (n, 3) and batch.directions.shape == (n, 3)
    H, W = item["mask"].shape
    r0, r1, c0, c1 = bbox_pixel_range(item["bbox"], H, W)
    second = batch.pixel_index[n // 2:]
    rows, cols = second // W, second % W
    assert ((rows >= r0) & (rows <= r1) & (cols >= c0) & (cols <= c1)).all()
    x0, y0, x1, y1 = item["bbox"].tolist()
    assert ((batch.uv[n // 2:, 0] > x0) & (batch.uv[n // 2:, 0] < x1)).all()
    assert ((batch.uv[n // 2:, 1] > y0) & (batch.uv[n // 2:, 1] < y1)).all()
    # no repeats while there are enough pixels
    assert len(set(batch.pixel_index[:n // 2].tolist())) == n // 2
    flat = item["image"].reshape(-1, 3)
    assert torch.equal(batch.rgb, flat[batch.pixel_index])
    assert torch.equal(batch.mask, item["mask"].reshape(-1)[batch.pixel_index])
    np.testing.assert_allclose(batch.directions.norm(dim=-1).numpy(), 1, atol=1e-6)
    # every ray passes back through its own pixel
    pts = batch.origins + 2.7 * batch.directions
    uv = project(pts[None], item["world_mat"][None], item["K"][None])[0]
    np.testing.assert_allclose(uv.numpy(), batch.uv.numpy(), atol=1e-4)
    # same generator state -> same batch
    again = sample_rays(item, n, generator=torch.Generator().manual_seed(0))
    assert torch.equal(again.pixel_index, batch.pixel_index)


def _band_reference(mask: np.ndarray, radius: int) -> np.ndarray:
    """Slow twin of silhouette_band: a pixel whose window (clipped to the image) holds both values."""
    H, W = mask.shape
    out = np.zeros((H, W), bool)
    for r in range(H):
        for c in range(W):
            window = mask[max(r - radius, 0):r + radius + 1, max(c - radius, 0):c + radius + 1]
            out[r, c] = window.any() and not window.all()
    return out


@pytest.mark.parametrize("radius", [1, 3])
def test_the_silhouette_band_and_the_edge_rays(seq_dir, radius):
    rng = np.random.default_rng(radius)
    mask = np.zeros((23, 31), bool)
    mask[5:17, 8:25] = True
    mask[rng.random(mask.shape) < 0.05] ^= True  # specks: edges inside and out
    mask[18:, :] = True  # the person runs off the bottom of the image: the image's border is no edge
    got = np.zeros(mask.size, bool)
    got[silhouette_band(torch.from_numpy(mask), radius).numpy()] = True
    np.testing.assert_array_equal(got.reshape(mask.shape), _band_reference(mask, radius))
    assert not silhouette_band(torch.ones(6, 6, dtype=torch.bool), 2).numel()  # no edge, no band

    item = FrameDataset(read_sequence(seq_dir), progress=False)[3]
    band = set(silhouette_band(item["mask"], radius).tolist())
    batch = sample_rays(item, 101, torch.Generator().manual_seed(0), edge=30, edge_radius=radius)
    assert len(batch) == 101 and set(batch.pixel_index[-30:].tolist()) <= band
    assert len(set(batch.pixel_index[-30:].tolist())) == 30 <= len(band)  # without repeats while there are enough
    empty = dict(item, mask=torch.zeros_like(item["mask"]))  # no silhouette: every ray the usual way
    assert len(sample_rays(empty, 101, torch.Generator().manual_seed(0), edge=30, edge_radius=radius)) == 101


def test_sampler_small_bbox_and_errors():
    # a bbox holding 4 pixels still gives the requested number of rays (with repeats)
    idx = sample_pixel_indices(8, 8, torch.tensor([2.0, 2.0, 4.0, 4.0]), 20, torch.Generator().manual_seed(1))
    assert len(idx) == 20 and set((idx[10:] // 8).tolist()) <= {2, 3} and set((idx[10:] % 8).tolist()) <= {2, 3}
    with pytest.raises(ImavatarError, match="contains no pixel"):
        sample_pixel_indices(8, 8, torch.tensor([20.0, 20.0, 30.0, 30.0]), 4)
    with pytest.raises(ImavatarError, match="number of rays"):
        sample_pixel_indices(8, 8, torch.tensor([0.0, 0.0, 8.0, 8.0]), 0)


def test_all_rays_row_major(seq_dir):
    split = load_split(seq_dir.parent, ["seq"], subsample=2)
    ds = FrameDataset(split, resolution=(6, 10), progress=False)
    assert len(ds) == 2 and int(ds[1]["image_number"]) == 3
    rays = all_rays(ds[0])
    assert len(rays) == 60
    assert torch.equal(rays.uv[11], torch.tensor([1.5, 1.5]))  # row 1, column 1
    assert torch.equal(rays.rgb.reshape(6, 10, 3), ds[0]["image"])
