"""Template start and the FLAME distance term: the fit reaches the head, the term pulls towards it,
and every init option trains, resumes and evaluates."""
import pytest
import torch

from imavatar.fields.presets import FieldsConfig, preset
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject
from imavatar.models import ImplicitAvatar
from imavatar.models import losses as L
from imavatar.train import trainer as trainer_module
from imavatar.train.config import TrainConfig
from imavatar.methods import build_avatar
from imavatar.train.model_io import load_trained_avatar
from imavatar.train.template_init import cpu_threads, fit_geometry, normal_error_deg
from imavatar.morphable.template_surface import TemplateSurface
from imavatar.train.trainer import Trainer

from test_trainer import tiny_config


@pytest.fixture(scope="module")
def head():
    return MorphableHead(resolve_subject("builtin:0"))


@pytest.fixture(scope="module")
def surface(head):
    return TemplateSurface.from_head(head)


def test_template_fit_reaches_the_canonical_surface_in_seconds(head, surface):
    torch.manual_seed(0)
    avatar = ImplicitAvatar.from_preset(head, "cpu")
    before = normal_error_deg(avatar, surface)
    with cpu_threads(1):  # as the trainer runs it
        report = fit_geometry(avatar, surface, steps=100, generator=torch.Generator().manual_seed(0), batch=1024)
    # measured: ~39 deg for the sphere, ~12.7 deg after these 100 steps (7 s on one core)
    assert before > 30
    assert report["normal_error_deg"] < 15, report


def test_flame_distance_is_zero_on_the_template_and_pulls_towards_it(surface):
    pts, normals, _, _ = surface.sample(256, torch.Generator().manual_seed(3))
    on = surface.squared_distance(pts).sqrt()
    assert float(on.max()) < 2e-3  # a fraction of a mm in FLAME units (scene = FLAME x 4)
    off = 0.03
    # keep the samples whose offset point is nearest to its own patch (not across the lips or an ear)
    keep = (surface.squared_distance(pts + off * normals).sqrt() - off).abs() < 0.1 * off
    assert keep.float().mean() > 0.8
    pts, normals = pts[keep], normals[keep]
    x = (pts + off * normals).requires_grad_(True)
    loss = L.flame_distance_loss(surface.squared_distance(x), len(x))  # normalised by the rays: a mean here
    assert float(loss.detach()) == pytest.approx(off ** 2, rel=0.15)
    grad, = torch.autograd.grad(loss, x)
    # analytic: d/dx mean(d^2) = 2 d n / N, pointing away from the surface (descent moves towards it)
    # (a few points near creases are nearer a neighbouring patch, whose normal differs)
    assert (torch.nn.functional.cosine_similarity(grad, normals, dim=-1) > 0.95).float().mean() > 0.95
    assert grad.norm(dim=-1).median() == pytest.approx(2 * off / len(pts), rel=0.15)
    # and a finite difference along the normal agrees with the gradient
    h = 1e-3
    with torch.no_grad():
        x0 = x[:1].detach()
        n0 = normals[:1]
        fd = (surface.squared_distance(x0 + h * n0) - surface.squared_distance(x0 - h * n0)) / (2 * h)
    assert float(fd) == pytest.approx(float((grad[0] * len(pts) * n0[0]).sum()), rel=0.05)


@pytest.mark.gl
@pytest.mark.parametrize("init, distance, deformation, geometry, parts", [
    ("template", 10.0, "prior", "prior", False), ("template", 10.0, "prior", "prior", True),
    ("template", 10.0, "prior", "fit", False), ("template", 10.0, "distill", "fit", False),
    ("sphere", 0.0, "prior", "prior", False)])
def test_every_init_trains_saves_resumes_and_evaluates(tiny_dataset, tmp_path, init, distance, deformation,
                                                       geometry, parts, monkeypatch):
    from imavatar.eval.evaluate import evaluate

    cfg = tiny_config(init=init, init_geometry_steps=20, init_deformation_steps=10, lr_warmup=3, resolution=0,
                      flame_distance_weight=distance, deformation_init=deformation, grad_clip=5.0,
                      geometry_init=geometry, template_sdf_resolution=48, template_sdf_parts=parts,
                      geometry_lr_factor=0.5 if parts else 1.0, sdf_residual_beta=10.0 if parts else 100.0,
                      template_sdf_gradient="node" if parts else "cell")
    trainer = Trainer(tiny_dataset, tmp_path / "run", cfg, progress=False)
    scalars = trainer.run(iters=3)
    assert ("flame_distance" in scalars) == (cfg.flame_distance_weight > 0)
    # a resume continues from the checkpoint and never fits the template again
    monkeypatch.setattr(trainer_module, "initialise_from_template",
                        lambda *a, **k: pytest.fail("resume re-ran the template init"))
    resumed = Trainer(tiny_dataset, tmp_path / "run", resume=True, progress=False)
    assert resumed.cfg == trainer.cfg and resumed.step == 3
    resumed.run(iters=5)
    trained = load_trained_avatar(tmp_path / "run" / "ckpt.pt")
    assert trained.config["init"] == init and trained.config["resolution"] == 32  # 0 became the data's size
    # the template prior is part of the architecture: the trainer, its resume and the saved avatar agree
    has_prior = init == "template" and deformation == "prior"
    has_sdf = init == "template" and geometry == "prior"
    for avatar in (trainer.avatar, resumed.avatar, trained.avatar):
        assert (avatar.deformer.field.prior is not None) == has_prior
        assert (avatar.geometry.prior is not None) == has_sdf
        assert not has_sdf or (avatar.geometry.prior.part_grid.shape[0] > 0) == parts  # the eyeballs' own grids
        assert not has_sdf or avatar.geometry.prior.gradient == cfg.template_sdf_gradient
        assert not has_sdf or (avatar.geometry.prior.face_resolution > 0) == parts  # the face grid comes with parts
        assert avatar.geometry.cfg.residual_on_parts == (not (has_sdf and parts))  # the eyes keep the template's
        assert avatar.geometry.activation.beta == (cfg.sdf_residual_beta if has_sdf else 100.0)
    x = torch.rand(64, 3) * 0.6 - 0.3
    with torch.no_grad():
        assert torch.allclose(resumed.avatar.deformer.field(x).bases, trained.avatar.deformer.field(x).bases)
        assert torch.allclose(resumed.avatar.geometry.sdf(x), trained.avatar.geometry.sdf(x))
    assert "grad_norm" in resumed.run(iters=6)
    metrics = evaluate(trained, tiny_dataset, max_frames=1, mesh_resolution=32, progress=False)
    assert metrics["frames"] == 1


@pytest.mark.parametrize("region, init", [("template", "template"), ("cube", "template"), ("template", "sphere")])
def test_eikonal_points_lie_in_the_template_sdfs_box_or_the_bounding_cube(tiny_dataset, tmp_path, region, init):
    cfg = tiny_config(init=init, template_sdf_resolution=24, eikonal_region=region, eikonal_points=256)
    trainer = Trainer(tiny_dataset, tmp_path / "run", cfg, progress=False)
    seen = []
    original = trainer.avatar.sdf_gradient

    def spy(x, *args, **kwargs):
        seen.append(x.detach().clone())
        return original(x, *args, **kwargs)
    trainer.avatar.sdf_gradient = spy
    trainer.run(iters=1)
    eikonal = [x for x in seen if x.shape == (256, 3)]  # the term's call (the others are traced points)
    assert len(eikonal) == 1
    pts = eikonal[0]
    r = trainer.renderer.config.bounding_radius
    if init == "template" and region == "template":
        prior = trainer.avatar.geometry.prior
        assert ((pts >= prior.lo) & (pts <= prior.hi)).all()
        # where the start's field is a distance function: (|grad| - 1)^2 measured 0.0015 at the first step
        # here against 0.019 beyond the box
        assert pts.abs().max() < r
    else:  # IDR's cube, as before the option (the sphere start has no box)
        assert (pts.abs() <= r).all() and pts.abs().max() > 0.9 * r
        assert init == "sphere" or not ((pts >= trainer.avatar.geometry.prior.lo)
                                        & (pts <= trainer.avatar.geometry.prior.hi)).all()


@pytest.mark.gl
def test_sphere_init_keeps_the_papers_start(tiny_dataset, tmp_path):
    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny_config(init="sphere"), progress=False)
    torch.manual_seed(0)
    fresh = build_avatar(trainer.spec, trainer.cfg.preset)
    for a, b in zip(trainer.avatar.parameters(), fresh.parameters()):
        assert torch.equal(a, b)
    assert trainer.renderer.mesh is None  # nothing was traced or fitted yet


def test_checkpoints_without_the_new_options_keep_their_old_behaviour():
    old = TrainConfig().to_dict()
    for key in ("init", "flame_distance_weight", "lr_warmup", "deformation_init", "grad_clip", "geometry_init",
                "template_prior_sampling", "template_sdf_smooth", "template_sdf_parts", "template_sdf_gradient",
                "template_sdf_face", "eikonal_region", "sdf_residual_on_parts"):
        old.pop(key)
    cfg = TrainConfig.from_dict(old)
    assert (cfg.init, cfg.flame_distance_weight, cfg.lr_warmup, cfg.deformation_init, cfg.grad_clip,
            cfg.geometry_init, cfg.template_prior_sampling, cfg.template_sdf_smooth, cfg.template_sdf_parts,
            cfg.template_sdf_gradient, cfg.template_sdf_face, cfg.eikonal_region, cfg.sdf_residual_on_parts) == (
        "sphere", 0.0, 0, "distill", 0.0, "fit", "vertex", 0, False, "cell", 0.0, "cube", True)
    assert TrainConfig.from_dict(TrainConfig().to_dict()) == TrainConfig()
    # the architecture a checkpoint stored before the prior's sampling was a choice: nearest vertices
    stored = preset("cpu").to_dict()
    del stored["deformation"]["prior_sampling"], stored["geometry"]["template_sdf_smooth"]
    del stored["geometry"]["template_sdf_gradient"], stored["geometry"]["template_sdf_face"]
    del stored["geometry"]["residual_on_parts"]
    old_fields = FieldsConfig.from_dict(stored)
    assert old_fields.deformation.prior_sampling == "vertex" and old_fields.geometry.template_sdf_smooth == 0
    assert old_fields.geometry.template_sdf_gradient == "cell" and old_fields.geometry.template_sdf_face == 0.0
    assert old_fields.geometry.residual_on_parts


def test_flat_configs_map_to_the_nested_tracer_settings():
    from imavatar.render.config import TracerConfig

    flat = {k: v for k, v in TrainConfig().to_dict().items() if k != "tracing"}
    flat.update(mesh_refresh_every=7, mesh_resolution=48)  # the keys checkpoints held before `tracing`
    cfg = TrainConfig.from_dict(flat)
    assert cfg.tracing == TracerConfig(mesh_refresh_every=7, mesh_resolution=48) and cfg.tracer == "fast"
    del flat["mesh_refresh_every"], flat["mesh_resolution"]
    assert TrainConfig.from_dict(flat).tracing == TracerConfig(mesh_refresh_every=100)  # training's own default


def test_bad_init_is_one_clear_line():
    from imavatar.errors import ImavatarError

    with pytest.raises(ImavatarError, match="--init must be one of"):
        TrainConfig(init="mesh").validate()


@pytest.mark.parametrize("kw, message", [(dict(deformation_init="grid"), "--deformation-init must be one of"),
                                         (dict(template_prior_resolution=1), "--template-prior-resolution"),
                                         (dict(grad_clip=-1.0), "--grad-clip"),
                                         (dict(geometry_init="mesh"), "--geometry-init must be one of"),
                                         (dict(template_sdf_resolution=1), "--template-sdf-resolution"),
                                         (dict(geometry_lr_factor=0.0), "--geometry-lr-factor must be positive"),
                                         (dict(sdf_residual_scale=-1.0), "--sdf-residual-scale must be >= 0"),
                                         (dict(sdf_residual_beta=0.0), "--sdf-residual-beta must be positive"),
                                         (dict(template_sdf_smooth=5), "--template-sdf-smooth must be 0-3"),
                                         (dict(template_prior_sampling="node"), "--template-prior-sampling must be"),
                                         (dict(template_sdf_gradient="cubic"), "--template-sdf-gradient must be one of"),
                                         (dict(template_sdf_face=2.0), "--template-sdf-face must be in"),
                                         (dict(eikonal_region="sphere"), "--eikonal-region must be one of"),
                                         (dict(albedo_smoothness_weight=-1.0), "--albedo-smoothness-weight"),
                                         (dict(albedo_smoothness_points=0), "--albedo-smoothness-points must be >= 1"),
                                         (dict(albedo_smoothness_radius=0.0), "--albedo-smoothness-radius must be")])
def test_bad_deformation_start_is_one_clear_line(kw, message):
    from imavatar.errors import ImavatarError

    with pytest.raises(ImavatarError, match=message):
        TrainConfig(**kw).validate()


def test_the_geometry_network_learns_at_its_own_rate_and_the_default_keeps_the_old_groups(head):
    from imavatar.train.template_init import parameter_groups

    avatar = ImplicitAvatar.from_preset(head, "cpu")
    shape = {id(p) for p in avatar.geometry.parameters()}
    slow = parameter_groups(avatar, 10.0, 25.0, geometry_lr_factor=0.1)
    geo = [g for g in slow if g["lr_factor"] == 0.1]
    assert len(geo) == 1 and {id(p) for p in geo[0]["params"]} == shape
    assert not any(id(p) in shape for g in slow if g is not geo[0] for p in g["params"])
    # at 1x the network stays in the base group, as optimiser states saved before the factor hold it
    plain = parameter_groups(avatar, 10.0, 25.0)
    assert [g["lr_factor"] for g in plain] == [1.0, 25.0]
    assert sum(len(g["params"]) for g in plain) == sum(len(g["params"]) for g in slow)


def test_a_residual_scale_of_zero_keeps_the_templates_surface_while_the_features_learn(tiny_dataset, tmp_path):
    cfg = tiny_config(init="template", template_sdf_resolution=24, sdf_residual_scale=0.0, init_deformation_steps=0)
    trainer = Trainer(tiny_dataset, tmp_path / "run", cfg, progress=False)
    geometry = trainer.avatar.geometry
    before = [p.detach().clone() for p in geometry.layers.parameters()]
    trainer.run(iters=3)
    x = torch.rand(256, 3) * 0.8 - 0.4
    with torch.no_grad():
        assert torch.equal(geometry.sdf(x), geometry.prior(x))  # the surface is the baked template's
    assert any(not torch.equal(a, b) for a, b in zip(before, geometry.layers.parameters()))  # the features learn
