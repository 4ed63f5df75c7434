import pytest
import torch

from imavatar.data.camera import pixel_grid
from imavatar.errors import ImavatarError
from imavatar.fields import SphereSDF, preset
from imavatar.models import ImplicitAvatar
from imavatar.render import Rays, Renderer, render_image


def _rays(camera, B=2, n=128, S=24):
    world_mat, K = camera(S)
    torch.manual_seed(0)
    uv = torch.rand(B, n, 2) * S
    return Rays.from_pixels(uv, world_mat.expand(B, 3, 4), K.expand(B, 3, 3), (S, S))


def _field_grads(av):
    return {name: sum(float(p.grad.abs().sum()) for p in module.parameters() if p.grad is not None)
            for name, module in (("geometry", av.geometry), ("deformation", av.deformer), ("texture", av.texture))}


@pytest.mark.gl
@pytest.mark.parametrize("method", ["fast", "dense"])
def test_training_step_reaches_all_three_fields(camera, toy_head, method):
    torch.manual_seed(0)
    av = ImplicitAvatar.from_preset(toy_head, "cpu")
    with torch.no_grad():
        av.deformer.field.skinning.weight.normal_(0, 0.3)
    expr, pose = toy_head.zeros(2)
    pose[:, 6] = torch.tensor([0.3, 0.1])
    expr[:, 0] = torch.tensor([1.0, -1.0])
    cond = av.condition(expr, pose)
    rays = _rays(camera, S=24, n=96)
    out = Renderer(av, method)(rays, cond)
    assert out.hit.shape == (2, 96) and out.rgb.shape == (2, 96, 3) and out.fields["E"].shape == (2, 96, 50, 3)
    hit = out.hit
    assert 0 < hit.sum() < hit.numel()
    assert ((out.normal[hit].norm(dim=-1) - 1).abs() < 1e-4).all()
    logits = -50 * out.sdf[out.sdf_valid]
    loss = (out.rgb[hit] - 0.5).abs().mean() \
        + torch.nn.functional.binary_cross_entropy_with_logits(logits, torch.zeros_like(logits)) \
        + 1000 * out.fields["E"][hit].pow(2).mean()
    loss.backward()
    grads = _field_grads(av)
    assert all(g > 0 for g in grads.values()), grads


@pytest.mark.gl
def test_eval_outputs_are_detached_and_images_follow_conventions(camera, toy_head):
    av = ImplicitAvatar(toy_head, preset("cpu"), geometry=SphereSDF(0.5, feature_dim=32))
    cond = av.canonical_condition()
    world_mat, K = camera(16)
    with torch.no_grad():
        out = Renderer(av, "fast")(Rays.from_pixels(pixel_grid(16, 16)[None], world_mat[None], K[None], (16, 16)), cond)
    assert not out.rgb.requires_grad and not out.sdf.requires_grad
    img = render_image(av, cond, world_mat, K, 16, 16, background=(0.0, 1.0, 0.0))
    assert img["rgb"].shape == (16, 16, 3) and img["mask"].shape == (16, 16)
    assert img["mask"][8, 8] and not img["mask"][0, 0]
    torch.testing.assert_close(img["rgb"][0, 0], torch.tensor([0.0, 1.0, 0.0]))
    # z-depth of the sphere's front at the image centre: camera at z = 4, surface at z = 0.5
    assert abs(img["depth"][8, 8].item() - 3.5) < 5e-3 and img["depth"][0, 0] == 0
    # camera-frame normal at the centre faces the camera (+z)
    assert img["normal"][8, 8, 2] > 0.99
    torch.testing.assert_close(img["mask"].reshape(-1), out.hit[0])


def test_bake_gives_per_vertex_fields(toy_head):
    av = ImplicitAvatar.from_preset(toy_head, "cpu")
    verts = 0.6 * torch.nn.functional.normalize(torch.randn(50, 3), dim=-1)
    baked = av.bake(verts)
    assert baked["E"].shape == (50, 50, 3) and baked["P"].shape == (50, 36, 3) and baked["W"].shape == (50, 5)
    assert baked["rgb"].shape == (50, 3) and ((baked["normal"].norm(dim=-1) - 1).abs() < 1e-4).all()
    # the canonical-pose normal of a sphere-like field points outwards
    assert ((baked["normal"] * verts).sum(-1) > 0).float().mean() > 0.9


@pytest.mark.gl
def test_latent_code_conditions_geometry(camera, toy_head):
    torch.manual_seed(0)
    av = ImplicitAvatar.from_preset(toy_head, "cpu", latent_dim=4)
    with torch.no_grad():  # the sphere initialisation ignores the code; give it some weight
        for p in av.geometry.parameters():
            p.add_(0.01 * torch.randn_like(p))
    expr, pose = toy_head.zeros(2)
    latent = torch.zeros(2, 4, requires_grad=True)
    cond = av.condition(expr, pose, latent)
    out = Renderer(av, "fast")(_rays(camera, n=64), cond)
    (out.rgb[out.hit].sum() + out.sdf[out.sdf_valid].sum()).backward()
    assert latent.grad.abs().sum() > 0


def test_bad_inputs(camera, toy_head):
    av = ImplicitAvatar.from_preset(toy_head, "cpu")
    with pytest.raises(ImavatarError, match="method"):
        Renderer(av, "marching")
    with pytest.raises(ImavatarError, match="frame"):
        Renderer(av, "dense").trace(_rays(camera, B=2, n=4), av.canonical_condition(1))
    with pytest.raises(ImavatarError, match="single-frame"):
        render_image(av, av.canonical_condition(2), *camera(8), 8, 8)
    with pytest.raises(ImavatarError, match="origins and dirs"):
        Rays(torch.zeros(1, 4, 3), torch.zeros(1, 5, 3))


def test_tracer_config_round_trip_and_unknown_keys():
    from imavatar.render import TracerConfig
    cfg = TracerConfig(n_samples=32, bounding_center=(0.0, 0.1, 0.0))
    data = cfg.to_dict()
    data["bounding_center"] = list(data["bounding_center"])  # as stored in JSON
    assert TracerConfig.from_dict(data) == cfg
    with pytest.raises(ImavatarError, match="unknown TracerConfig option"):
        TracerConfig.from_dict({"samples": 3}, "ckpt.pt")
