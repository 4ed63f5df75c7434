"""A photograph's colours on a synthetic subject (`imavatar synth --texture photo`): skin that looks like skin.

The portrait goes through the path of `imavatar preprocess`: the face mesh finds its landmarks and the
person mask, the semantic map splits the person into face, hair and cloth, and the tracker fits the
subject's own head (its shape fixed) to the 68 (+2) points: expression, jaw, eyes, neck and the camera's
translation. The fitted head, subdivided once more than the subject (data/albedo.py), is projected into
the photo: a vertex takes the photo's colour where it is visible there (depth test against the head's own
render), faces the camera, falls inside the person and on a pixel of its own class group (the head's
vertices: the face or the hair; clothing: clothing). The photo's colour fades out over a few edges towards the vertices it does not
reach, which keep their procedural colours moved to the photo's colour statistics of their class (the
sides and back of the head, under the chin, a volume subject's hair and torso).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ..data import images as io
from ..data import semantics as sem
from ..data.albedo import DenseAlbedo
from ..data.gt_render import MeshRasterizer
from ..data.synth import head_part
from ..errors import ImavatarError
from ..morphable.builtin.decimate import unique_edges
from ..morphable.builtin.regions import smoothstep
from ..morphable.head import MorphableHead
from ..morphable.subdivide import midpoint_levels, midpoint_vertices
from ..morphable.volume import subject_labels
from .crop import crop_image, face_box, points_to_crop
from .detect import find_mediapipe_python, run_detection
from .landmarks import keypoint_convention, mediapipe_keypoints
from .semantic import semantic_classes
from .tracking import LandmarkModel, TrackingConfig, fit_landmarks

ASTRONAUT = "astronaut"  # the default photo: skimage.data.astronaut(), a public-domain NASA portrait
CROP = 512  # the photo is fitted and sampled in a square crop of this many pixels around the face
CROP_SCALE = 2.0  # the crop's side / the landmarks' extent
FOCAL = 2.0  # the photo's assumed focal length / the crop's side (a portrait lens)
EXTRA_LEVELS = 1  # midpoint subdivisions of the subject's head for its colours
DEPTH_TOLERANCE = 0.01  # a vertex is visible where it lies this fraction of the head's height from the depth map
FACING = (0.15, 0.45)  # the photo's weight rises from 0 to 1 between these cosines of the view angle
FEATHER_PASSES = 6  # neighbour averages over which the photo's colour fades out (~0.85 mm edges)
ERODE_PX = 2  # the person mask shrinks by this many crop pixels: no background at the silhouette
MIN_PIXELS = 50  # a class's colour statistics need this many photo pixels
# class -> group whose photo pixels a vertex of that class may take: the head's vertices take the face and
# the hair (the photo's hairline is the truth, not the template's), clothing takes clothing
GROUP = {sem.SKIN: 0, sem.EYES: 0, sem.MOUTH: 0, sem.HAIR: 0, sem.CLOTH: 1, sem.OTHER: 2, sem.BACKGROUND: -1}


@dataclass
class PhotoFit:
    """A portrait cropped around its face and the subject's head fitted to it."""

    name: str
    crop: np.ndarray  # [R, R, 3] float32 in [0, 1]
    classes: np.ndarray  # [R, R] uint8 semantic classes (data/semantics.py), background outside the person
    inside: np.ndarray  # [R, R] bool the person mask, eroded by ERODE_PX
    K: np.ndarray  # [3, 3] pixels of the crop (K00 < 0)
    world_mat: np.ndarray  # [3, 4] [I | t]
    expression: np.ndarray  # [50]
    pose: np.ndarray  # [15]
    error_px: float  # the landmarks' RMS reprojection error, crop pixels


def load_photo(photo: str) -> tuple[np.ndarray, str]:
    """'' or 'astronaut' -> scikit-image's astronaut; else the image file's pixels [H, W, 3] uint8; and a name."""
    if photo in ("", ASTRONAUT):
        import skimage.data

        return np.ascontiguousarray(skimage.data.astronaut()), ASTRONAUT
    return io.read_rgb(Path(photo), "--photo"), str(photo)


def detect_photo(image: np.ndarray, name: str, python: str | None = None,
                 progress: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """-> the face mesh's points [478, 3] (pixels) and the person probability [H, W] uint8 of one portrait."""
    det = run_detection([image], find_mediapipe_python(python), static=True, progress=progress, masks=True,
                        desc="finding the photo's face")
    if not det.found[0]:
        raise ImavatarError(f"--photo {name}: no face found in the {image.shape[1]}x{image.shape[0]} image")
    return det.landmarks[0], det.mask[0]


def fit_photo(spec, image: np.ndarray, points: np.ndarray, mask: np.ndarray, name: str) -> PhotoFit:
    """Crop the portrait around its face and fit the head `spec` (shape fixed) to its landmarks."""
    from scipy.ndimage import binary_erosion

    box = face_box(points[:468, :2], CROP_SCALE)
    crop = crop_image(image, box, CROP).astype(np.float32) / 255.0
    person = crop_image(mask, box, CROP) > io.MASK_THRESHOLD
    pts = points_to_crop(points[:, :2], box, CROP)
    classes = semantic_classes(person, pts, where=f"--photo {name}")
    K = np.array([[-FOCAL * CROP, 0, CROP / 2], [0, FOCAL * CROP, CROP / 2], [0, 0, 1]], np.float32)
    observed = mediapipe_keypoints(pts, keypoint_convention(spec.name))[None].astype(np.float32)  # [1, 70, 2]
    track = fit_landmarks(LandmarkModel(MorphableHead(spec).float()), observed, K, CROP,
                          TrackingConfig(fit_shape=False), progress=False)
    world_mat = np.concatenate([np.eye(3), track.translation[0][:, None]], 1).astype(np.float32)
    return PhotoFit(name, crop, classes, binary_erosion(person, iterations=ERODE_PX), K, world_mat,
                    track.expression[0], track.pose[0], float(track.error_px[0]))


def sample_bilinear(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """image [H, W, C], pixel positions uv [N, 2] (centres at +0.5) -> [N, C], clamped at the border."""
    H, W = image.shape[:2]
    x = np.clip(uv[:, 0] - 0.5, 0, W - 1)
    y = np.clip(uv[:, 1] - 0.5, 0, H - 1)
    x0, y0 = np.minimum(x.astype(np.int64), W - 2), np.minimum(y.astype(np.int64), H - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = image[y0, x0] * (1 - fx) + image[y0, x0 + 1] * fx
    bottom = image[y0 + 1, x0] * (1 - fx) + image[y0 + 1, x0 + 1] * fx
    return top * (1 - fy) + bottom * fy


def nearest_pixel(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """image [H, W, ...], uv [N, 2] -> the values of the pixels that contain the points [N, ...] (clamped)."""
    H, W = image.shape[:2]
    return image[np.clip(uv[:, 1].astype(np.int64), 0, H - 1), np.clip(uv[:, 0].astype(np.int64), 0, W - 1)]


def feather(weight: np.ndarray, faces: np.ndarray, passes: int) -> np.ndarray:
    """A vertex weight [V] in [0, 1] -> the same weight faded to 0 over about `passes` edges inside its
    support: neighbour averages, then 2 w - 1, so the edge of the support maps to 0 without a step."""
    e = unique_edges(faces)
    degree = np.bincount(e.ravel(), minlength=len(weight)) + 1.0
    w = weight.astype(np.float64)
    for _ in range(passes):
        total = w.copy()
        np.add.at(total, e[:, 0], w[e[:, 1]])
        np.add.at(total, e[:, 1], w[e[:, 0]])
        w = total / degree
    return np.clip(2 * np.minimum(w, weight) - 1, 0, 1) * (weight > 0)


def class_stats(colors: np.ndarray, labels: np.ndarray) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """colours [N, 3] and their classes [N] -> {class: (mean [3], std [3])} of classes with MIN_PIXELS."""
    out = {}
    for c in np.unique(labels):
        sel = colors[labels == c]
        if len(sel) >= MIN_PIXELS:
            out[int(c)] = (sel.mean(0), sel.std(0) + 1e-3)
    return out


def carry_colours(colors: np.ndarray, labels: np.ndarray, photo: dict) -> np.ndarray:
    """Procedural colours [N, 3] moved, class by class, to the photo's mean and (within 2x) spread of that
    class; classes the photo lacks keep their colours."""
    out = colors.astype(np.float64).copy()
    own = class_stats(colors, labels)
    for c, (m, s) in own.items():
        if c in photo:
            pm, ps = photo[c]
            sel = labels == c
            out[sel] = pm + (colors[sel] - m) * np.clip(ps / s, 0.5, 2.0)
    return np.clip(out, 0, 1)


def dense_labels(labels: np.ndarray, edges: list[np.ndarray]) -> np.ndarray:
    """Vertex classes [V] -> those of the midpoint levels `edges`: a midpoint takes its first end's class."""
    out = labels
    for e in edges:
        out = np.concatenate([out, out[e[:, 0]]])
    return out


def project_photo(verts: np.ndarray, faces: np.ndarray, labels: np.ndarray, fit: PhotoFit,
                  rasterizer: MeshRasterizer) -> tuple[np.ndarray, np.ndarray]:
    """The head's vertices [N, 3] posed as in the photo, faces [F, 3], classes [N] -> each vertex's photo
    colour [N, 3] and its weight [N] in [0, 1] (0: the photo does not show it, or shows something else)."""
    cam = verts @ fit.world_mat[:, :3].T + fit.world_mat[:, 3]
    uvw = cam @ fit.K.T
    uv = uvw[:, :2] / uvw[:, 2:3]
    r = rasterizer.render(verts, faces, np.ones_like(verts), fit.world_mat, fit.K)
    zbuf = nearest_pixel(r.depth, uv)
    height = float(np.ptp(verts[:, 1]))
    inside = (uv >= 0).all(1) & (uv < CROP).all(1)
    visible = inside & (zbuf > 0) & (np.abs(-cam[:, 2] - zbuf) < DEPTH_TOLERANCE * height)
    facing = nearest_pixel(r.normal, uv)[:, 2]  # camera-frame normals face the camera: z is the cosine
    group = np.vectorize(GROUP.get)(nearest_pixel(fit.classes, uv).astype(np.int64))
    same = group == np.vectorize(GROUP.get)(labels.astype(np.int64))
    valid = visible & nearest_pixel(fit.inside, uv) & same
    weight = np.where(valid, smoothstep(*FACING, facing), 0.0)
    return sample_bilinear(fit.crop, uv), feather(weight, faces, FEATHER_PASSES)


def paint(subject, fit: PhotoFit, preview: Path | None = None) -> tuple[DenseAlbedo, dict]:
    """The subject's albedo from the fitted photo: -> DenseAlbedo (head subdivided EXTRA_LEVELS more) and a
    record of the fit. preview: also write [photo crop | the painted subject as fitted | the two blended]."""
    n_head, head_faces = head_part(subject)
    labels = subject_labels(subject)
    colors = subject.colors.numpy().astype(np.float64)
    edges, faces = midpoint_levels(head_faces, n_head, EXTRA_LEVELS)
    with torch.no_grad():
        posed = subject(torch.from_numpy(fit.expression[None]), torch.from_numpy(fit.pose[None])).vertices[0]
    verts = midpoint_vertices(posed.numpy()[:n_head], edges)
    head_labels = dense_labels(labels[:n_head], edges)
    photo_stats = class_stats(fit.crop.reshape(-1, 3), fit.classes.reshape(-1))
    carried = carry_colours(midpoint_vertices(colors[:n_head], edges), head_labels, photo_stats)
    with MeshRasterizer(CROP, supersample=1) as rasterizer:
        photo, weight = project_photo(verts, faces, head_labels, fit, rasterizer)
        dense = (weight[:, None] * photo + (1 - weight[:, None]) * carried).astype(np.float32)
        rest = carry_colours(colors[n_head:], labels[n_head:], photo_stats).astype(np.float32)
        subject_faces = subject.faces.numpy()
        albedo = DenseAlbedo(head_faces, n_head, EXTRA_LEVELS, dense, rest,
                             subject_faces[(subject_faces >= n_head).all(1)])
        if preview is not None:
            shown = rasterizer.render(albedo.vertices(posed.numpy()), albedo.faces, albedo.render_colors,
                                      fit.world_mat, fit.K)
            blend = np.where(shown.mask[..., None], 0.5 * (shown.rgb + fit.crop), fit.crop)
            io.write_png(preview, io.to_uint8(np.concatenate([fit.crop, shown.rgb, blend], 1)))
    meta = {"kind": "photo", "photo": fit.name, "fit_error_px": round(fit.error_px, 2), "crop_px": CROP,
            "painted": round(float((weight > 0.5).mean()), 3), "head_vertices": int(len(dense))}
    return albedo, meta


def painter(photo: str = "", python: str | None = None, progress: bool = True):
    """-> painter(subject, out_dir) for data.synth.generate: detects and fits the photo (once), paints the
    subject and writes out_dir/photo_fit.png."""
    def paint_subject(subject, out_dir) -> tuple[DenseAlbedo, dict]:
        image, name = load_photo(photo)
        points, mask = detect_photo(image, name, python, progress)
        fit = fit_photo(subject.spec, image, points, mask, name)
        return paint(subject, fit, Path(out_dir) / "photo_fit.png")

    return paint_subject
