"""Semantic classes of a frame's pixels: what part of the person each pixel shows.

    <sequence>/semantic/<k>.png   8-bit single channel, one label per pixel (optional)

The files hold the label ids of the face parser the authors ran (face-parsing.PyTorch, the 19
CelebAMask-HQ classes), so their data and ours read alike. Readers map them to the few classes
the training priors tell apart (CLASSES); writers (`imavatar synth`, `imavatar preprocess`) write
each class as one representative parser id (WRITE_IDS).

Why the classes matter: the morphable template only covers skin. The FLAME distance term and the
template's E/P/W pseudo ground truth act on skin (and the eyes and mouth, which the template has);
hair moves rigidly with the head, clothing with the neck's parent, and nothing pulls either onto
the template (models/semantic_priors.py).
"""
from __future__ import annotations

import numpy as np
from scipy.ndimage import maximum_filter, minimum_filter

from ..errors import ImavatarError

FOLDER = "semantic"
SUFFIX = ".png"

# our classes, in label order (the value a dataset item's "semantic" map holds)
CLASSES = ("background", "skin", "eyes", "mouth", "hair", "cloth", "other")
BACKGROUND, SKIN, EYES, MOUTH, HAIR, CLOTH, OTHER = range(len(CLASSES))
FOREGROUND = CLASSES[1:]
BEYOND = (HAIR, CLOTH, OTHER)  # what the morphable template does not cover

# face-parsing.PyTorch / CelebAMask-HQ ids -> our classes (the authors' load_semantic merges the same way:
# skin, nose, ears and neck are skin; brows and lips, which the template also has, are skin here too)
PARSER_NAMES = ("background", "skin", "l_brow", "r_brow", "l_eye", "r_eye", "eye_g", "l_ear", "r_ear", "ear_r",
                "nose", "mouth", "u_lip", "l_lip", "neck", "neck_l", "cloth", "hair", "hat")
_PARSER_TO_CLASS = {0: BACKGROUND, 1: SKIN, 2: SKIN, 3: SKIN, 4: EYES, 5: EYES, 6: OTHER, 7: SKIN, 8: SKIN,
                    9: OTHER, 10: SKIN, 11: MOUTH, 12: SKIN, 13: SKIN, 14: SKIN, 15: CLOTH, 16: CLOTH, 17: HAIR,
                    18: OTHER}
PARSER_TO_CLASS = np.array([_PARSER_TO_CLASS[i] for i in range(len(PARSER_NAMES))], dtype=np.uint8)  # [19]
WRITE_IDS = np.array([0, 1, 4, 11, 17, 16, 18], dtype=np.uint8)  # [7] our class -> the parser id written

# preview colours, one per class (background white)
PALETTE = np.array([[255, 255, 255], [230, 170, 140], [40, 90, 230], [200, 30, 60], [110, 70, 30],
                    [40, 170, 90], [150, 150, 150]], dtype=np.uint8)  # [7, 3]


def from_parser_ids(ids: np.ndarray, where: str = "semantic map") -> np.ndarray:
    """Parser label ids [H, W] (any integer dtype) -> our classes [H, W] uint8; unknown ids are an error."""
    ids = np.asarray(ids)
    if ids.ndim != 2:
        raise ImavatarError(f"{where}: expected a single-channel label image, got shape {ids.shape}")
    bad = (ids < 0) | (ids >= len(PARSER_NAMES))
    if bad.any():
        raise ImavatarError(f"{where}: label {int(ids[bad][0])} is not a face-parser class id "
                            f"(expected 0-{len(PARSER_NAMES) - 1})")
    return PARSER_TO_CLASS[ids.astype(np.int64)]


def to_parser_ids(classes: np.ndarray) -> np.ndarray:
    """Our classes [H, W] -> the parser ids [H, W] uint8 a semantic/<k>.png stores."""
    classes = np.asarray(classes)
    if classes.size and (classes.min() < 0 or classes.max() >= len(CLASSES)):
        raise ImavatarError(f"semantic map: class {int(classes.max())} out of range 0-{len(CLASSES) - 1}")
    return WRITE_IDS[classes.astype(np.int64)]


def read_semantic(path, where: str) -> np.ndarray:
    """semantic/<k>.png -> our classes [H, W] uint8. RGB files (a colour preview saved by mistake) are refused."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            if img.mode not in ("L", "P", "I", "I;16"):
                raise ImavatarError(f"{where}: semantic map {path} is a {img.mode} image; expected one channel of "
                                    f"face-parser label ids (0-18)")
            ids = np.array(img)
    except FileNotFoundError:
        raise ImavatarError(f"{where}: semantic map {path} is missing (the sequence has a {FOLDER}/ folder, so "
                            f"every frame needs one)") from None
    except OSError as err:
        raise ImavatarError(f"{where}: cannot read semantic map {path} ({err})") from None
    return from_parser_ids(ids, f"{where}: {path}")


def write_semantic(path, classes: np.ndarray) -> None:
    """Our classes [H, W] -> semantic/<k>.png (parser ids, single channel)."""
    from PIL import Image
    from pathlib import Path

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(to_parser_ids(classes), mode="L").save(path)


def colorize(classes: np.ndarray) -> np.ndarray:
    """Our classes [H, W] -> a preview image [H, W, 3] uint8 (PALETTE)."""
    return PALETTE[np.clip(np.asarray(classes).astype(np.int64), 0, len(CLASSES) - 1)]


def class_fractions(classes: np.ndarray) -> dict:
    """Share of the foreground each class covers (a dataset summary)."""
    classes = np.asarray(classes)
    fg = classes != BACKGROUND
    n = max(int(fg.sum()), 1)
    return {name: float((classes == k).sum()) / n for k, name in enumerate(CLASSES) if k != BACKGROUND}


def beyond_band(classes: np.ndarray, radius: int) -> np.ndarray:
    """Background pixels [H, W] bool within `radius` pixels (a square window) of a class BEYOND the template.
    classes: [H, W] our classes. Where the surface shows there, the mask term can weigh it like the hair and
    clothing it borders (--mask-beyond-band), so what grows beyond the template is pushed in as hard as it is
    pulled out."""
    classes = np.asarray(classes)
    beyond = np.isin(classes, BEYOND)
    if radius < 1 or not beyond.any():
        return np.zeros(classes.shape, dtype=bool)
    return maximum_filter(beyond, size=2 * int(radius) + 1, mode="constant") & (classes == BACKGROUND)


def mask_concavities(mask: np.ndarray, radius: int) -> np.ndarray:
    """Background pixels [H, W] bool that the person's mask's closing by a (2 radius + 1)-square fills: the
    concave gaps of the silhouette narrower than about 2 radius, such as between hair and shoulders, and holes.
    mask: [H, W] bool. Beyond the image's edge counts as foreground in the erosion, so a body the frame cuts is
    not opened up at the border. Where the surface shows in these gaps, --mask-gap weighs it like hair."""
    mask = np.asarray(mask, dtype=bool)
    if radius < 1 or not mask.any():
        return np.zeros(mask.shape, dtype=bool)
    size = 2 * int(radius) + 1
    closed = minimum_filter(maximum_filter(mask, size=size, mode="constant", cval=False), size=size,
                            mode="constant", cval=True)
    return closed & ~mask
