"""The GPU mesh view on a real EGL context, against torch skinning and the CPU rasteriser."""
import re
import shutil

import numpy as np
import pytest
import torch
from scipy import ndimage

from imavatar.morphable import MorphableHead
from viewer.camera import OrbitCamera, framing_focal
from imavatar.mesh_utils import vertex_normals
from viewer.headless import HeadlessViewer
from viewer.params import AvatarState, apply_sets
from viewer.reference_raster import normal_image, rasterize, render_reference
from viewer.gpu_renderer import Renderer, implicit_display, implicit_size, view_layout
from imavatar.gl import ShaderError, load_program, shader_dir

S = 128


@pytest.fixture(scope="module")
def viewer(gl_ctx, test_source):
    return HeadlessViewer(test_source, (S, S), samples=0, ctx=gl_ctx)


@pytest.fixture(scope="module")
def camera(test_source):
    return OrbitCamera(focal=framing_focal(test_source.mesh().vertices))


def _state(**values) -> AvatarState:
    return apply_sets(AvatarState(), list(values.items()))


def _random_state(rng) -> AvatarState:
    return AvatarState(rng.normal(size=50) * 1.5, rng.normal(size=15) * 0.2)


def test_joint_proxy_gives_the_heads_transforms(test_spec, test_source):
    head = MorphableHead(test_spec)
    rng = np.random.default_rng(1)
    for _ in range(3):
        s = _random_state(rng)
        T_ref, f_ref = head.deformation_transforms(torch.as_tensor(s.expression)[None], torch.as_tensor(s.pose)[None])
        T, f = test_source.deformation_transforms(s.expression, s.pose)
        np.testing.assert_allclose(T, T_ref[0].numpy(), atol=2e-6)
        np.testing.assert_allclose(f, f_ref[0].numpy(), atol=1e-6)


@pytest.mark.gl
def test_shader_lbs_equals_torch_lbs(viewer, test_source):
    """Skinned positions read back from the float framebuffer == lbs.morph_points."""
    rng = np.random.default_rng(0)
    states = [_state(expr0=2.5, jaw_pitch=0.35, neck_yaw=-0.4), _random_state(rng), _random_state(rng)]
    for s in states:
        viewer.renderer.set_state(s)
        gpu = viewer.renderer.posed_vertices()
        ref = test_source.posed_vertices(s.expression, s.pose)
        assert np.abs(gpu - ref).max() < 2e-6 * max(1.0, np.abs(ref).max())
        normals = viewer.renderer.posed_normals()
        ref_n = vertex_normals(ref, test_source.mesh().faces)
        assert np.abs(normals - ref_n).max() < 1e-4


def _compare_to_reference(gpu: np.ndarray, ref: np.ndarray, mask_gpu, mask_ref):
    inter = (mask_gpu & mask_ref).sum()
    iou = inter / (mask_gpu | mask_ref).sum()
    assert iou > 0.99
    interior = ndimage.binary_erosion(mask_ref, iterations=1) & mask_gpu
    diff = np.abs(gpu.astype(int) - ref.astype(int)).max(-1)[interior]
    assert np.mean(diff <= 2) > 0.995 and diff.max() <= 40


@pytest.mark.gl
def test_mesh_view_matches_cpu_skinning_and_projection(viewer, test_source, camera):
    """GPU skin + GL projection == torch LBS + the library's camera projection (CPU raster)."""
    s = _state(expr0=2.5, jaw_pitch=0.35, neck_yaw=-0.4)
    mesh = test_source.mesh()
    verts = test_source.posed_vertices(s.expression, s.pose)
    ref = render_reference(verts, mesh.faces, mesh.colors, camera.view((S, S)))
    bg = np.array([26, 28, 33])  # shading.BACKGROUND in 8 bit
    gpu = viewer.render(s, camera, "mesh")
    ref_rgb = np.round(ref["rgb"] * 255).astype(np.uint8)
    _compare_to_reference(gpu, ref_rgb, np.any(gpu != bg, -1), ref["mask"])
    gpu_n = viewer.render(s, camera, "normals")
    ref_n = np.round(normal_image(ref["normal"], ref["mask"]) * 255).astype(np.uint8)
    _compare_to_reference(gpu_n, ref_n, np.any(gpu_n != bg, -1), ref["mask"])


@pytest.mark.gl
def test_identical_state_gives_identical_pixels_whatever_came_before(viewer, camera):
    a = _state(expr0=2.5, jaw_pitch=0.35)
    first = viewer.render(a, camera)
    viewer.render(AvatarState(np.ones(50), np.full(15, 0.1)), camera)
    viewer.render(a, OrbitCamera(yaw=40))
    again = viewer.render(_state(expr0=2.5, jaw_pitch=0.35), camera)
    np.testing.assert_array_equal(first, again)


def _affected_mask(source, s0, s1, camera) -> np.ndarray:
    """Pixels covered, in either state, by faces whose vertices move or change their normal."""
    mesh = source.mesh()
    v0, v1 = source.posed_vertices(s0.expression, s0.pose), source.posed_vertices(s1.expression, s1.pose)
    moved = np.linalg.norm(v1 - v0, axis=1) > 1e-7
    ring = np.zeros_like(moved)
    ring[mesh.faces[moved[mesh.faces].any(1)].reshape(-1)] = True  # normals change one ring further
    faces = mesh.faces[ring[mesh.faces].any(1)]
    cover = np.zeros((S, S), bool)
    for v in (v0, v1):
        cover |= rasterize(v, faces, camera.view((S, S))).face >= 0
    return ndimage.binary_dilation(cover, iterations=1), moved


@pytest.mark.gl
@pytest.mark.parametrize("change", [{"expr0": 2.5}, {"jaw_pitch": 0.35}])
def test_a_slider_changes_the_image_where_and_only_where_expected(viewer, test_source, camera, change):
    neutral = AvatarState()
    changed = _state(**change)
    a, b = viewer.render(neutral, camera), viewer.render(changed, camera)
    diff = np.any(a != b, -1)
    allowed, moved = _affected_mask(test_source, neutral, changed, camera)
    assert diff.sum() > 30  # it does change
    assert not (diff & ~allowed).any()  # and nowhere else
    # the test head's mouth and jaw are on the lower half of the face
    rows = np.nonzero(diff)[0]
    assert rows.mean() > S / 2
    assert moved.mean() < 0.5


@pytest.mark.gl
def test_side_view_is_implicit_left_and_mesh_right(gl_ctx, test_source, camera):
    W, H = 160, 96
    hv = HeadlessViewer(test_source, (W, H), ctx=gl_ctx, implicit_resolution=48)
    s = _state(expr0=2.0)
    side = hv.render(s, camera, "side")
    (_, left), (_, right) = view_layout("side", (W, H))
    # the right half is the mesh view of a half-width viewport
    half = HeadlessViewer(test_source, right[2:], ctx=gl_ctx).render(s, camera, "mesh")
    np.testing.assert_array_equal(side[:, left[2]:], half)
    # the left half is the implicit render, nearest-neighbour upsampled
    vp = left[2:]
    img = test_source.render_implicit(s.expression, s.pose, camera.view(vp).resized(implicit_size(vp, 48)))
    pic = implicit_display(img, "rgb")
    rows = (np.arange(H) + 0.5) * pic.shape[0] / H
    cols = (np.arange(vp[0]) + 0.5) * pic.shape[1] / vp[0]
    np.testing.assert_array_equal(side[:, :vp[0]], pic[rows.astype(int)][:, cols.astype(int)])


@pytest.mark.gl
def test_shader_compile_errors_are_clear(gl_ctx, tmp_path, test_source):
    for f in shader_dir().glob("*.glsl"):
        shutil.copy(f, tmp_path / f.name)
    text = (tmp_path / "skin.glsl").read_text().replace("skinned = vec4(", "skinned = vec5(", 1)
    (tmp_path / "skin.glsl").write_text(text)
    line = next(i for i, ln in enumerate(text.splitlines(), 1) if "vec5(" in ln)
    with pytest.raises(ShaderError) as err:
        Renderer(gl_ctx, test_source, shader_folder=tmp_path)
    msg = str(err.value)
    assert "skin.glsl" in msg and "compile" in msg and "fragment shader" in msg and "\n" not in msg
    assert re.search(rf"\b{line}\b", msg)  # the driver's line number is the file's
    (tmp_path / "mesh.glsl").unlink()
    with pytest.raises(ShaderError, match="mesh.glsl: shader file not found"):
        load_program(gl_ctx, "mesh", tmp_path)


@pytest.mark.gl
def test_culling_is_automatic_for_closed_meshes_and_changes_no_pixel(gl_ctx, test_source, camera):
    from viewer.geometry import closed_orientation

    mesh = test_source.mesh()
    assert closed_orientation(mesh.vertices, mesh.faces) == 1
    assert closed_orientation(mesh.vertices, mesh.faces[:, ::-1]) == -1
    assert closed_orientation(mesh.vertices, mesh.faces[1:]) == 0  # a hole
    V = len(mesh.vertices)  # two parts, one of them inside out
    two = np.concatenate([mesh.vertices, mesh.vertices + 1.0])
    assert closed_orientation(two, np.concatenate([mesh.faces, mesh.faces + V])) == 1
    assert closed_orientation(two, np.concatenate([mesh.faces, mesh.faces[:, ::-1] + V])) == 0
    culled, plain = Renderer(gl_ctx, test_source), Renderer(gl_ctx, test_source, cull=False)
    assert culled.cull_face == "back" and plain.cull_face is None
    s = _state(expr0=2.5, jaw_pitch=0.35)
    for view in ("mesh", "normals"):
        culled.render(view, s, camera, (S, S))
        plain.render(view, s, camera, (S, S))
        np.testing.assert_array_equal(culled.read_pixels(), plain.read_pixels())
