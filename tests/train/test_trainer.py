"""Training really trains (tiny), resumes exactly, and fails clearly on bad input."""
import subprocess
import sys

import numpy as np
import pytest
import torch
import trimesh

from imavatar.errors import ImavatarError
from imavatar.render.config import TracerConfig
from imavatar.train.config import TrainConfig
from imavatar.train.model_io import load_trained_avatar
from imavatar.train.trainer import Trainer

from checkpoint_faults import fill_disk

pytestmark = pytest.mark.gl


def tiny_config(**kw) -> TrainConfig:
    # the loop's own tests start from the sphere without warm-up or distance term (test_template_init.py has those)
    base = dict(resolution=32, rays=192, val_every=1000, ckpt_every=5,
                tracing=TracerConfig(mesh_refresh_every=10, mesh_resolution=40), eikonal_points=64, lr=1e-3,
                init="sphere", lr_warmup=0, flame_distance_weight=0.0)
    base.update(kw)
    return TrainConfig(**base)


def params_of(trainer) -> torch.Tensor:
    return torch.cat([p.detach().flatten() for p in trainer.avatar.parameters()])


def fixed_batch_loss(trainer, n_batches: int = 4) -> float:
    """The training objective on the same few batches, without a parameter update."""
    total = 0.0
    for k in range(n_batches):
        generator = torch.Generator().manual_seed(10_000 + k)
        rb, cond, rays = trainer._batch(generator)
        total += float(trainer.losses(rb, trainer.renderer(rays, cond), generator)["total"].detach())
    return total / n_batches


def test_tiny_training_lowers_the_loss_and_writes_a_loadable_checkpoint(tiny_dataset, tmp_path):
    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny_config(), progress=False)
    before = fixed_batch_loss(trainer)
    trainer.run(iters=30)
    after = fixed_batch_loss(trainer)
    assert after < 0.85 * before, (before, after)
    trained = load_trained_avatar(tmp_path / "run" / "ckpt.pt")
    assert trained.step == 30
    assert trained.train_expression.shape == (12, 50)
    assert (tmp_path / "run" / "scalars.csv").is_file() and (tmp_path / "run" / "val").is_dir()


def test_resume_matches_an_uninterrupted_run(tiny_dataset, tmp_path):
    straight = Trainer(tiny_dataset, tmp_path / "a", tiny_config(), progress=False)
    straight.run(iters=10)
    part = Trainer(tiny_dataset, tmp_path / "b", tiny_config(), progress=False)
    part.run(iters=5)
    resumed = Trainer(tiny_dataset, tmp_path / "b", resume=True, progress=False)
    assert resumed.step == 5
    resumed.run(iters=10)
    assert resumed.step == 10
    assert torch.allclose(params_of(straight), params_of(resumed), atol=1e-6)


def test_error_sampling_learns_its_map_and_resumes_exactly(tiny_dataset, tmp_path):
    straight = Trainer(tiny_dataset, tmp_path / "a", tiny_config(error_sampling=0.5), progress=False)
    straight.run(iters=10)
    error = straight.error_tiles.error
    assert error.min() < 0.5 and error.max() <= 1.0  # cells seen hold their error, below the start's 1
    part = Trainer(tiny_dataset, tmp_path / "b", tiny_config(error_sampling=0.5), progress=False)
    part.run(iters=5)
    resumed = Trainer(tiny_dataset, tmp_path / "b", resume=True, progress=False)
    resumed.run(iters=10)  # the map comes back with the checkpoint, so the batches are the same
    assert torch.equal(resumed.error_tiles.error, error)
    assert torch.allclose(params_of(straight), params_of(resumed), atol=1e-6)


def test_nan_steps_are_skipped_and_rolled_back(tiny_dataset, tmp_path, monkeypatch):
    monkeypatch.setenv("IMAVATAR_TEST_NAN_STEPS", "2,3,4,5,6,7")
    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny_config(), progress=False)
    trainer.run(iters=9)
    assert trainer.guard.skipped == 6 and trainer.guard.rollbacks == 1
    assert trainer.lr_scale == pytest.approx(0.5)
    assert all(torch.isfinite(p).all() for p in trainer.avatar.parameters())


def test_sphere_initialised_model_gives_a_watertight_mesh(tiny_dataset, tmp_path):
    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny_config(), progress=False)
    trainer.run(iters=1)
    out = tmp_path / "mesh.ply"
    res = subprocess.run([sys.executable, "-m", "imavatar", "mesh", str(tmp_path / "run" / "ckpt.pt"), "--out", str(out),
                          "--mesh-res", "48", "--set", "expr0=2", "--device", "cpu"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    mesh = trimesh.load(out, process=False)
    assert mesh.is_watertight and len(mesh.faces) > 100


def test_bad_inputs_give_clear_errors(tiny_dataset, tmp_path):
    with pytest.raises(ImavatarError, match="dataset folder not found"):
        Trainer(tmp_path / "nowhere", tmp_path / "run", tiny_config(), progress=False)
    with pytest.raises(ImavatarError, match="no checkpoint"):
        Trainer(tiny_dataset, tmp_path / "fresh", resume=True, progress=False)
    Trainer(tiny_dataset, tmp_path / "run", tiny_config(), progress=False).run(iters=1)
    with pytest.raises(ImavatarError, match="exists"):
        Trainer(tiny_dataset, tmp_path / "run", tiny_config(), progress=False)
    with pytest.raises(ImavatarError, match="--tracer"):
        Trainer(tiny_dataset, tmp_path / "x", tiny_config(tracer="magic"), progress=False)
    # a checkpoint whose weights belong to another model configuration
    from imavatar.train.checkpoint import load_checkpoint, save_checkpoint
    state = load_checkpoint(tmp_path / "run" / "ckpt.pt")
    state["fields"]["geometry"]["hidden"] = 7
    save_checkpoint(tmp_path / "other.pt", state)
    with pytest.raises(ImavatarError, match="do not fit"):
        load_trained_avatar(tmp_path / "other.pt")
    (tmp_path / "junk.pt").write_bytes(b"junk")
    res = subprocess.run([sys.executable, "-m", "imavatar", "eval", str(tmp_path / "junk.pt"), "--data",
                          str(tiny_dataset), "--out", str(tmp_path / "m.json")], capture_output=True, text=True)
    assert res.returncode == 2 and "junk.pt" in res.stderr and "Traceback" not in res.stderr


def test_full_disk_during_training_stops_with_one_line_and_keeps_the_checkpoint(tiny_dataset, tmp_path, monkeypatch,
                                                                                 capsys):
    from imavatar.cli import main

    run = tmp_path / "run"
    argv = ["train", "--data", str(tiny_dataset), "--out", str(run), "--iters", "2", "--res", "32", "--rays", "128",
            "--init", "sphere", "--quiet"]
    assert main(argv) == 0
    before = (run / "ckpt.pt").read_bytes()
    fill_disk(monkeypatch)  # every checkpoint write hits ENOSPC
    assert main(["train", "--data", str(tiny_dataset), "--out", str(run), "--iters", "4", "--resume", "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "No space left on device" in err[0] and "unchanged" in err[0]
    assert (run / "ckpt.pt").read_bytes() == before


def _as_version_1(path, out):
    """The checkpoint as imavatar wrote it before version 2: a full pickle holding the mesh object."""
    from imavatar.render.coarse_mesh import CoarseMesh
    from imavatar.train import checkpoint as ck

    state = ck.load_checkpoint(path)
    state["fast_path"]["mesh"] = CoarseMesh.from_state(state["fast_path"]["mesh"])
    torch.save({"format": ck.FORMAT, "version": 1, "state": state}, out)


def test_trained_checkpoints_open_weights_only_and_old_ones_when_trusted(tiny_dataset, tmp_path, capsys):
    from imavatar.cli import main

    Trainer(tiny_dataset, tmp_path / "run", tiny_config(), progress=False).run(iters=2)
    torch.load(tmp_path / "run" / "ckpt.pt", weights_only=True)  # nothing that could call code
    old = tmp_path / "old" / "ckpt.pt"
    old.parent.mkdir()
    _as_version_1(tmp_path / "run" / "ckpt.pt", old)
    mesh = ["mesh", str(old), "--out", str(tmp_path / "m.ply"), "--mesh-res", "32"]
    assert main(mesh) == 2
    assert "--trust-checkpoint" in capsys.readouterr().err
    assert main(mesh + ["--trust-checkpoint"]) == 0 and (tmp_path / "m.ply").is_file()
    with pytest.raises(ImavatarError, match="--trust-checkpoint"):
        Trainer(tiny_dataset, old.parent, resume=True, progress=False)
    resumed = Trainer(tiny_dataset, old.parent, resume=True, progress=False, trust_checkpoint=True)
    resumed.run(iters=3)  # and its next save is a safe one
    torch.load(old, weights_only=True)


def test_gradient_clipping_bounds_the_step_and_logs_the_norm_before_it(tiny_dataset, tmp_path):
    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny_config(grad_clip=1e-3), progress=False)
    scalars = trainer.train_step()
    grads = [p.grad for p in trainer.trainable_parameters() if p.grad is not None]
    clipped = float(torch.sqrt(sum((g.double() ** 2).sum() for g in grads)))
    assert scalars["grad_norm"] > 1e-3  # what the loss asked for, logged to spot spikes
    assert clipped == pytest.approx(1e-3, rel=1e-3)  # what the optimiser was given


def test_the_albedo_smoothness_term_penalises_the_albedos_change_and_reaches_the_texture_only(tiny_dataset,
                                                                                              tmp_path):
    from imavatar.models import losses as L

    a = torch.rand(50, 3)
    assert float(L.albedo_smoothness_loss(a, a)) == 0.0
    assert float(L.albedo_smoothness_loss(a, a + torch.tensor([0.1, -0.2, 0.0]))) == pytest.approx(0.3, rel=1e-5)
    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny_config(albedo_smoothness_weight=1.0), progress=False)
    assert trainer.avatar.texture.shading is not None  # the cpu preset's texture is shaded
    generator = torch.Generator().manual_seed(3)
    rb, cond, rays = trainer._batch(generator)
    out = trainer.renderer(rays, cond)
    terms = trainer.losses(rb, out, torch.Generator().manual_seed(4), cond)
    assert float(terms["albedo_smoothness"].detach()) > 0
    trainer.optimizer.zero_grad(set_to_none=True)
    terms["albedo_smoothness"].backward()
    texture_grad = sum(float(p.grad.abs().sum()) for p in trainer.avatar.texture.mlp.parameters() if p.grad is not None)
    assert texture_grad > 0
    deformer = [p.grad for p in trainer.avatar.deformer.parameters()]
    assert all(g is None or float(g.abs().sum()) == 0 for g in deformer)  # the points are not moved
    trainer.run(iters=2)  # the loop logs it (the second step may see no hit: the sphere start moves a lot at once)
    assert "albedo_smoothness" in (tmp_path / "run" / "scalars.csv").read_text().splitlines()[0].split(",")
    off = Trainer(tiny_dataset, tmp_path / "off", tiny_config(), progress=False)
    assert "albedo_smoothness" not in off.losses(rb, off.renderer(rays, cond), torch.Generator().manual_seed(4), cond)


def test_semantic_classes_steer_the_distance_term_and_the_hair_clearance(tiny_dataset, tmp_path):
    from imavatar.data import semantics as sem

    cfg = tiny_config(init="template", flame_distance_weight=100.0, template_sdf_resolution=32,
                      template_prior_resolution=16)
    trainer = Trainer(tiny_dataset, tmp_path / "run", cfg, progress=False)
    assert trainer.has_semantics and trainer.uses_clearance  # the synthetic data carries its true classes
    # the sphere holds what the cameras see, and is recorded for resumes, eval and meshes
    radius = trainer._visible_radius(trainer.dataset.split)
    assert trainer.cfg.tracing.bounding_radius == pytest.approx(max(1.2, round(radius, 3)))
    assert trainer.avatar.bounding_radius == trainer.cfg.tracing.bounding_radius
    generator = torch.Generator().manual_seed(3)
    rb, cond, rays = trainer._batch(generator)
    out = trainer.renderer(rays, cond)
    inside = out.hit[0] & rb.mask
    assert inside.sum() > 20

    def terms(label):
        rb.extras["semantic"] = torch.full_like(rb.extras["semantic"], label)
        return {k: float(v.detach()) for k, v in trainer.losses(rb, out, torch.Generator().manual_seed(4), cond).items()}

    skin, hair, cloth = terms(sem.SKIN), terms(sem.HAIR), terms(sem.CLOTH)
    assert skin["flame_distance"] > 0 and hair["flame_distance"] == 0 and cloth["flame_distance"] == 0
    # traced points on the template's skin lie within the clearance: hair pixels there are pushed out
    assert hair["hair_clearance"] > 0 and skin["hair_clearance"] == 0
    # hair and cloth get other E, P, W targets than the template's skin
    assert hair["flame"] != skin["flame"] and cloth["flame"] != skin["flame"]
    del rb.extras["semantic"]  # no classes: every hit inside the mask is skin
    plain = trainer.losses(rb, out, torch.Generator().manual_seed(4), cond)
    assert float(plain["flame_distance"].detach()) == pytest.approx(skin["flame_distance"], rel=1e-5)
    assert "hair_clearance" not in plain


def test_background_rays_beside_hair_take_the_beyond_weight(tiny_dataset, tmp_path):
    from imavatar.data import semantics as sem
    from imavatar.models import losses as L

    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny_config(mask_beyond_band=0.1), progress=False)
    generator = torch.Generator().manual_seed(3)
    rb, cond, rays = trainer._batch(generator)
    band = rb.extras["beyond_band"]
    assert band.shape == rb.mask.shape and not (band & rb.mask).any()  # background rays only
    out = trainer.renderer(rays, cond)

    def terms(within: bool) -> dict:
        rb.extras["semantic"] = torch.full_like(rb.extras["semantic"], sem.BACKGROUND)
        rb.extras["beyond_band"] = torch.full_like(band, within)
        got = trainer.losses(rb, out, torch.Generator().manual_seed(4), cond)  # the same eikonal points each time
        return {k: float(v.detach()) for k, v in got.items()}

    near, far = terms(True), terms(False)
    # within the band the surface the background rays hit is weighed as hair; misses keep --mask-weight
    hit = out.hit[0]
    surface = float(L.mask_loss(out.sdf[0], rb.mask.float(), hit & ~rb.mask & out.sdf_valid[0],
                                trainer.cfg.mask_alpha).detach())
    assert surface > 0 and near["mask_beyond"] == pytest.approx(surface, rel=1e-5)
    assert far["mask_beyond"] == 0
    assert near["total"] - far["total"] == pytest.approx((10.0 - 2.0) * surface, rel=1e-4)
    off = Trainer(tiny_dataset, tmp_path / "off", tiny_config(mask_beyond_band=0.0), progress=False)
    assert "beyond_band" not in off._batch(torch.Generator().manual_seed(3))[0].extras


def test_mask_gap_marks_the_background_rays_in_the_masks_concavities(tiny_dataset, tmp_path):
    from imavatar.data import semantics as sem

    trainer = Trainer(tiny_dataset, tmp_path / "gap", tiny_config(mask_gap=0.2), progress=False)
    generator = torch.Generator().manual_seed(5)
    idx = int(torch.randint(len(trainer.dataset), (1,), generator=torch.Generator().manual_seed(5)))
    rb = trainer._batch(generator)[0]
    item = trainer.dataset[idx]
    H, W = item["mask"].shape
    expect = sem.mask_concavities(item["mask"].numpy(), round(0.2 * max(H, W))).reshape(-1)[rb.pixel_index.numpy()]
    assert expect.any()  # the head over its shoulders has gaps at this radius
    np.testing.assert_array_equal(rb.extras["beyond_band"].numpy(), expect)
    with pytest.raises(ImavatarError, match="--mask-gap"):
        tiny_config(mask_gap=0.6).validate()


def test_the_mask_alpha_sharpens_at_its_milestones(tiny_dataset, tmp_path):
    from imavatar.models import losses as L

    trainer = Trainer(tiny_dataset, tmp_path / "run",
                      tiny_config(mask_alpha=50.0, mask_alpha_factor=2.0, mask_alpha_every=5), progress=False)
    rb, cond, rays = trainer._batch(torch.Generator().manual_seed(3))
    out = trainer.renderer(rays, cond)
    outside = ~(out.hit[0] & rb.mask) & out.sdf_valid[0]
    for step, alpha in ((0, 50.0), (4, 50.0), (5, 100.0), (12, 200.0)):
        trainer.step = step
        got = float(trainer.losses(rb, out, torch.Generator().manual_seed(4), cond)["mask"].detach())
        assert got == pytest.approx(float(L.mask_loss(out.sdf[0], rb.mask.float(), outside, alpha).detach()), rel=1e-6)
    with pytest.raises(ImavatarError, match="--mask-alpha-factor"):
        tiny_config(mask_alpha_factor=0.5).validate()


def test_edge_rays_come_from_the_frames_silhouette_edge(tiny_dataset, tmp_path):
    from imavatar.data.ray_sampling import silhouette_band

    trainer = Trainer(tiny_dataset, tmp_path / "run", tiny_config(edge_rays=0.25, edge_radius=0.05), progress=False)
    rb, _, _ = trainer._batch(torch.Generator().manual_seed(3))
    idx = int(torch.randint(len(trainer.dataset), (1,), generator=torch.Generator().manual_seed(3)))  # _batch's frame
    mask = trainer.dataset[idx]["mask"]
    band = set(silhouette_band(mask, max(1, round(0.05 * max(mask.shape)))).tolist())
    edge = round(192 * 0.25)
    assert len(rb) == 192 and set(rb.pixel_index[-edge:].tolist()) <= band
    with pytest.raises(ImavatarError, match="--edge-rays"):
        tiny_config(edge_rays=0.6, error_sampling=0.5).validate()


def test_false_hits_take_the_point_behind_them(tiny_dataset, tmp_path):
    trainer = Trainer(tiny_dataset, tmp_path / "behind", tiny_config(mask_false_hits="behind"), progress=False)
    rb, cond, rays = trainer._batch(torch.Generator().manual_seed(2))
    out = trainer.renderer(rays, cond)
    rb.mask = torch.zeros_like(rb.mask)  # every hit is false: the mask says background everywhere
    hit = out.hit[0]
    assert hit.sum() > 20
    moved = trainer._false_hits(out, rays, cond, rb)
    assert (moved.sdf[0][hit] < -1e-3).float().mean() > 0.9  # inside the surface, behind the hits
    torch.testing.assert_close(moved.sdf[0][~hit], out.sdf[0][~hit])  # misses keep their minimum
    assert moved.sdf.requires_grad and moved.x_c is out.x_c  # the surface terms keep the hits themselves
    trainer.cfg.mask_false_hits = "surface"
    assert trainer._false_hits(out, rays, cond, rb) is out
