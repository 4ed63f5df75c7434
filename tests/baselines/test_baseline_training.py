"""Every baseline trains a few steps, round-trips through its checkpoint, evaluates and meshes."""
import numpy as np
import pytest
import torch

from imavatar.methods import SURFACE_BASELINES as BASELINES
from imavatar.eval.evaluate import evaluate
from imavatar.extract.avatar_mesh import AvatarGeometry, bake_mesh, canonical_mesh, posed_trimesh
from imavatar.render.config import TracerConfig
from imavatar.render.rays import Rays
from imavatar.render.renderer import Renderer
from imavatar.train.config import TrainConfig
from imavatar.train.model_io import load_trained_avatar
from imavatar.train.trainer import Trainer

pytestmark = pytest.mark.gl

# the unpatched trainer's FLAME loss reads E, P, W; D-Net's displacement term needs avatar.flame_loss
FLAME_VIA_TRAINER = {"cnet", "fwdskin", "bmorph"}


def tiny(method: str, **kw) -> TrainConfig:
    base = dict(method=method, resolution=32, rays=128, val_every=1000, ckpt_every=1000,
                tracing=TracerConfig(mesh_refresh_every=10, mesh_resolution=24), eikonal_points=32, lr=1e-3,
                init="sphere")  # the template start has its own tests (tests/train/test_template_init.py)
    if method not in FLAME_VIA_TRAINER:
        base["flame_weight"] = 0.0
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.slow
@pytest.mark.parametrize("method", BASELINES)
def test_baseline_trains_round_trips_and_evaluates(method, tiny_dataset, tmp_path):
    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny(method), progress=False)
    scalars = trainer.run(iters=2)
    assert np.isfinite(scalars["total"])
    trained = load_trained_avatar(tmp_path / "run" / "ckpt.pt")
    assert trained.method == method and type(trained.avatar) is type(trainer.avatar)
    for a, b in zip(trained.avatar.state_dict().values(), trainer.avatar.state_dict().values()):
        assert torch.equal(a, b)
    res = evaluate(trained, tiny_dataset, max_frames=1, mesh_resolution=24, progress=False)
    assert res["frames"] == 1 and np.isfinite(res["keypoint_error_px"])
    assert res["mask"]["l1"] is not None and "bins" in res
    baked = bake_mesh(trained.avatar, canonical_mesh(trained.avatar, 24))
    mesh = posed_trimesh(trained.avatar, baked, trained.avatar.condition(*trained.avatar.head.canonical_condition()))
    assert len(mesh.faces) > 50 and np.isfinite(mesh.vertices).all()


@pytest.mark.parametrize("method", ["fwdskin", "bmorph", "dnet"])
def test_supervised_baselines_expose_their_flame_terms_with_gradients(method, tiny_dataset, tmp_path):
    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny(method), progress=False)
    rb, cond, rays = trainer._batch(torch.Generator().manual_seed(3))
    out = trainer.renderer(rays, cond)
    assert out.hit.any()
    fields = {k: v[0] for k, v in out.fields.items()}
    gt, near = trainer.pseudo_gt(out.x_c[0])
    valid = out.hit[0]  # every hit: the plumbing, not the pseudo-GT distance, is under test
    own = getattr(trainer.avatar, "flame_loss", None)
    if own is not None:
        loss = own(fields, gt, valid, valid.shape[0], trainer.cfg)
    else:
        from imavatar.models.losses import flame_loss
        loss = flame_loss(fields, gt, valid, valid.shape[0], 1000.0, 1000.0, 0.1)
    loss.backward()
    grads = [p.grad for p in trainer.avatar.deformer.parameters() if p.grad is not None]
    assert float(loss.detach()) > 0 and grads and any(g.abs().sum() > 0 for g in grads)


@pytest.mark.parametrize("method", ["cnet", "fwdskin"])
def test_conditioned_baselines_mesh_each_frames_own_surface(method, tiny_dataset, tmp_path):
    """Their sdf reads the expression: a frame's mesh is its own level set, not the canonical one moved."""
    av = Trainer(tiny_dataset, tmp_path / "run", tiny(method), progress=False).avatar.eval()
    with torch.no_grad():  # the geometric init gives the code inputs zero weight: give them some
        gen = torch.Generator().manual_seed(0)
        geo_net = av.geometry
        for p in geo_net.layers[0].parameters():
            if p.ndim == 2 and p.shape[1] == geo_net.d_in:
                p[:, -geo_net.latent_dim:] += 0.0005 * torch.randn(p.shape[0], geo_net.latent_dim, generator=gen)
    geo = AvatarGeometry(av, 32)
    assert geo.per_condition
    cond = av.condition(torch.full((1, 50), 3.0), torch.zeros(1, 15))  # zero pose: deformed = field space
    own = geo.posed(cond)
    moved = posed_trimesh(av, bake_mesh(av, canonical_mesh(av, 32)), cond)

    def level(mesh):
        v = torch.as_tensor(np.asarray(mesh.vertices), dtype=av.dtype)
        with torch.no_grad():
            return av.sdf_points(v, torch.zeros(len(v), dtype=torch.long), cond).abs().mean().item()

    voxel = 2 * 1.2 / 31
    assert level(own) < 0.1 * voxel < level(moved), (level(own), level(moved))
