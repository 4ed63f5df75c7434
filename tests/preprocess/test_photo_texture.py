"""`imavatar synth --texture photo` (preprocess/photo_texture.py): a photograph's colours on a subject."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from PIL import Image

from imavatar.cli import main
from imavatar.data import semantics as sem
from imavatar.data.albedo import FILE
from imavatar.data.gt_render import MeshRasterizer
from imavatar.data.images import read_rgb
from imavatar.eval.template import evaluate_template
from imavatar.mesh_utils import vertex_normals
from imavatar.morphable import MorphableHead
from imavatar.morphable.builtin import build_builtin_head
from imavatar.morphable.subdivide import midpoint_levels, midpoint_vertices
from imavatar.preprocess import photo_texture as pt

from preprocess_helpers import needs_mediapipe

pytestmark = pytest.mark.gl


def _photo_of(head: MorphableHead):
    """A 'photograph' of the head with its own colours (unlit, one sample per pixel): the oracle of the projection."""
    R = pt.CROP
    with torch.no_grad():
        verts = head(*head.zeros(1)).vertices[0].numpy().astype(np.float64)
    lo, hi = verts.min(0), verts.max(0)
    centre, height = (lo + hi) / 2, float(hi[1] - lo[1])
    K = np.array([[-pt.FOCAL * R, 0, R / 2], [0, pt.FOCAL * R, R / 2], [0, 0, 1]], np.float32)
    distance = pt.FOCAL * height / 0.6  # the head spans 60 % of the crop
    world_mat = np.concatenate([np.eye(3), (-centre - [0, 0, distance])[:, None]], 1).astype(np.float32)
    with MeshRasterizer(R, supersample=1) as r:
        photo, covered = r.render_flat(verts, head.faces.numpy(), head.colors.numpy(), world_mat, K)
    classes = np.where(covered, sem.SKIN, sem.BACKGROUND).astype(np.uint8)
    fit = pt.PhotoFit("oracle", photo, classes, covered, K, world_mat, np.zeros(50, np.float32),
                      np.zeros(15, np.float32), 0.0)
    return verts, fit


def test_projection_gives_back_the_colours_of_a_photographed_head():
    head = MorphableHead(build_builtin_head(0)).float()
    verts, fit = _photo_of(head)
    edges, faces = midpoint_levels(head.faces.numpy(), len(verts), 1)
    dense = midpoint_vertices(verts, edges)
    truth = midpoint_vertices(head.colors.numpy().astype(np.float64), edges)
    labels = np.full(len(dense), sem.SKIN)
    with MeshRasterizer(pt.CROP, supersample=1) as r:
        photo, weight = pt.project_photo(dense, faces, labels, fit, r)
    assert 0 <= weight.min() and weight.max() <= 1
    sure = weight > 0.99
    assert sure.mean() > 0.2  # the front of the head
    err = np.abs(photo[sure] - truth[sure]).max(1)
    assert np.median(err) < 0.01 and np.quantile(err, 0.95) < 0.06
    normal = vertex_normals(dense, faces)
    if np.median(normal[dense[:, 2] > np.quantile(dense[:, 2], 0.9), 2]) < 0:  # the winding's orientation
        normal = -normal
    # turned away from the camera (not the ears, whose folds show their back faces to it)
    back = (normal[:, 2] < -0.3) & (np.abs(dense[:, 0]) < 0.05)
    assert back.sum() > 100 and weight[back].max() == 0
    # a class the photo's pixel does not share gets no photo colour
    with MeshRasterizer(pt.CROP, supersample=1) as r:
        _, weight_cloth = pt.project_photo(dense, faces, np.full(len(dense), sem.CLOTH), fit, r)
    assert weight_cloth.max() == 0


def test_feather_fades_to_zero_inside_the_support_without_a_step():
    # a strip of triangles along x: vertices (i, 0) and (i, 1)
    n = 40
    xy = np.array([[i, j, 0] for i in range(n) for j in (0, 1)], np.float64)
    faces = np.array([[2 * i, 2 * i + 2, 2 * i + 1] for i in range(n - 1)] +
                     [[2 * i + 1, 2 * i + 2, 2 * i + 3] for i in range(n - 1)])
    weight = (xy[:, 0] < 25).astype(np.float64)
    w = pt.feather(weight, faces, 6)
    assert w[xy[:, 0] >= 25].max() == 0 and w[xy[:, 0] < 10].min() == 1
    ramp = w[::2][:25]
    assert (np.diff(ramp) <= 1e-12).all()  # falls monotonically towards the support's edge
    assert np.abs(np.diff(ramp)).max() < 0.5  # over several edges, not at once


def test_carried_colours_take_the_photos_statistics_per_class():
    rng = np.random.default_rng(0)
    colors = rng.uniform(0.3, 0.7, (400, 3))
    labels = np.repeat([sem.SKIN, sem.HAIR], 200)
    photo = {sem.SKIN: (np.array([0.6, 0.5, 0.4]), colors[:200].std(0) * 1.5)}  # no hair in the photo
    out = pt.carry_colours(colors, labels, photo)
    np.testing.assert_allclose(out[:200].mean(0), [0.6, 0.5, 0.4], atol=1e-9)
    np.testing.assert_allclose(out[:200].std(0), colors[:200].std(0) * 1.5, rtol=2e-2)
    np.testing.assert_array_equal(out[200:], colors[200:])  # a class the photo lacks keeps its colours


@needs_mediapipe
@pytest.mark.slow
def test_synth_with_the_astronaut_photo(tmp_path, capsys):
    photo, plain = tmp_path / "photo", tmp_path / "plain"
    common = ["--subject", "builtin:3", "--res", "64", "--detail", "none", "--train-frames", "2", "--test-frames",
              "2", "--quiet"]
    assert main(["synth", "--out", str(photo), "--texture", "photo", *common]) == 0
    assert "photo texture from astronaut" in capsys.readouterr().out
    assert main(["synth", "--out", str(plain), *common]) == 0
    meta = json.loads((photo / "train" / "flame_params.json").read_text())["synthetic"]["texture"]
    assert meta["kind"] == "photo" and meta["fit_error_px"] < 15 and 0.2 < meta["painted"] < 0.9
    assert (photo / "photo_fit.png").is_file() and all((photo / s / FILE).is_file() for s in ("train", "test"))
    a, b = (read_rgb(d / "train" / "image" / "1.png", "test").astype(float) / 255 for d in (photo, plain))
    mask = np.asarray(Image.open(photo / "train" / "mask" / "1.png")) > 127
    assert np.array_equal(mask, np.asarray(Image.open(plain / "train" / "mask" / "1.png")) > 127)  # same geometry
    assert np.abs(a - b)[mask].mean() > 0.03  # other colours
    # the template-only floor paints the template with the stored albedo: the same head gives the same pixels
    floor = evaluate_template(build_builtin_head(3), photo, "test", progress=False)
    assert floor["face"]["psnr"] > 45


@needs_mediapipe
def test_a_photo_without_a_face_is_one_line(tmp_path, capsys):
    blank = tmp_path / "blank.png"
    Image.fromarray(np.full((200, 200, 3), 128, np.uint8)).save(blank)
    args = ["--subject", "builtin:0", "--res", "32", "--train-frames", "1", "--test-frames", "1", "--quiet"]
    assert main(["synth", "--out", str(tmp_path / "o"), "--texture", "photo", "--photo", str(blank), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no face found" in err[0] and "blank.png" in err[0]
    assert main(["synth", "--out", str(tmp_path / "p"), "--texture", "photo", "--photo", str(tmp_path / "nope.jpg"),
                 *args]) == 2
    assert "nope.jpg" in capsys.readouterr().err
    assert main(["synth", "--out", str(tmp_path / "q"), "--photo", str(blank), *args]) == 2
    assert "only used with --texture photo" in capsys.readouterr().err
