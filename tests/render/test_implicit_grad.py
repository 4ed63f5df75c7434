"""Eq. 10: analytic gradients of the canonical point against central finite differences (float64)."""
import torch

from render_helpers import tiny_float64_avatar
from imavatar.render import Rays, TracerConfig, trace_dense
from imavatar.render.constraints import nonsurface_constraints
from imavatar.render.fast import refine_surface
from imavatar.render.implicit_grad import attach_nonsurface_gradient, attach_surface_gradient

H = 1e-6
TIGHT = TracerConfig(newton_steps=60, newton_tol=1e-13)


def _tiny(toy_head):
    av = tiny_float64_avatar(toy_head, seed=0, skin_std=0.3, blend_std=0.01)
    with torch.no_grad():
        for p in av.texture.parameters():
            p.add_(0.1 * torch.randn_like(p))
    expr, pose = av.head.zeros(1)
    expr[0, :5] = torch.tensor([1.0, -0.5, 0.8, 0.3, -1.0], dtype=torch.float64)
    pose[0, 3:9] = torch.tensor([0.1, 0.2, 0.0, 0.3, 0.0, 0.05], dtype=torch.float64)
    return av, expr, pose.requires_grad_(True)


def _rays():
    o = torch.tensor([[0.0, 0.0, 4.0]], dtype=torch.float64).expand(4, 3)
    target = torch.tensor([[0.0, 0.0, 0.0], [0.15, 0.1, 0.0], [-0.2, 0.05, 0.1], [0.05, -0.25, 0.0]],
                          dtype=torch.float64)
    d = torch.nn.functional.normalize(target - o, dim=-1)
    return o, d


def _picks(av, pose):
    """A few scalar entries of every kind of parameter (geometry, deformation, texture, pose)."""
    named = dict(av.named_parameters())
    keys = [k for k in named if k.startswith(("geometry", "deformer", "texture"))]
    g = torch.Generator().manual_seed(3)
    picks = [(named[k], tuple(int(torch.randint(n, (1,), generator=g)) for n in named[k].shape))
             for k in keys[::2]]
    picks += [(pose, (0, 4)), (pose, (0, 6))]
    return picks


def _fd_check(loss_fn, picks):
    for p in [q for q, _ in picks]:
        p.grad = None
    loss_fn(grad=True).backward()
    for p, idx in picks:
        analytic = 0.0 if p.grad is None else p.grad[idx].item()
        orig = p.data[idx].item()
        p.data[idx] = orig + H
        lp = loss_fn(grad=False).item()
        p.data[idx] = orig - H
        lm = loss_fn(grad=False).item()
        p.data[idx] = orig
        fd = (lp - lm) / (2 * H)
        assert abs(analytic - fd) <= 1e-6 + 1e-4 * abs(fd), (p.shape, idx, analytic, fd)
    return [p.grad for p, _ in picks]


def test_surface_point_gradient_matches_finite_differences(toy_head):
    av, expr, pose = _tiny(toy_head)
    o, d = _rays()
    frame = torch.zeros(4, dtype=torch.long)
    with torch.no_grad():
        start = trace_dense(av, av.condition(expr, pose.detach()), Rays(o[None], d[None]))
    assert start.hit.all()
    c = torch.randn(4, 3, dtype=torch.float64)

    def surface_point(grad):
        cond = av.condition(expr, pose if grad else pose.detach())
        x_c, ok = refine_surface(av, start.x_c, frame, cond.detach(), o, d, TIGHT)
        assert ok.all()
        return (attach_surface_gradient(av, x_c, frame, cond, o, d) if grad else x_c), cond

    def point_loss(grad):
        x, _ = surface_point(grad)
        return (x * c).sum()

    def render_loss(grad):  # what training does with a hit: colour (normals included) and depth
        x, cond = surface_point(grad)
        with torch.set_grad_enabled(grad):
            attrs = av.surface_attributes(x, frame, cond, create_graph=grad)
            depth = ((attrs["x_d"] - o) * d).sum(-1)
            return ((attrs["rgb"] - 0.3) ** 2).sum() + depth.sum() + attrs["normal"][:, 0].sum()

    picks = _picks(av, pose)
    grads = _fd_check(point_loss, picks)
    assert sum(float(g.abs().sum()) for g in grads if g is not None) > 0
    _fd_check(render_loss, picks)


def test_nonsurface_point_gradient_matches_finite_differences(toy_head):
    av, expr, pose = _tiny(toy_head)
    o, d = _rays()
    frame = torch.zeros(4, dtype=torch.long)
    x_target = o + 3.0 * d  # in front of the surface: mask-loss points
    cond0 = av.condition(expr, pose.detach())
    with torch.no_grad():
        cands, ok = av.deformer.search_points(x_target, frame, cond0)
    start = cands[torch.arange(4), ok.float().argmax(1)]

    def solve(cond):
        x = start.clone()
        for _ in range(30):
            F, J = nonsurface_constraints(av, x, frame, cond.detach(), x_target)
            x = x - torch.linalg.solve(J, F.detach()[..., None])[..., 0]
        assert F.abs().max() < 1e-12
        return x

    def mask_loss(grad):
        cond = av.condition(expr, pose if grad else pose.detach())
        x = solve(cond)
        if grad:
            x = attach_nonsurface_gradient(av, x, frame, cond, x_target)
        with torch.set_grad_enabled(grad):
            return torch.nn.functional.softplus(-20 * av.sdf_points(x, frame, cond)).sum()

    named = dict(av.named_parameters())
    picks = [p for p in _picks(av, pose) if not any(p[0] is named[k] for k in named if k.startswith("texture"))]
    grads = _fd_check(mask_loss, picks)
    deformer_grads = [g for (p, _), g in zip(picks, grads)
                      if any(p is q for q in av.deformer.parameters()) and g is not None]
    assert sum(float(g.abs().sum()) for g in deformer_grads) > 0  # the mask loss reaches the deformer
