"""Volume rendering: sampling and compositing against slow per-ray references and analytic
answers, and the VolumeRenderer on an analytic ball (silhouette, depth, normals, gradients)."""
import math

import numpy as np
import pytest
import torch
from torch import nn

from imavatar.deform.condition import Condition
from imavatar.render.config import TracerConfig
from imavatar.render.rays import Rays
from imavatar.render.renderer import render_image
from imavatar.render.volume import (WEIGHT_FLOOR, VolumeRenderer, composite, importance_samples, merge_samples,
                                    render_weights, sample_edges, stratified_samples)

D = torch.float64


# ---------------------------------------------------------------------------- references
def ref_weights(sigma, t, near, far):
    """One ray at a time, transmittance multiplied stretch by stretch."""
    out = np.zeros_like(sigma)
    for r in range(sigma.shape[0]):
        ts = list(t[r])
        edges = [near[r]] + [(a + b) / 2 for a, b in zip(ts[:-1], ts[1:])] + [far[r]]
        trans = 1.0
        for i in range(len(ts)):
            alpha = 1 - math.exp(-sigma[r, i] * (edges[i + 1] - edges[i]))
            out[r, i] = trans * alpha
            trans *= 1 - alpha
    return out


def ref_importance(t, w, near, far, u):
    """Inverse transform sampling by a linear walk along each ray's cumulative (neighbour-maximum) weights."""
    out = np.zeros_like(u)
    for r in range(t.shape[0]):
        ts = list(t[r])
        edges = [near[r]] + [(a + b) / 2 for a, b in zip(ts[:-1], ts[1:])] + [far[r]]
        pad = np.concatenate([[0.0], w[r], [0.0]])
        pdf = np.array([max(pad[i], pad[i + 1], pad[i + 2]) for i in range(len(ts))]) + WEIGHT_FLOOR
        cdf = np.concatenate([[0.0], np.cumsum(pdf)]) / pdf.sum()
        for k, uk in enumerate(u[r]):
            i = 0
            while i < len(pdf) - 1 and cdf[i + 1] <= uk:
                i += 1
            frac = (uk - cdf[i]) / (cdf[i + 1] - cdf[i])
            out[r, k] = edges[i] + frac * (edges[i + 1] - edges[i])
    return out


def _rays(M=5, S=7, seed=0):
    g = torch.Generator().manual_seed(seed)
    near = torch.rand(M, generator=g, dtype=D)
    far = near + 0.5 + torch.rand(M, generator=g, dtype=D) * 2
    return near, far, stratified_samples(near, far, S, g), g


# ---------------------------------------------------------------------------- pure functions
def test_weights_match_the_per_ray_reference():
    near, far, t, g = _rays()
    sigma = torch.rand(t.shape, generator=g, dtype=D) * 5
    np.testing.assert_allclose(render_weights(sigma, t, near, far).numpy(),
                               ref_weights(sigma.numpy(), t.numpy(), near.numpy(), far.numpy()), atol=1e-12)


def test_constant_density_gives_the_exact_opacity_and_the_analytic_depth():
    near, far, t, _ = _rays(S=9)
    s = 1.7
    w = render_weights(torch.full_like(t, s), t, near, far)
    L = far - near
    np.testing.assert_allclose(w.sum(-1).numpy(), (1 - torch.exp(-s * L)).numpy(), atol=1e-12)  # any samples
    # expected depth of the rays that end: near + 1/s - L e^{-sL} / (1 - e^{-sL})
    t = stratified_samples(near, far, 4000)
    c = composite(render_weights(torch.full_like(t, s), t, near, far), torch.zeros(*t.shape, 3, dtype=D), t, far)
    want = near + 1 / s - L * torch.exp(-s * L) / (1 - torch.exp(-s * L))
    np.testing.assert_allclose(c.depth.numpy(), want.numpy(), atol=1e-5)


def test_slab_opacity_and_a_hard_surface_depth():
    near, far = torch.zeros(3, dtype=D), torch.full((3,), 3.0, dtype=D)
    a, b = torch.tensor([0.5, 1.0, 1.2], dtype=D), torch.tensor([1.5, 1.3, 2.9], dtype=D)
    t = stratified_samples(near, far, 3000)
    inside = (t >= a[:, None]) & (t <= b[:, None])
    for s, tol in ((2.0, 5e-3), (0.3, 1e-3)):
        w = render_weights(torch.where(inside, s, 0.0), t, near, far)
        np.testing.assert_allclose(w.sum(-1).numpy(), (1 - torch.exp(-s * (b - a))).numpy(), atol=tol)
    w = render_weights(torch.where(inside, 1e4, 0.0), t, near, far)
    c = composite(w, torch.ones(*t.shape, 3, dtype=D), t, far)
    np.testing.assert_allclose(c.depth.numpy(), a.numpy(), atol=2e-3)  # a surface at the slab's front
    np.testing.assert_allclose(c.opacity.numpy(), 1.0, atol=1e-9)


def test_composite_background_and_empty_rays():
    near, far, t, g = _rays()
    rgb = torch.rand(*t.shape, 3, generator=g, dtype=D)
    bg = torch.tensor([1.0, 0.5, 0.0], dtype=D)
    empty = composite(render_weights(torch.zeros_like(t), t, near, far), rgb, t, far, bg)
    np.testing.assert_allclose(empty.rgb.numpy(), bg.expand(t.shape[0], 3).numpy())
    assert (empty.opacity == 0).all() and torch.equal(empty.depth, far)
    sigma = torch.rand(t.shape, generator=g, dtype=D) * 3
    w = render_weights(sigma, t, near, far)
    c = composite(w, rgb, t, far, bg)
    ref = (w[..., None] * rgb).sum(1) + (1 - w.sum(1))[:, None] * bg
    np.testing.assert_allclose(c.rgb.numpy(), ref.numpy(), atol=1e-12)


def test_stratified_samples_stay_in_their_bins_and_are_reproducible():
    near, far = torch.tensor([0.0, 1.0], dtype=D), torch.tensor([2.0, 1.5], dtype=D)
    mid = stratified_samples(near, far, 4)
    np.testing.assert_allclose(mid[0].numpy(), [0.25, 0.75, 1.25, 1.75])
    a = stratified_samples(near, far, 4, torch.Generator().manual_seed(3))
    b = stratified_samples(near, far, 4, torch.Generator().manual_seed(3))
    assert torch.equal(a, b) and not torch.equal(a, mid)
    k = torch.arange(4, dtype=D)
    lo, hi = near[:, None] + (far - near)[:, None] * k / 4, near[:, None] + (far - near)[:, None] * (k + 1) / 4
    assert ((a >= lo) & (a <= hi)).all()


def test_importance_samples_match_the_reference_and_follow_the_weights():
    near, far, t, g = _rays(M=4, S=6)
    w = torch.rand(t.shape, generator=g, dtype=D) ** 3
    got = importance_samples(t, w, near, far, 16)  # evenly spaced u
    u = ((np.arange(16) + 0.5) / 16)[None].repeat(4, 0)
    np.testing.assert_allclose(got.numpy(), ref_importance(t.numpy(), w.numpy(), near.numpy(), far.numpy(), u),
                               atol=1e-10)
    rnd = importance_samples(t, w, near, far, 16, torch.Generator().manual_seed(1))
    assert (rnd.diff(dim=-1) >= 0).all() and ((rnd >= near[:, None]) & (rnd <= far[:, None])).all()
    # all weight on one stretch: every sample lands inside it or its neighbours, a third in each
    edges = sample_edges(t, near, far)
    hot = torch.zeros_like(w)
    hot[:, 3] = 1.0
    s = importance_samples(t, hot, near, far, 30)
    assert ((s >= edges[:, 2:3]) & (s <= edges[:, 5:6])).all()
    assert ((s >= edges[:, 3:4]) & (s <= edges[:, 4:5])).sum(-1).tolist() == [10] * 4
    # uniform weights over equal stretches: evenly spaced u give evenly spaced depths
    mid = stratified_samples(near, far, 6)
    even = importance_samples(mid, torch.ones_like(mid), near, far, 8)
    want = near[:, None] + (far - near)[:, None] * (torch.arange(8) + 0.5) / 8
    np.testing.assert_allclose(even.numpy(), want.numpy(), atol=1e-10)
    merged = merge_samples(mid, even)
    assert merged.shape == (4, 14) and (merged.diff(dim=-1) >= 0).all()


# ---------------------------------------------------------------------------- the renderer
class Ball(nn.Module):
    """sigma = peak * sigmoid(k (r - |x - c|)): a ball whose density gradient is exactly radial;
    one learnable colour."""

    def __init__(self, r=0.5, centre=(0.1, -0.05, 0.0), peak=300.0, k=300.0):
        super().__init__()
        self.r, self.peak, self.k = r, peak, k
        self.register_buffer("centre", torch.tensor(centre))
        self.colour = nn.Parameter(torch.tensor([0.2, 0.5, 0.8]))

    device = torch.device("cpu")
    dtype = torch.float32

    def field_points(self, x, frame, cond):
        return x - self.centre

    def density(self, x, frame, cond):
        return self.peak * torch.sigmoid(self.k * (self.r - (x - self.centre).norm(dim=-1)))

    def radiance(self, x, d, frame, cond):
        return self.density(x, frame, cond), self.colour.expand(x.shape[0], 3)


@pytest.fixture
def ball_scene(toy_head, camera):
    ball = Ball()
    cond = Condition.from_head(toy_head, *toy_head.zeros(1))
    world_mat, K = camera(16)
    return ball, cond, world_mat, K


def _analytic(ball, o, d):
    """Entry distance and how far each ray passes from the ball's centre."""
    oc = o - ball.centre
    b = (oc * d).sum(-1)
    miss2 = (oc * oc).sum(-1) - b * b
    return -b - torch.sqrt((ball.r ** 2 - miss2).clamp_min(0)), miss2.sqrt()


def test_ball_silhouette_depth_and_normals(ball_scene):
    ball, cond, world_mat, K = ball_scene
    rays = Rays.full_image(world_mat, K, 16, 16)
    with torch.no_grad():
        out = VolumeRenderer(ball, TracerConfig(), 32, 32)(rays, cond)
    o, d = rays.flat()
    t_entry, dist = _analytic(ball, o, d)
    hit = out.hit[0]
    clear = (dist - ball.r).abs() > 0.03  # pixels not grazing the silhouette
    assert torch.equal(hit[clear], (dist < ball.r)[clear]) and 40 < int(hit.sum()) < 250
    front = dist < ball.r - 0.1  # grazing rays cross the density's soft rim over a long stretch
    np.testing.assert_allclose(out.depth[0][front].numpy(), t_entry[front].numpy(), atol=0.006)
    radial = torch.nn.functional.normalize(out.x_d[0][hit] - ball.centre, dim=-1)
    np.testing.assert_allclose(out.normal[0][hit].numpy(), radial.numpy(), atol=1e-4)
    assert (out.normal[0][~hit] == 0).all()
    inner = out.rgb[0][dist < ball.r - 0.03].numpy()
    np.testing.assert_allclose(inner, np.broadcast_to([0.2, 0.5, 0.8], inner.shape), atol=1e-3)
    np.testing.assert_allclose(out.rgb[0][dist > ball.r + 0.03].numpy(), 1.0, atol=1e-3)  # white background
    assert torch.equal(out.sdf[0] < 0, hit)  # 0.5 - opacity: the surface renderer's sign convention


def test_render_image_takes_the_volume_renderer(ball_scene):
    ball, cond, world_mat, K = ball_scene
    img = render_image(ball, cond, world_mat, K, 16, 16, renderer=VolumeRenderer(ball, TracerConfig(), 24, 24),
                       background=(0.0, 0.0, 0.0))
    rays = Rays.full_image(world_mat, K, 16, 16)
    o, d = rays.flat()
    t_entry, dist = _analytic(ball, o, d)
    mask = img["mask"].reshape(-1)
    clear = (dist - ball.r).abs() > 0.03
    assert torch.equal(mask[clear], (dist < ball.r)[clear])
    z = 4.0 - (o + t_entry[:, None] * d)[:, 2]  # the camera sits at z = 4 looking down -z
    front = dist < ball.r - 0.1
    np.testing.assert_allclose(img["depth"].reshape(-1)[front].numpy(), z[front].numpy(), atol=0.006)
    assert (img["rgb"].reshape(-1, 3)[~mask] == 0).all() and (img["depth"].reshape(-1)[~mask] == 0).all()


def test_training_renders_carry_gradients_and_resume_their_jitter(ball_scene):
    ball, cond, world_mat, K = ball_scene
    rays = Rays.full_image(world_mat, K, 8, 8)
    r = VolumeRenderer(ball, TracerConfig(), 16, 8)
    state = r.fast_state()
    first = r(rays, cond)
    first.rgb.sum().backward()
    assert ball.colour.grad is not None and (ball.colour.grad > 0).all()
    second = r(rays, cond)
    assert not torch.equal(first.depth, second.depth)  # new jitter every training call
    r.load_fast_state(state)
    again = r(rays, cond)
    assert torch.equal(first.depth, again.depth) and torch.equal(first.rgb, again.rgb)
    assert set(first.fields) == {"opacity"} and first.fields["opacity"].shape == (1, 64)
    with torch.no_grad():
        a, b = r(rays, cond), r(rays, cond)
    assert torch.equal(a.rgb, b.rgb) and not a.rgb.requires_grad  # renders without autograd are fixed


def test_rays_missing_the_bounding_sphere_are_background(ball_scene):
    ball, cond, _, _ = ball_scene
    o = torch.tensor([[[0.0, 3.0, 4.0], [0.0, 0.0, 4.0]]])
    d = torch.tensor([[[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]]])
    with torch.no_grad():
        out = VolumeRenderer(ball, TracerConfig(bounding_radius=1.2), 8, 8)(Rays(o, d), cond)
    assert out.sdf_valid[0].tolist() == [False, True] and out.hit[0].tolist() == [False, True]
    np.testing.assert_allclose(out.rgb[0, 0].numpy(), 1.0)
