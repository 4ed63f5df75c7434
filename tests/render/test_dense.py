import torch
from torch import nn

from imavatar.fields import SphereSDF, preset
from imavatar.models import ImplicitAvatar
from imavatar.render import Rays, TracerConfig, trace_dense


def analytic_sphere(o, d, center, radius):
    """-> hit [M], first-hit distance [M], distance of the ray line to the centre [M]"""
    oc = o - torch.as_tensor(center, dtype=o.dtype)
    b = (oc * d).sum(-1)
    line = (oc - b[:, None] * d).norm(dim=-1)
    disc = radius ** 2 - line ** 2
    return disc > 0, -b - disc.clamp_min(0).sqrt(), line


class ScaledSDF(nn.Module):
    """1.5x a sphere sdf: same surface, but sphere tracing steps overshoot into it."""

    def __init__(self, inner):
        super().__init__()
        self.inner, self.feature_dim, self.latent_dim = inner, inner.feature_dim, 0

    def forward(self, x, latent=None):
        sdf, feat = self.inner(x)
        return 1.5 * sdf, feat


def _check_sphere(tr, rays, center, radius, tol=1e-3):
    o, d = rays.flat()
    hit, t, line = analytic_sphere(o, d, center, radius)
    clear = (line - radius).abs() > 0.01  # leave out rays grazing the silhouette
    assert (tr.hit == hit)[clear].all()
    both = tr.hit & hit
    assert both.sum() > 20
    assert (tr.t - t)[both].abs().max() < tol
    return hit, line


def test_identity_deformation_hits_sphere_at_analytic_depth(camera, toy_head):
    world_mat, K = camera(24)
    av = ImplicitAvatar(toy_head, preset("cpu"), geometry=SphereSDF(0.5, feature_dim=32))
    cond = av.canonical_condition()  # canonical pose: identity deformation
    rays = Rays.full_image(world_mat, K, 24, 24)
    for cfg in (TracerConfig(), TracerConfig(sphere_steps=0)):  # sphere tracing, sampling only
        _check_sphere(trace_dense(av, cond, rays, cfg), rays, (0, 0, 0), 0.5)
    overshoot = ImplicitAvatar(toy_head, preset("cpu"), geometry=ScaledSDF(SphereSDF(0.5, feature_dim=32)))
    _check_sphere(trace_dense(overshoot, cond, rays, TracerConfig(sphere_safety=1.0)), rays, (0, 0, 0), 0.5)


def test_neck_rotation_rotates_the_sphere_rigidly(camera, toy_head):
    world_mat, K = camera(24)
    center, radius = torch.tensor([0.05, 0.1, 0.15]), 0.3
    av = ImplicitAvatar(toy_head, preset("cpu"), geometry=SphereSDF(radius, center.tolist(), feature_dim=32))
    with torch.no_grad():  # every point skinned to the neck
        av.deformer.field.skinning.bias.copy_(torch.tensor([0.0, 1.0, 0.0, 0.0, 0.0]))
    expr, pose = toy_head.canonical_condition(1)
    pose[0, 3:6] = torch.tensor([0.25, 0.6, 0.0])
    cond = av.condition(expr, pose)
    T = cond.transforms[0, 1]
    moved = T[:3, :3] @ center + T[:3, 3]
    assert (moved - center).norm() > 0.1
    rays = Rays.full_image(world_mat, K, 24, 24)
    _check_sphere(trace_dense(av, cond, rays), rays, moved, radius)


def test_misses_return_the_minimum_sdf_sample(camera, toy_head):
    world_mat, K = camera(16, focal=1.5)
    av = ImplicitAvatar(toy_head, preset("cpu"), geometry=SphereSDF(0.3, feature_dim=32))
    cond = av.canonical_condition()
    rays = Rays.full_image(world_mat, K, 16, 16)
    tr = trace_dense(av, cond, rays)
    o, d = rays.flat()
    hit, _, line = analytic_sphere(o, d, (0, 0, 0), 0.3)
    miss = ~tr.hit & ~hit
    assert miss.sum() > 50 and tr.valid[miss].all()
    # the min of |x| - r along the ray is the line distance minus r, at the closest point
    assert ((tr.sdf - (line - 0.3))[miss].abs() < 5e-3).all()
    closest = -(o * d).sum(-1)
    assert ((tr.t - closest)[miss].abs() < 0.05).all()
    torch.testing.assert_close(tr.x_d, o + tr.t[:, None] * d)


def test_rays_outside_the_bounding_sphere_get_the_closest_point(camera, toy_head):
    av = ImplicitAvatar(toy_head, preset("cpu"), geometry=SphereSDF(0.3, feature_dim=32))
    o = torch.tensor([[[0.0, 2.0, 4.0], [0.0, 0.0, 4.0]]])
    d = torch.tensor([[[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]])
    tr = trace_dense(av, av.canonical_condition(), Rays(o, d))
    assert tr.hit.tolist() == [False, True]
    torch.testing.assert_close(tr.x_d[0], torch.tensor([0.0, 2.0, 0.0]))
    assert abs(tr.sdf[0].item() - 1.7) < 1e-5 and abs(tr.t[1].item() - 3.7) < 1e-3
