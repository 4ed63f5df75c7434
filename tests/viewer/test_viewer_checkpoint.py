"""A checkpoint source: the baked mesh on the GPU equals the library's own baked morphing,
the implicit view comes from the tracer in a child process, histograms from the training frames."""
import numpy as np
import pytest
import torch
import trimesh

from imavatar.render.config import TracerConfig
from imavatar.train.checkpoint import save_checkpoint
from imavatar.methods import build_avatar
from imavatar.train.model_io import load_trained_avatar
from viewer.camera import OrbitCamera
from viewer.checkpoint import load_checkpoint_source
from viewer.params import AvatarState, apply_sets
from viewer.gpu_renderer import Renderer

MESH_RES = 32
FACES = 800  # the marching cubes give ~2000: decimated
TEXTURE = 64  # texels: the bake's path at a test's cost


@pytest.fixture(scope="module")
def ckpt(tmp_path_factory, test_spec):
    """An (untrained) cpu-preset avatar of the test head, saved as `imavatar train` saves one."""
    torch.manual_seed(0)
    avatar = build_avatar(test_spec, "cpu")
    with torch.no_grad():  # give the deformation field some non-zero E/P and non-uniform W
        for p in avatar.deformer.parameters():
            p.add_(0.05 * torch.randn_like(p))
    rng = np.random.default_rng(0)
    state = {"head": test_spec.to_arrays(), "fields": avatar.config.to_dict(), "model": avatar.state_dict(),
             "tracer": TracerConfig(mesh_resolution=24).to_dict(), "step": 7,
             "train_params": {"expression": rng.normal(size=(20, 50)).astype(np.float32) * 0.5,
                              "pose": np.zeros((20, 15), np.float32)}}
    path = tmp_path_factory.mktemp("ckpt") / "ckpt.pt"
    save_checkpoint(path, state)
    return path


@pytest.fixture(scope="module")
def source(ckpt):
    src = load_checkpoint_source(ckpt, mesh_resolution=MESH_RES, texture_size=TEXTURE, mesh_faces=FACES)
    yield src
    src.close()


def test_the_mesh_view_is_textured_lit_by_the_learned_light_and_cached(ckpt, source):
    from imavatar.morphable.builtin.cache import cache_dir
    from viewer.checkpoint import CheckpointSource

    trained = load_trained_avatar(ckpt)
    avatar = trained.avatar
    mesh = source.mesh()
    assert mesh.texture is not None and mesh.texture.size == TEXTURE
    assert source.lighting == "sh"
    np.testing.assert_allclose(source.sh_light, avatar.texture.shading.coeffs.detach().numpy())
    assert 0.8 * FACES < len(mesh.faces) < 1.2 * FACES  # decimated
    cached = list(cache_dir().glob(f"viewer-*-mesh{MESH_RES}-faces{FACES}-tex{TEXTURE}-*.npz"))
    assert len(cached) == 1
    again = CheckpointSource(trained, ckpt, MESH_RES, texture_size=TEXTURE, mesh_faces=FACES)  # from the cache
    try:
        np.testing.assert_array_equal(again.mesh().texture.albedo, mesh.texture.albedo)
        np.testing.assert_array_equal(again.mesh().vertices, mesh.vertices)
    finally:
        again.close()
    plain = CheckpointSource(trained, ckpt, MESH_RES, texture_size=0, mesh_faces=FACES)  # per-vertex colours
    try:
        assert plain.mesh().texture is None and plain.lighting == "fixed"
        np.testing.assert_array_equal(plain.mesh().faces, mesh.faces)
    finally:
        plain.close()


@pytest.mark.gl
def test_gpu_skinning_equals_the_librarys_baked_morphing(gl_ctx, ckpt, source):
    from imavatar.extract.avatar_mesh import bake_mesh, posed_vertices

    avatar = load_trained_avatar(ckpt).avatar
    mesh = source.mesh()
    baked = bake_mesh(avatar, trimesh.Trimesh(mesh.vertices, mesh.faces, process=False))
    assert np.abs(mesh.E).max() > 0 and mesh.W.std() > 0
    r = Renderer(gl_ctx, source)
    for s in (apply_sets(AvatarState(), [("expr0", 2.5), ("jaw_pitch", 0.35), ("neck_yaw", -0.4)]),
              AvatarState(np.random.default_rng(1).normal(size=50), np.full(15, 0.05))):
        r.set_state(s)
        cond = avatar.condition(torch.as_tensor(s.expression)[None], torch.as_tensor(s.pose)[None])
        ref = posed_vertices(avatar, baked, cond).numpy()
        np.testing.assert_allclose(r.posed_vertices(), ref, atol=2e-5)


def test_implicit_view_and_training_histograms(source):
    assert source.implicit_label.startswith("implicit render")
    dist = source.training_distribution()
    assert dist is not None and dist.expression.shape == (20, 50)
    cam = OrbitCamera().view((16, 12))
    img = source.render_implicit(np.zeros(50, np.float32), np.zeros(15, np.float32), cam)
    assert img.rgb.shape == (12, 16, 3) and img.mask.shape == (12, 16)
    assert 0.2 < img.mask.mean() < 1.0  # the sphere-initialised sdf covers the middle of the view
    assert np.allclose(np.linalg.norm(img.normal[img.mask], axis=-1), 1, atol=1e-3)
    assert img.mask[6, 8] and not img.mask[0, 0]
    # progressive levels change the size: a second, larger render through the same worker
    big = source.render_implicit(np.zeros(50, np.float32), np.zeros(15, np.float32), cam.resized((32, 24)))
    assert big.rgb.shape == (24, 32, 3) and abs(big.mask.mean() - img.mask.mean()) < 0.1


@pytest.mark.gl
def test_headless_side_view_of_a_checkpoint(gl_ctx, source):
    from viewer.headless import HeadlessViewer
    from viewer.gpu_renderer import implicit_display, implicit_size

    hv = HeadlessViewer(source, (64, 32), ctx=gl_ctx, implicit_resolution=16)
    s, cam = AvatarState(), OrbitCamera()
    side = hv.render(s, cam, "side")
    vp = (32, 32)
    img = source.render_implicit(s.expression, s.pose, cam.view(vp).resized(implicit_size(vp, 16)))
    pic = implicit_display(img, "rgb")
    np.testing.assert_array_equal(side[:, :32], np.repeat(np.repeat(pic, 2, 0), 2, 1))  # 16 px shown 2x
    assert (side[:, 32:] != side[0, 63]).any(-1).sum() > 50  # the mesh half shows the mesh
