"""Previews of the tracking: the PNG grid and the mp4 with the posed mesh and landmarks per frame,
read back with imageio."""
import imageio.v2 as imageio
import numpy as np
import pytest
import torch
from PIL import Image

from imavatar.data.camera import intrinsics_matrix
from imavatar.errors import ImavatarError
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject
from imavatar.preprocess.overlay import mesh_uv, overlay_cells, write_previews
from imavatar.video_writer import write_mp4
from imavatar.preprocess.tracking import Track

S, M = 100, 7  # crops smaller than 128 px are drawn 2x: 200 px cells, padded to 208 in the video


@pytest.fixture(scope="module")
def scene():
    head = MorphableHead(resolve_subject("builtin:0")).float()
    K = intrinsics_matrix(torch.tensor([-2.4, 2.4, 0.5, 0.5]), S).numpy()
    rng = np.random.default_rng(0)
    pose = np.zeros((M, 15), np.float32)
    pose[:, 4] = np.linspace(-0.4, 0.4, M)  # the head turns (neck yaw)
    trans = np.tile(np.array([0.0, 0.0, -4.0], np.float32), (M, 1))
    track = Track(expression=np.zeros((M, 50), np.float32), pose=pose, translation=trans,
                  landmarks=np.full((M, 70, 2), S / 2, np.float32), error_px=np.zeros(M, np.float32),
                  shape=np.zeros(0, np.float32))
    images = (rng.uniform(0, 60, (M, S, S, 3))).astype(np.uint8)
    detected = np.full((M, 70, 2), S / 4, np.float32)
    return head, K, track, images, detected


def test_mesh_overlay_follows_the_pose(scene):
    head, K, track, images, detected = scene
    uv = mesh_uv(head, track.expression, track.pose, track.world_mats(), K)
    assert uv.shape == (M, head.v_template.shape[0], 2)
    # the nose (most forward vertex) moves across the image as the head turns
    nose = int(head.v_template[:, 2].argmax())
    assert np.all(np.diff(uv[:, nose, 0]) > 0) or np.all(np.diff(uv[:, nose, 0]) < 0)
    cells = list(overlay_cells(head, images, detected, track, K, np.array([0, M - 1])))
    assert [c.size for c in cells] == [(2 * S, 2 * S)] * 2
    a = np.asarray(cells[0]).astype(int)
    base = np.array(Image.fromarray(images[0]).resize((2 * S, 2 * S), Image.BILINEAR)).astype(int)
    changed = np.abs(a - base).sum(-1) > 30
    assert 0.05 < changed.mean() < 0.9  # the wireframe covers the head, not the whole image


def test_mp4_preview_has_every_frame(scene, tmp_path):
    head, K, track, images, detected = scene
    paths = write_previews(tmp_path, "both", head, images, detected, track, K, fps=10, cells=4, progress=False)
    assert [p.name for p in paths] == ["preview.png", "preview.mp4"]
    grid_img = Image.open(tmp_path / "preview.png")
    assert grid_img.size == (4 * 2 * S, 2 * S)  # 4 cells in one row
    reader = imageio.get_reader(tmp_path / "preview.mp4", format="FFMPEG")
    try:
        meta = reader.get_meta_data()
        frames = [np.asarray(f) for f in reader]
    finally:
        reader.close()
    assert len(frames) == M
    assert meta["fps"] == pytest.approx(10)
    assert frames[0].shape == (208, 208, 3)
    # content: the drawn cell in the top-left corner (up to compression), black padding
    expect = np.asarray(list(overlay_cells(head, images, detected, track, K, np.array([3])))[0]).astype(float)
    assert np.abs(frames[3][:200, :200].astype(float) - expect).mean() < 6
    assert frames[3][202:, :].max() < 30 and frames[3][:, 202:].max() < 30
    with pytest.raises(ImavatarError, match="--preview"):
        write_previews(tmp_path, "gif", head, images, detected, track, K, fps=10, progress=False)


def test_write_mp4_pads_odd_sizes(tmp_path):
    frames = [np.full((33, 50, 3), 20 * i, np.uint8) for i in range(5)]
    assert write_mp4(tmp_path / "v.mp4", frames, fps=5) == 5
    reader = imageio.get_reader(tmp_path / "v.mp4", format="FFMPEG")
    try:
        back = [np.asarray(f) for f in reader]
    finally:
        reader.close()
    assert len(back) == 5 and back[0].shape == (48, 64, 3)
    assert abs(float(back[4][:33, :50].mean()) - 80) < 4
