"""The mask term's point behind a false hit (render/false_hits.py): the minimum over its samples, inside the
surface, and a gradient that a hit's own point cannot give (float64, finite differences)."""
import pytest
import torch

from render_helpers import tiny_float64_avatar
from imavatar.render import Rays, trace_dense
from imavatar.render.constraints import nonsurface_constraints
from imavatar.render.false_hits import behind_hit_points, behind_hit_sdf
from imavatar.render.implicit_grad import attach_surface_gradient
from imavatar.render.march import Marcher

H = 1e-6
WINDOW, SAMPLES = 0.1, 6


def _setup(toy_head):
    av = tiny_float64_avatar(toy_head, seed=1, skin_std=0.3, blend_std=0.01)
    expr, pose = av.head.zeros(1)
    expr[0, :3] = torch.tensor([0.8, -0.4, 0.5], dtype=torch.float64)
    pose[0, 6:9] = torch.tensor([0.2, 0.1, 0.0], dtype=torch.float64)
    o = torch.tensor([[0.0, 0.0, 4.0]], dtype=torch.float64).expand(5, 3)
    target = torch.tensor([[0.0, 0.0, 0.0], [0.15, 0.1, 0.0], [-0.2, 0.05, 0.1], [0.05, -0.25, 0.0], [0.1, 0.2, 0.05]],
                          dtype=torch.float64)
    rays = Rays(o[None], torch.nn.functional.normalize(target - o, dim=-1)[None])
    cond = av.condition(expr, pose)
    with torch.no_grad():
        tr = trace_dense(av, cond, rays)
    assert tr.hit.all()
    return av, expr, pose, rays, cond, tr


def test_the_point_is_the_minimum_of_its_samples_inside_the_surface(toy_head):
    av, _, _, rays, cond, tr = _setup(toy_head)
    rows = torch.tensor([0, 2, 3, 4])
    x_c, x_d, sdf, valid = behind_hit_points(av, cond, rays, tr.t, tr.x_c, rows, WINDOW, SAMPLES)
    assert valid.all() and (sdf < 0).all()  # inside the surface the ray entered
    o, d = rays.flat()
    march = Marcher(av, cond, o, d, torch.zeros(5, dtype=torch.long), 1024, lambda _x, r: tr.x_c[r][:, None])
    for j, r in enumerate(rows.tolist()):  # the slow reference: one sample at a time
        samples = [march.eval(tr.t[r:r + 1] + WINDOW * k / SAMPLES, torch.tensor([r])) for k in range(1, SAMPLES + 1)]
        best = min((s for s in samples if bool(s.valid)), key=lambda s: float(s.sdf))
        assert float(sdf[j]) == pytest.approx(float(best.sdf), rel=1e-10, abs=1e-12)
        torch.testing.assert_close(x_d[j], best.x_d[0])
        t = float(((x_d[j] - o[r]) * d[r]).sum())
        assert tr.t[r] < t <= tr.t[r] + WINDOW + 1e-9  # on the ray, behind the hit
        torch.testing.assert_close(av.sdf_points(x_c[j:j + 1], torch.zeros(1, dtype=torch.long), cond), sdf[j:j + 1])


def test_a_hits_own_sdf_has_no_gradient_and_the_point_behind_it_has_the_held_one(toy_head):
    av, expr, pose, rays, _, tr = _setup(toy_head)
    pose.requires_grad_(True)
    o, d = rays.flat()
    frame = torch.zeros(5, dtype=torch.long)
    rows = torch.arange(5)
    geometry = [p for n, p in av.named_parameters() if n.startswith("geometry")]

    cond = av.condition(expr, pose)
    surface = av.sdf_points(attach_surface_gradient(av, tr.x_c, frame, cond, o, d), frame, cond)
    flat = torch.autograd.grad(torch.nn.functional.softplus(20 * surface).sum(), geometry, allow_unused=True)
    assert sum(float(g.abs().sum()) for g in flat if g is not None) < 1e-9  # the constraints hold sdf at 0

    _, target, _, _ = behind_hit_points(av, cond, rays, tr.t, tr.x_c, rows, WINDOW, SAMPLES)

    def loss(grad: bool) -> torch.Tensor:
        c = av.condition(expr, pose if grad else pose.detach())
        if grad:
            return torch.nn.functional.softplus(20 * behind_hit_sdf(av, c, rays, tr.t, tr.x_c, tr.x_d, rows, WINDOW,
                                                                    SAMPLES)).sum()
        with torch.no_grad():  # the reference: the correspondence of the same deformed points, solved afresh
            x, _, _, _ = behind_hit_points(av, c, rays, tr.t, tr.x_c, rows, WINDOW, SAMPLES)
            for _ in range(30):
                F, J = nonsurface_constraints(av, x, frame, c, target)
                x = x - torch.linalg.solve(J, F[..., None])[..., 0]
            return torch.nn.functional.softplus(20 * av.sdf_points(x, frame, c)).sum()

    named = dict(av.named_parameters())
    g = torch.Generator().manual_seed(5)
    picks = [(named[k], tuple(int(torch.randint(n, (1,), generator=g)) for n in named[k].shape))
             for k in named if k.startswith(("geometry", "deformer"))][::2] + [(pose, (0, 6))]
    for p, _ in picks:
        p.grad = None
    loss(True).backward()
    moved = 0.0
    for p, idx in picks:
        analytic = 0.0 if p.grad is None else p.grad[idx].item()
        orig = p.data[idx].item()
        p.data[idx] = orig + H
        lp = loss(False).item()
        p.data[idx] = orig - H
        lm = loss(False).item()
        p.data[idx] = orig
        fd = (lp - lm) / (2 * H)
        assert abs(analytic - fd) <= 1e-6 + 1e-4 * abs(fd), (p.shape, idx, analytic, fd)
        moved += abs(analytic)
    assert moved > 0
