"""Eq. 6: the deformed normal against finite differences of the deformed surface."""
import torch

from render_helpers import tiny_float64_avatar
from imavatar.render import deformed_normal


def _avatar(toy_head):
    av = tiny_float64_avatar(toy_head, seed=1, skin_std=0.5, blend_std=0.05)
    expr, pose = av.head.zeros(1)
    expr[0, :3] = torch.tensor([2.0, -1.0, 1.5], dtype=torch.float64)
    pose[0, 3:9] = torch.tensor([0.3, -0.4, 0.1, 0.4, 0.0, 0.0], dtype=torch.float64)
    return av, av.condition(expr, pose)


def test_deformed_normal_matches_finite_differences(toy_head):
    av, cond = _avatar(toy_head)
    x = 0.5 * torch.nn.functional.normalize(torch.randn(20, 3, dtype=torch.float64), dim=-1)
    frame = torch.zeros(20, dtype=torch.long)
    n = av.surface_attributes(x, frame, cond)["normal"]
    _, _, grad = av.sdf_gradient(x, frame, cond)
    # two canonical tangents of the level set through x, pushed through w by central differences
    g = torch.nn.functional.normalize(grad, dim=-1)
    t1 = torch.nn.functional.normalize(torch.cross(g, torch.randn_like(g), dim=-1), dim=-1)
    t2 = torch.cross(g, t1, dim=-1)
    h = 1e-6
    w = lambda p: av.deformer.forward_points(p, frame, cond)  # noqa: E731
    d1 = (w(x + h * t1) - w(x - h * t1)) / (2 * h)
    d2 = (w(x + h * t2) - w(x - h * t2)) / (2 * h)
    n_fd = torch.nn.functional.normalize(torch.cross(d1, d2, dim=-1), dim=-1)
    # orient like the sdf gradient: outwards = increasing sdf, i.e. along w's push of grad
    d_out = (w(x + h * g) - w(x - h * g)) / (2 * h)
    n_fd = n_fd * torch.sign((n_fd * d_out).sum(-1, keepdim=True))
    torch.testing.assert_close(n, n_fd, atol=1e-7, rtol=0)
    # and the deformation is far from rigid here: the normal is not the rotated canonical one
    R = (cond.transforms[0, :, :3, :3] * av.deformer.field(x).W[:, :, None, None]).sum(1)
    rotated = torch.nn.functional.normalize((R @ g[..., None])[..., 0], dim=-1)
    assert (n - rotated).norm(dim=-1).max() > 1e-3


def test_rigid_deformation_rotates_the_normal():
    R = torch.linalg.matrix_exp(torch.tensor([[0, -0.3, 0.2], [0.3, 0, -0.1], [-0.2, 0.1, 0]], dtype=torch.float64))
    g = torch.randn(6, 3, dtype=torch.float64)
    n = deformed_normal(g, R.expand(6, 3, 3))
    torch.testing.assert_close(n, torch.nn.functional.normalize(g @ R.t(), dim=-1))
