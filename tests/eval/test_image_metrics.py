import logging
import math
import sys
import types

import numpy as np
import pytest
import torch
from skimage.metrics import structural_similarity

from imavatar.errors import ImavatarError
from imavatar.eval import image_metrics as im


@pytest.fixture
def img():
    rng = np.random.default_rng(0)
    return rng.uniform(0.2, 0.8, size=(40, 48, 3))


def disk(H, W, cy, cx, r):
    yy, xx = np.mgrid[:H, :W]
    return (yy - cy) ** 2 + (xx - cx) ** 2 <= r * r


def test_identical_images(img):
    assert im.l1(img, img) == 0.0
    assert im.psnr(img, img) == math.inf
    assert im.ssim(img, img) == pytest.approx(1.0)


def test_known_noise_gives_known_psnr(img):
    # every channel off by exactly +-0.1: MSE = 0.01 -> 20 dB, L1 = 0.1
    sign = np.where(np.random.default_rng(1).random(img.shape) < 0.5, -1.0, 1.0)
    pred = img + 0.1 * sign
    assert im.l1(pred, img) == pytest.approx(0.1)
    assert im.psnr(pred, img) == pytest.approx(20.0)
    # a uniform error of 0.01 -> 40 dB
    assert im.psnr(img + 0.01, img) == pytest.approx(40.0)


def test_region_ignores_outside(img):
    mask = disk(40, 48, 20, 24, 10)
    pred = img.copy()
    pred[~mask] = 0.0
    assert im.l1(pred, img, mask) == 0.0
    assert im.psnr(pred, img, mask) == math.inf
    assert im.ssim(pred, img, mask) == pytest.approx(1.0)
    pred[mask] += 0.05
    assert im.l1(pred, img, mask) == pytest.approx(0.05)


def test_torch_and_numpy_agree(img):
    pred = np.clip(img + 0.03 * np.random.default_rng(2).standard_normal(img.shape), 0, 1)
    mask = disk(40, 48, 18, 20, 12)
    for fn in (im.l1, im.psnr, im.ssim):
        a = fn(pred, img, mask)
        b = fn(torch.from_numpy(pred).float(), torch.from_numpy(img).float(), torch.from_numpy(mask))
        assert a == pytest.approx(b, rel=1e-5)


def test_ssim_of_constant_images_is_the_luminance_term():
    a, b = 0.3, 0.5
    c1 = (0.01 * 1.0) ** 2
    gt, pred = np.full((16, 16, 3), a), np.full((16, 16, 3), b)
    assert im.ssim(pred, gt) == pytest.approx((2 * a * b + c1) / (a * a + b * b + c1))


def test_ssim_full_mask_is_mean_of_skimage_map(img):
    pred = np.clip(img + 0.05 * np.random.default_rng(3).standard_normal(img.shape), 0, 1)
    _, smap = structural_similarity(pred, img, channel_axis=-1, data_range=1.0, full=True)
    assert im.ssim(pred, img) == pytest.approx(smap.mean(), rel=1e-12)


def slow_ssim(pred, gt, mask, win=7):
    """Per-pixel SSIM from explicit 7x7 windows (region far from the image border)."""
    c1, c2, h = 0.01 ** 2, 0.03 ** 2, win // 2
    p = np.where(mask[..., None], pred, gt)
    n = win * win
    vals = []
    for r, c in zip(*np.nonzero(mask)):
        x = p[r - h:r + h + 1, c - h:c + h + 1].reshape(n, 3)
        y = gt[r - h:r + h + 1, c - h:c + h + 1].reshape(n, 3)
        ux, uy = x.mean(0), y.mean(0)
        vx, vy = x.var(0, ddof=1), y.var(0, ddof=1)
        vxy = ((x - ux) * (y - uy)).sum(0) / (n - 1)
        vals.append(((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux ** 2 + uy ** 2 + c1) * (vx + vy + c2)))
    return float(np.mean(vals))


def test_ssim_matches_explicit_window_reference(img):
    pred = np.clip(img + 0.08 * np.random.default_rng(4).standard_normal(img.shape), 0, 1)
    mask = disk(40, 48, 20, 22, 6)
    assert im.ssim(pred, img, mask) == pytest.approx(slow_ssim(pred, img, mask), rel=1e-9)
    # what lies outside the region does not matter
    other = pred.copy()
    other[~mask] = np.random.default_rng(5).random(((~mask).sum(), 3))
    assert im.ssim(other, img, mask) == pytest.approx(im.ssim(pred, img, mask), rel=1e-12)


@pytest.mark.parametrize("make, match", [
    (lambda a: (a[:, :-1], a, None), "differ in shape"),
    (lambda a: (a[..., :2], a[..., :2], None), r"\[H, W, 3\]"),
    (lambda a: (a * 255, a, None), r"values in \[0, 1\]"),
    (lambda a: (np.where(a > 0.5, np.nan, a), a, None), "NaN"),
    (lambda a: (a, a, np.ones((3, 3), bool)), "mask: expected shape"),
    (lambda a: (a, a, np.zeros(a.shape[:2], bool)), "region is empty"),
    (lambda a: (a, a, np.full(a.shape[:2], 0.5)), "boolean"),
    (lambda a: ((a * 255).astype(np.uint8), a, None), "float image"),
])
def test_bad_inputs(img, make, match):
    pred, gt, mask = make(img)
    for fn in (im.l1, im.psnr, im.ssim):
        with pytest.raises(ImavatarError, match=match):
            fn(pred, gt, mask)


def test_error_names_context(img):
    with pytest.raises(ImavatarError, match="^frame 7: mask"):
        im.l1(img, img, np.zeros(img.shape[:2], bool), context="frame 7")


def test_ssim_refuses_tiny_image():
    a = np.full((5, 5, 3), 0.5)
    with pytest.raises(ImavatarError, match="at least 7x7"):
        im.ssim(a, a)


def test_psnr_inf_for_float32_exact_match(img):
    x = img.astype(np.float32)
    assert im.psnr(x, x.copy(), np.ones(img.shape[:2], bool)) == math.inf


# --- LPIPS -------------------------------------------------------------------------------

@pytest.fixture
def fresh_lpips(monkeypatch, tmp_path):
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))
    im._reset_lpips_cache()
    yield
    im._reset_lpips_cache()


def test_lpips_missing_package_returns_none_once(img, fresh_lpips, monkeypatch, caplog):
    monkeypatch.setitem(sys.modules, "lpips", None)  # import lpips -> ImportError
    with caplog.at_level(logging.WARNING, logger="imavatar.eval.image_metrics"):
        assert im.lpips_or_none(img, img) is None
        assert im.lpips_or_none(img, img) is None
    msgs = [r.getMessage() for r in caplog.records if "LPIPS" in r.getMessage()]
    assert len(msgs) == 1 and "not installed" in msgs[0]
    assert "not installed" in im.lpips_unavailable_reason()


def test_lpips_never_downloads(img, fresh_lpips, monkeypatch, tmp_path):
    fake = types.ModuleType("lpips")

    class LPIPS(torch.nn.Module):
        def __init__(self, net="alex", spatial=False, verbose=True):
            super().__init__()
            # what torchvision does for a pretrained backbone that is not cached yet
            torch.hub.load_state_dict_from_url("https://download.invalid/alexnet-owt.pth")

    fake.LPIPS = LPIPS
    monkeypatch.setitem(sys.modules, "lpips", fake)
    assert im.lpips_or_none(img, img) is None
    reason = im.lpips_unavailable_reason()
    assert "backbone weights are not in the local torch hub cache" in reason
    assert "download.invalid" in reason
    assert not (tmp_path / "torch_home" / "hub" / "checkpoints" / "alexnet-owt.pth").exists()
    # the real download functions are back in place
    import urllib.request
    assert urllib.request.urlopen.__name__ == "urlopen"
    assert torch.hub.download_url_to_file.__name__ == "download_url_to_file"
    assert torch.hub.urlopen is urllib.request.urlopen


def test_lpips_region_plumbing_with_local_model(img, fresh_lpips, monkeypatch):
    fake = types.ModuleType("lpips")

    class LPIPS(torch.nn.Module):  # stands in for a locally available network: per-pixel |a - b|
        def __init__(self, net="alex", spatial=False, verbose=True):
            super().__init__()
            assert spatial
            self.scale = torch.nn.Parameter(torch.ones(()))

        def forward(self, a, b):
            assert a.min() >= -1 and a.max() <= 1 and a.shape[:2] == (1, 3)
            return self.scale * (a - b).abs().mean(1, keepdim=True)

    fake.LPIPS = LPIPS
    monkeypatch.setitem(sys.modules, "lpips", fake)
    mask = disk(40, 48, 20, 24, 9)
    pred = np.clip(img + 0.1 * np.random.default_rng(6).standard_normal(img.shape), 0, 1)
    # inputs scaled to [-1, 1] double the per-pixel difference
    assert im.lpips_or_none(pred, img, mask) == pytest.approx(2 * im.l1(pred, img, mask), rel=1e-5)
    assert im.lpips_unavailable_reason() is None
