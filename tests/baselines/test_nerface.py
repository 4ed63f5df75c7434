"""NerFACE: trained with `imavatar train --method nerface` on the tiny dataset, then through its
checkpoint, resume, eval, mesh, render, the viewer (implicit and mesh views), export and reproduce."""
import json

import numpy as np
import pytest
import torch
from PIL import Image

from imavatar.baselines.nerface import DEFAULT_LATENT, NerfaceAvatar
from imavatar.cli import main
from imavatar.extract.avatar_mesh import AvatarGeometry
from imavatar.methods import build_avatar
from imavatar.train.config import TrainConfig
from imavatar.train.model_io import load_trained_avatar
from imavatar.train.trainer import Trainer

TINY = ["--res", "32", "--rays", "128", "--val-every", "1000", "--ckpt-every", "1000", "--lr", "1e-3"]


def tiny(**kw) -> TrainConfig:
    base = dict(method="nerface", resolution=32, rays=128, val_every=1000, ckpt_every=1000, lr=1e-3)
    base.update(kw)
    return TrainConfig(**base)


@pytest.fixture(scope="module")
def ckpt(tiny_dataset, tmp_path_factory):
    run = tmp_path_factory.mktemp("nerface") / "run"
    assert main(["train", "--data", str(tiny_dataset), "--out", str(run), "--method", "nerface", "--iters", "3",
                 "--quiet", *TINY]) == 0
    return run / "ckpt.pt"


@pytest.fixture(scope="module")
def trained(ckpt):
    return load_trained_avatar(ckpt)


def _turned(avatar, yaw=0.4, expression=None):
    """The canonical condition with the neck turned (and optionally another expression)."""
    expr, pose = avatar.head.canonical_condition()
    pose[0, 4] = yaw  # neck yaw
    if expression is not None:
        expr[0, :len(expression)] = torch.as_tensor(expression)
    return avatar.condition(expr, pose)


def test_head_pose_is_compensated_exactly():
    from imavatar.deform.toy import toy_head_spec

    torch.manual_seed(0)
    avatar = build_avatar(toy_head_spec(), "cpu", method="nerface")
    x = torch.rand(50, 3) - 0.5
    d = torch.nn.functional.normalize(torch.randn(50, 3), dim=-1)
    f = torch.zeros(50, dtype=torch.long)
    rest, turned = avatar.canonical_condition(), _turned(avatar)
    T = turned.transforms[0, 1]  # the head bone: head frame -> deformed
    x_d, d_d = x @ T[:3, :3].T + T[:3, 3], d @ T[:3, :3].T
    np.testing.assert_allclose(avatar.field_points(x_d, f, turned).numpy(), x.numpy(), atol=1e-6)
    s0, c0 = avatar.radiance(x, d, f, rest)  # the canonical pose's head bone is the identity
    s1, c1 = avatar.radiance(x_d, d_d, f, turned)
    np.testing.assert_allclose(s1.detach().numpy(), s0.detach().numpy(), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(c1.detach().numpy(), c0.detach().numpy(), atol=1e-5)
    # expression and the frame's code do change the field
    smile = _turned(avatar, 0.0, [2.0, -1.0])
    assert not torch.allclose(avatar.density(x, f, smile), avatar.density(x, f, rest))


def test_initial_level_set_is_the_initial_silhouette():
    """With the network's density output at zero, sigma = softplus(prior): the level set is the
    SPHERE_RADIUS sphere and a ray arriving head-on has gathered an opacity of ~0.5 there."""
    import math

    from imavatar.baselines import nerface as nf
    from imavatar.deform.toy import toy_head_spec
    from imavatar.render.volume import render_weights, stratified_samples

    avatar = build_avatar(toy_head_spec(), "cpu", method="nerface")
    with torch.no_grad():
        avatar.field.sigma.weight.zero_()
        avatar.field.sigma.bias.zero_()
    rest = avatar.canonical_condition()
    L, S = nf.DENSITY_LEVEL, nf.SPHERE_SLOPE
    # sigma = softplus(L + S (R - r)) = L where L + S (R - r) = log(e^L - 1)
    radius = nf.SPHERE_RADIUS + (L - math.log(math.expm1(L))) / S
    mesh = AvatarGeometry(avatar, 32).canonical()
    np.testing.assert_allclose(np.linalg.norm(mesh.vertices, axis=1), radius, atol=0.01)
    near, far = torch.zeros(1, dtype=torch.float64), torch.tensor([1.2 - radius], dtype=torch.float64)
    t = stratified_samples(near, far, 4000)
    x = torch.zeros(4000, 3)
    x[:, 2] = (1.2 - t[0]).float()  # from r = 1.2 straight towards the centre
    with torch.no_grad():
        sigma = avatar.density(x, torch.zeros(4000, dtype=torch.long), rest).double()[None]
    opacity = float(render_weights(sigma, t, near, far).sum())
    assert abs(opacity - (1 - math.exp(-(L * L / 2 + math.pi ** 2 / 6) / S))) < 0.01 and 0.45 < opacity < 0.55


@pytest.mark.gl
def test_training_lowers_the_loss_and_reaches_field_and_frame_codes(tiny_dataset, tmp_path):
    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny(rays=64), progress=False)
    assert isinstance(trainer.avatar, NerfaceAvatar)
    assert trainer.codes.latent.shape == (12, DEFAULT_LATENT)  # NerFACE's 32-value code without --latent-dim
    totals = []
    for _ in range(6):  # the same rays and jitter every time: the loss must fall, step after step
        g = torch.Generator().manual_seed(5)
        rb, cond, rays = trainer._batch(g)
        trainer.renderer.load_fast_state({"volume_calls": 0})
        terms = trainer.losses(rb, trainer.renderer(rays, cond), g)
        trainer.optimizer.zero_grad(set_to_none=True)
        terms["total"].backward()
        if not totals:
            assert set(terms) >= {"rgb", "mask", "latent", "psnr", "hit_iou"}
            assert trainer.avatar.field.trunk[0].weight.grad.abs().sum() > 0
            assert trainer.codes.latent.grad.abs().sum() > 0
        trainer.optimizer.step()
        totals.append(float(terms["total"].detach()))
    assert np.isfinite(totals).all() and all(b < a for a, b in zip(totals, totals[1:]))
    assert totals[-1] < 0.97 * totals[0]


@pytest.mark.gl
def test_checkpoint_round_trip_and_exact_resume(ckpt, trained, tiny_dataset, tmp_path):
    assert trained.method == "nerface" and isinstance(trained.avatar, NerfaceAvatar) and trained.step == 3
    assert trained.avatar.frame_latent_dim == DEFAULT_LATENT and trained.coarse_mesh is None
    # a resumed run ends where an uninterrupted one does (the sample jitter resumes with it)
    straight = Trainer(tiny_dataset, tmp_path / "a", tiny(rays=32), progress=False)
    straight.run(iters=2)
    first = Trainer(tiny_dataset, tmp_path / "b", tiny(rays=32), progress=False)
    first.run(iters=1)
    first.close()
    resumed = Trainer(tiny_dataset, tmp_path / "b", progress=False, resume=True)
    assert resumed.renderer.fast_state() == {"volume_calls": 1}
    resumed.run(iters=2)
    for a, b in zip(straight.avatar.state_dict().values(), resumed.avatar.state_dict().values()):
        assert torch.equal(a, b)
    assert torch.equal(straight.codes.latent, resumed.codes.latent)


@pytest.mark.gl
def test_eval_reports_image_normal_and_mesh_metrics_and_no_keypoints(trained, tiny_dataset):
    from imavatar.commands.eval import metrics_markdown
    from imavatar.eval.evaluate import evaluate

    res = evaluate(trained, tiny_dataset, max_frames=1, mesh_resolution=24, progress=False)
    assert res["frames"] == 1
    for key in ("l1", "psnr", "ssim"):
        assert np.isfinite(res["face"][key]) and np.isfinite(res["mask"][key])
    assert np.isfinite(res["normal_error_deg"]) and np.isfinite(res["chamfer"]) and res["chamfer"] < 1.0
    assert res["keypoint_error_px"] is None and "not defined for nerface" in res["keypoint_note"]
    assert "not defined for nerface" in metrics_markdown(res, "nerface")


@pytest.mark.gl
def test_meshes_are_extracted_per_condition(trained, ckpt, tmp_path):
    import trimesh

    avatar = trained.avatar
    geometry = AvatarGeometry(avatar, 24)
    rest = geometry.canonical()
    assert len(rest.faces) > 50 and np.isfinite(rest.vertices).all()
    assert len(rest.visual.vertex_colors) == len(rest.vertices)
    # global and neck pose only move the level set rigidly (the field never sees them) ...
    turned = _turned(avatar, 0.5)
    moved = geometry.posed(turned)
    T = turned.transforms[0, 1].numpy()
    np.testing.assert_allclose(moved.vertices, rest.vertices @ T[:3, :3].T + T[:3, 3], atol=1e-5)
    # ... an expression changes its shape
    other = geometry.posed(_turned(avatar, 0.0, [3.0, -2.0, 2.0]))
    assert other.vertices.shape != rest.vertices.shape or not np.allclose(other.vertices, rest.vertices)
    out = tmp_path / "smile.ply"
    assert main(["mesh", str(ckpt), "--out", str(out), "--mesh-res", "24", "--set", "expr0=2", "--device", "cpu"]) == 0
    assert len(trimesh.load(out).faces) > 50


@pytest.mark.gl
def test_render_command(ckpt, tiny_dataset, tmp_path):
    out = tmp_path / "render"
    assert main(["render", str(ckpt), "--data", str(tiny_dataset), "--out", str(out), "--max-frames", "2",
                 "--res", "16", "--device", "cpu"]) == 0
    rgb = np.asarray(Image.open(out / "rgb" / "00002.png"))
    assert rgb.shape == (16, 16, 3) and rgb.std() > 0 and (out / "normal" / "00001.png").is_file()


@pytest.mark.gl
def test_viewer_implicit_view_and_labelled_rigid_mesh_view(ckpt):
    from imavatar.gl import egl_context
    from viewer.camera import OrbitCamera
    from viewer.checkpoint import load_checkpoint_source
    from viewer.headless import HeadlessViewer
    from viewer.params import AvatarState, apply_sets

    source = load_checkpoint_source(ckpt, mesh_resolution=24)
    ctx = egl_context("tests")
    try:
        assert "volume rendering" in source.implicit_label and "only the implicit view" in source.mesh_label
        cam = OrbitCamera().view((16, 12))
        img = source.render_implicit(np.zeros(50, np.float32), np.zeros(15, np.float32), cam)
        assert img.rgb.shape == (12, 16, 3) and 0.05 < img.mask.mean() < 1.0
        assert np.allclose(np.linalg.norm(img.normal[img.mask], axis=-1), 1, atol=1e-3)
        # the mesh view moves the level set with the head bone: the CPU reference of its skinning
        state = apply_sets(AvatarState(), [("neck_yaw", 0.4), ("expr0", 2.0)])
        T, _ = source.deformation_transforms(state.expression, state.pose)
        v = source.mesh().vertices
        np.testing.assert_allclose(source.posed_vertices(state.expression, state.pose),
                                   v @ T[1, :3, :3].T + T[1, :3, 3], atol=1e-5)
        side = HeadlessViewer(source, (64, 32), ctx=ctx, implicit_resolution=16).render(state, OrbitCamera(), "side")
        assert (side[:, :32] != side[0, 0]).any(-1).sum() > 20 and (side[:, 32:] != side[0, 63]).any(-1).sum() > 50
    finally:
        source.close()
        ctx.release()


@pytest.mark.gl
def test_export_refuses_with_one_clear_line(ckpt, tmp_path, capsys):
    assert main(["export", str(ckpt), "--out", str(tmp_path / "a.glb"), "--mesh-res", "16", "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "nerface" in err and "morph targets" in err
    assert not (tmp_path / "a.glb").exists()


@pytest.mark.slow
@pytest.mark.gl
def test_reproduce_grid_with_nerface(tmp_path):
    out = tmp_path / "repro"
    assert main(["reproduce", "--subjects", "builtin:0..0", "--iters-per-run", "2", "--out", str(out),
                 "--methods", "nerface", "--res", "24", "--train-frames", "4", "--test-frames", "2",
                 "--eval-frames", "1", "--rays", "96", "--eval-mesh-res", "24", "--device", "cpu", "--quiet"]) == 0
    row = json.loads((out / "table.json").read_text())["rows"][0]
    assert row["method"] == "nerface" and row["keypoint_error_px"] is None and np.isfinite(row["psnr"])
    assert "not defined for nerface" in (out / "table.md").read_text()
    grid = np.asarray(Image.open(out / "fig3_grid.png"))
    assert grid.shape == (2 * 24, 110 + 8 * 24, 3) and grid.std() > 0  # nerface + ground truth rows
