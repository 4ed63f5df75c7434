"""Image metrics on a region: L1, PSNR, SSIM and (when available offline) LPIPS.

Images are [H, W, 3] floats in [0, 1] (numpy or torch); the region is a boolean
mask [H, W] (None = whole image), usually the face interior of `regions.py`.
A perfect prediction has PSNR `float('inf')`; `report.py` writes it to JSON as
the string "inf".
"""
from __future__ import annotations

import contextlib
import logging
import math

import numpy as np
from skimage.metrics import structural_similarity

from ..errors import ImavatarError
from . import _inputs

log = logging.getLogger(__name__)

SSIM_WIN_SIZE = 7  # scikit-image's default window


def _prepare(pred, gt, mask, context):
    """Validated float64 pred, gt [H, W, 3] and a non-empty region [H, W]."""
    p = _inputs.image(pred, "pred", context)
    g = _inputs.image(gt, "gt", context)
    _inputs.same_shape(p, g, ("pred", "gt"), context)
    m = _inputs.region(mask, p.shape[:2], context)
    return p, g, m


def l1(pred, gt, mask=None, *, context: str | None = None) -> float:
    """Mean absolute error over the region's pixels and the 3 channels.

    pred, gt: [H, W, 3] in [0, 1]; mask: bool [H, W] or None.
    """
    p, g, m = _prepare(pred, gt, mask, context)
    return float(np.abs(p[m] - g[m]).mean())


def mse(pred, gt, mask=None, *, context: str | None = None) -> float:
    """Mean squared error over the region's pixels and channels."""
    p, g, m = _prepare(pred, gt, mask, context)
    return float(((p[m] - g[m]) ** 2).mean())


def psnr(pred, gt, mask=None, *, context: str | None = None) -> float:
    """Peak signal-to-noise ratio in dB for a data range of 1; inf when pred == gt on the region."""
    err = mse(pred, gt, mask, context=context)
    return math.inf if err == 0.0 else float(-10.0 * math.log10(err))


def ssim(pred, gt, mask=None, *, context: str | None = None) -> float:
    """Mean SSIM (scikit-image, 7x7 uniform window, data range 1) over the region's pixels.

    Choice: the SSIM map is computed on the region's bounding box grown by half a
    window, after setting pred := gt outside the region. Windows that straddle the
    region's border then see identical context in both images, so the score depends
    on the region's pixels only, and the map is averaged over exactly those pixels
    (and the 3 channels). With a full-image mask this is the mean of scikit-image's
    full SSIM map (scikit-image's own mean also drops a 3-pixel border).
    """
    p, g, m = _prepare(pred, gt, mask, context)
    rows, cols = _inputs.bbox(m, margin=SSIM_WIN_SIZE // 2)
    p, g, m = p[rows, cols], g[rows, cols], m[rows, cols]
    if min(m.shape) < SSIM_WIN_SIZE:
        raise ImavatarError(
            f"{_inputs.where(context)}mask: SSIM needs a region area of at least {SSIM_WIN_SIZE}x{SSIM_WIN_SIZE} "
            f"pixels (with its surroundings), got {m.shape[0]}x{m.shape[1]}")
    p = np.where(m[..., None], p, g)
    _, smap = structural_similarity(p, g, win_size=SSIM_WIN_SIZE, channel_axis=-1, data_range=1.0, full=True)
    return float(smap[m].mean())


# --- LPIPS: optional, offline only ---------------------------------------------------------

_lpips_models: dict[str, object] = {}
_lpips_unavailable: dict[str, str] = {}  # net -> why it cannot be used
LPIPS_MARGIN = 8  # context pixels around the region's bounding box, as for SSIM


class _DownloadRefused(RuntimeError):
    pass


@contextlib.contextmanager
def _no_downloads():
    """Make any torch hub / urllib fetch fail at once instead of touching the network.

    torch hub has no offline switch: `load_state_dict_from_url` uses the local cache
    file when present and downloads otherwise, so the download functions themselves
    are replaced while the LPIPS model is built.
    """
    import urllib.request

    import torch.hub

    def refuse(url, *args, **kwargs):
        raise _DownloadRefused(str(getattr(url, "full_url", url)))

    # torch.hub keeps its own reference to urlopen, so both names are replaced
    targets = [(torch.hub, "download_url_to_file"), (torch.hub, "urlopen"), (urllib.request, "urlopen")]
    saved = [(mod, name, getattr(mod, name)) for mod, name in targets if hasattr(mod, name)]
    for mod, name, _ in saved:
        setattr(mod, name, refuse)
    try:
        yield
    finally:
        for mod, name, original in saved:
            setattr(mod, name, original)


def _lpips_model(net: str):
    """The cached LPIPS(net) model, or None after logging once why it is unavailable."""
    if net in _lpips_models:
        return _lpips_models[net]
    if net in _lpips_unavailable:
        return None
    import torch.hub

    reason = None
    try:
        import lpips
    except ImportError:
        reason = "the 'lpips' package is not installed"
    else:
        try:
            with _no_downloads():
                model = lpips.LPIPS(net=net, spatial=True, verbose=False).eval()
        except _DownloadRefused as err:
            reason = (f"the '{net}' backbone weights are not in the local torch hub cache "
                      f"({torch.hub.get_dir()}) and would have to be fetched from {err}")
        except Exception as err:  # a broken install must not stop an evaluation run
            reason = f"building lpips.LPIPS(net='{net}') failed: {type(err).__name__}: {err}"
    if reason is not None:
        _lpips_unavailable[net] = reason
        log.warning("LPIPS is skipped (reported as null): %s. No download is attempted.", reason)
        return None
    for param in model.parameters():
        param.requires_grad_(False)
    _lpips_models[net] = model
    return model


def lpips_unavailable_reason(net: str = "alex") -> str | None:
    """Why lpips_or_none(net=...) returns None, or None when LPIPS works (tries to load it)."""
    _lpips_model(net)
    return _lpips_unavailable.get(net)


def lpips_or_none(pred, gt, mask=None, *, net: str = "alex", device: str = "cpu",
                  context: str | None = None) -> float | None:
    """LPIPS distance averaged over the region, or None when LPIPS is unavailable offline.

    Same region handling as `ssim`: bounding box (+8 px), pred := gt outside, the
    spatial LPIPS map averaged over the region's pixels. Returns None (after a single
    logged warning per backbone) when the `lpips` package or its backbone weights are
    missing locally; never downloads.
    """
    p, g, m = _prepare(pred, gt, mask, context)  # validate before the (possibly absent) model
    model = _lpips_model(net)
    if model is None:
        return None
    import torch

    rows, cols = _inputs.bbox(m, margin=LPIPS_MARGIN)
    p, g, m = p[rows, cols], g[rows, cols], m[rows, cols]
    p = np.where(m[..., None], p, g)

    def as_input(img):  # [h, w, 3] in [0, 1] -> [1, 3, h, w] in [-1, 1]
        return torch.from_numpy(img).float().permute(2, 0, 1)[None].to(device) * 2 - 1

    model.to(device)
    with torch.no_grad():
        dmap = model(as_input(p), as_input(g))  # [1, 1, h, w]
    dmap = dmap.reshape(dmap.shape[-2:]).cpu().numpy()
    if dmap.shape != m.shape:
        raise ImavatarError(f"{_inputs.where(context)}LPIPS returned a map of shape {list(dmap.shape)}, "
                            f"expected {list(m.shape)}")
    return float(dmap[m].mean())


def _reset_lpips_cache() -> None:
    """Forget loaded models and reasons (tests)."""
    _lpips_models.clear()
    _lpips_unavailable.clear()
