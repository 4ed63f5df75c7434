"""Mesh export, screenshots and recordings."""
import numpy as np
import pytest
import trimesh

from imavatar.errors import ImavatarError
from viewer.output import Recorder, export_mesh, next_free, save_png
from viewer.params import AvatarState, apply_sets
from viewer.gpu_renderer import Renderer


@pytest.mark.gl
@pytest.mark.parametrize("suffix", [".ply", ".obj", ".glb"])
def test_export_posed_mesh_round_trips(tmp_path, gl_ctx, test_source, suffix):
    r = Renderer(gl_ctx, test_source)
    s = apply_sets(AvatarState(), [("expr0", 2.5), ("jaw_pitch", 0.35)])
    r.set_state(s)
    mesh = test_source.mesh()
    path = export_mesh(tmp_path / f"posed{suffix}", r.posed_vertices(), mesh.faces, mesh.colors)
    loaded = trimesh.load(path, process=False, force="mesh")
    ref = test_source.posed_vertices(s.expression, s.pose)
    assert len(loaded.vertices) == len(ref) and len(loaded.faces) == len(mesh.faces)
    if suffix == ".glb":  # glTF is y-up like us, but trimesh may reorder; compare as sets of points
        np.testing.assert_allclose(np.sort(loaded.vertices, 0), np.sort(ref, 0), atol=1e-5)
    else:
        np.testing.assert_allclose(loaded.vertices, ref, atol=1e-5)


def test_export_and_screenshot_reject_wrong_suffixes(tmp_path):
    with pytest.raises(ImavatarError, match=r"\.stl"):
        export_mesh(tmp_path / "m.stl", np.zeros((3, 3)), np.array([[0, 1, 2]]))
    with pytest.raises(ImavatarError, match="PNG"):
        save_png(tmp_path / "s.jpg", np.zeros((4, 4, 3), np.uint8))
    with pytest.raises(ImavatarError, match="mp4"):
        Recorder(tmp_path / "video.avi")


def test_recorder_writes_png_folders_and_mp4(tmp_path):
    import imageio.v2 as imageio

    frames = [np.full((33, 47, 3), 40 * k, np.uint8) for k in range(4)]
    rec = Recorder(tmp_path / "pngs")
    for f in frames:
        rec.add(f)
    rec.close()
    assert sorted(p.name for p in (tmp_path / "pngs").iterdir()) == [f"{k:05d}.png" for k in range(1, 5)]
    rec = Recorder(tmp_path / "clip.mp4", fps=10)
    for f in frames:
        rec.add(f)
    rec.close()
    read = imageio.mimread(tmp_path / "clip.mp4")
    assert len(read) == 4 and read[0].shape == (32, 46, 3)  # H.264 needs even sides
    assert abs(int(read[3].mean()) - 120) < 6


def test_next_free(tmp_path):
    assert next_free(tmp_path, "shot", ".png").name == "shot_0001.png"
    (tmp_path / "shot_0001.png").touch()
    assert next_free(tmp_path, "shot", ".png").name == "shot_0002.png"
