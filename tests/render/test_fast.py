import pytest
import torch

from imavatar.data.camera import pixel_grid, pixel_rays, project
from imavatar.errors import ImavatarError
from imavatar.fields import SphereSDF, preset
from imavatar.models import ImplicitAvatar
from imavatar.render import Rays, Renderer, TracerConfig, build_coarse_mesh, trace_dense
from imavatar.data.camera import gl_projection
from imavatar.render.triangle_ids import CPURasterizer, GLRasterizer
from imavatar.render.raycast import raycast_bruteforce


def _icosphere_mesh():
    import trimesh
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.5)
    v = torch.tensor(m.vertices, dtype=torch.float32) * torch.tensor([1.0, 1.3, 0.8]) + torch.tensor([0.1, 0, 0])
    return v, torch.tensor(m.faces, dtype=torch.long)


@pytest.mark.gl
def test_gl_rasterizer_matches_the_cpu_ray_caster(camera):
    world_mat, K = camera(32)
    v, f = _icosphere_mesh()
    gl = GLRasterizer().triangle_ids(v, f, world_mat, K, 32, 32)
    ref = CPURasterizer().triangle_ids(v, f, world_mat, K, 32, 32)
    assert gl.shape == (32, 32) and (gl >= 0).sum() > 200
    assert ((gl >= 0) == (ref >= 0)).float().mean() > 0.99
    same = (gl == ref)[(gl >= 0) & (ref >= 0)].float().mean()
    assert same > 0.97  # ties only on shared edges


@pytest.mark.gl
def test_gl_rasterizer_draws_on_a_given_context_and_restores_its_framebuffer(camera):
    from imavatar.gl import egl_context
    ctx = egl_context("tests")
    mine = ctx.simple_framebuffer((8, 8))
    mine.use()
    world_mat, K = camera(16)
    v, f = _icosphere_mesh()
    raster = GLRasterizer(ctx)
    raster.triangle_ids(v, f, *camera(24), 24, 24)
    ids = raster.triangle_ids(v, f, world_mat, K, 16, 16)  # a new size replaces the old framebuffer
    assert (ids >= 0).sum() > 50 and ctx.fbo == mine
    torch.testing.assert_close(ids, GLRasterizer().triangle_ids(v, f, world_mat, K, 16, 16))
    ctx.release()


def test_projection_matches_the_camera_convention(camera):
    world_mat, K = camera(40)
    pts = torch.tensor([[0.2, -0.1, 0.3], [-0.3, 0.25, -0.2]])
    uv = project(pts[None], world_mat[None], K[None])[0]
    cam = pts @ world_mat[:3, :3].t() + world_mat[:3, 3]
    P = torch.tensor(gl_projection(K.double().numpy(), 40, 40, 1.0, 10.0), dtype=torch.float32)
    clip = torch.cat([cam, torch.ones(2, 1)], 1) @ P.t()
    ndc = clip[:, :2] / clip[:, 3:]
    torch.testing.assert_close(ndc[:, 0], 2 * uv[:, 0] / 40 - 1)
    torch.testing.assert_close(ndc[:, 1], 1 - 2 * uv[:, 1] / 40)


def test_bruteforce_raycast_hits_the_nearest_face():
    v, f = _icosphere_mesh()
    o = torch.tensor([[0.1, 0.0, 3.0], [3.0, 3.0, 3.0]])
    d = torch.tensor([[0.0, 0.0, -1.0], [0.0, 0.0, -1.0]])
    tri, t = raycast_bruteforce(o, d, v, f)
    assert tri[1] == -1 and abs(t[0].item() - (3.0 - 0.4)) < 0.02  # near side of a 0.4-deep sphere


def test_coarse_mesh_lies_on_the_surface(toy_head):
    av = ImplicitAvatar(toy_head, preset("cpu"), geometry=SphereSDF(0.5, feature_dim=32))
    mesh = build_coarse_mesh(av, resolution=32)
    assert mesh.faces.shape[0] > 500
    assert av.sdf_points(mesh.verts).abs().max() < 0.01
    assert set(mesh.baked) >= {"x_c", "bases", "W"}
    empty = build_coarse_mesh(ImplicitAvatar(toy_head, preset("cpu"), geometry=SphereSDF(-1.0, feature_dim=32)))
    assert empty.empty


def _agreement(dense, fast):
    both = dense.hit & fast.hit
    return (dense.hit == fast.hit).float().mean().item(), (dense.t - fast.t)[both].abs().max().item()


@pytest.mark.gl
def test_fast_path_agrees_with_the_dense_tracer(camera, deformed_scene):
    av, cond = deformed_scene
    S = 32
    world_mat, K = camera(S)
    rays = Rays.from_pixels(pixel_grid(S, S).expand(2, -1, -1), world_mat.expand(2, 3, 4), K.expand(2, 3, 3), (S, S))
    dense = trace_dense(av, cond, rays)
    fast = Renderer(av, "fast").trace(rays, cond)
    agree, depth = _agreement(dense, fast)
    assert dense.hit.float().mean() > 0.15
    assert agree >= 0.99 and depth < 1e-3, (agree, depth)
    # misses carry an x_d* with a valid correspondence, like the dense tracer's
    miss = ~fast.hit
    assert fast.valid[miss].float().mean() > 0.99
    # the CPU rasteriser gives the same result (a slow but GL-free option)
    sub = torch.arange(0, S * S, 7)
    cpu = Renderer(av, "fast", TracerConfig(rasterizer="cpu", mesh_resolution=24)).trace(rays.subset(sub), cond)
    ref_hit = dense.hit.reshape(2, -1)[:, sub].reshape(-1)
    assert (cpu.hit == ref_hit).float().mean() >= 0.98


@pytest.mark.gl
def test_fast_path_on_arbitrary_pixels_and_empty_scenes(camera, deformed_scene, toy_head):
    av, cond = deformed_scene
    world_mat, K = camera(40)
    uv = torch.rand(2, 300, 2) * 40
    rays = Rays.from_pixels(uv, world_mat.expand(2, 3, 4), K.expand(2, 3, 3), (40, 40))
    dense, fast = trace_dense(av, cond, rays), Renderer(av, "fast").trace(rays, cond)
    agree, depth = _agreement(dense, fast)
    assert agree >= 0.98 and depth < 1e-3
    nothing = ImplicitAvatar(toy_head, preset("cpu"), geometry=SphereSDF(-1.0, feature_dim=32))
    tr = Renderer(nothing, "fast").trace(rays, cond)
    assert not tr.hit.any()
    o, d = pixel_rays(uv, world_mat.expand(2, 3, 4), K.expand(2, 3, 3))
    with pytest.raises(ImavatarError, match="camera"):
        Renderer(av, "fast").trace(Rays(o, d), cond)


@pytest.mark.gl
def test_stale_mesh_still_traces_correctly_and_is_refreshed(camera, toy_head):
    av = ImplicitAvatar(toy_head, preset("cpu"), geometry=SphereSDF(0.5, feature_dim=32))
    cond = av.canonical_condition()
    S = 24
    world_mat, K = camera(S, focal=2.0)
    rays = Rays.from_pixels(pixel_grid(S, S)[None], world_mat[None], K[None], (S, S))
    r = Renderer(av, "fast")
    r.trace(rays, cond)
    old = r.mesh
    with torch.no_grad():
        av.geometry.radius.fill_(0.4)  # training moved the surface after the last refresh
    tr = r.trace(rays, cond)
    agree, depth = _agreement(trace_dense(av, cond, rays), tr)
    assert agree >= 0.98 and depth < 1e-3
    assert tr.stats["refine_failed"] > 0.05 * tr.stats["mesh_hits"]
    r.trace(rays, cond)  # a training-time call (autograd on) refreshes the stale mesh first
    assert r.mesh is not old and r.trace(rays, cond).stats["refine_failed"] == 0


def test_bracket_roots_solves_brackets_in_one_batch_and_keeps_b_where_it_cannot(toy_head):
    from imavatar.render.fast import _Job, bracket_roots
    from imavatar.render.march import Marcher, MinTracker, TraceResult
    av = ImplicitAvatar(toy_head, preset("cpu"), geometry=SphereSDF(0.5, feature_dim=32))
    cond = av.canonical_condition()
    x = torch.tensor([0.0, 0.1, 0.25, 0.4])
    o = torch.stack([x, torch.zeros(4), torch.full((4,), 3.0)], 1)
    d = torch.tensor([[0.0, 0.0, -1.0]]).expand(4, 3).contiguous()
    frame = torch.zeros(4, dtype=torch.long)
    t_true = 3.0 - torch.sqrt(0.25 - x ** 2)  # the sphere's entry
    rows = torch.arange(4)
    march = Marcher(av, cond, o, d, frame, 1024)
    a, b = march.eval(t_true - 0.03, rows), march.eval(t_true + 0.02, rows)
    assert (a.sdf > 0).all() and (b.sdf < 0).all()
    job = _Job(av, cond, o, d, frame, torch.zeros(4), torch.full((4,), 6.0), TracerConfig(),
               TraceResult.empty(4, torch.float32, "cpu"), MinTracker(4, torch.float32, "cpu"))
    J = torch.eye(3).expand(4, 3, 3).contiguous()  # the deformation is the identity here
    s = bracket_roots(job, rows, a, b, J, torch.tensor([[0.0, 0.0, 1.0]]).expand(4, 3).contiguous())
    torch.testing.assert_close(s.t, t_true, atol=1e-4, rtol=0)
    assert s.valid.all() and s.sdf.abs().max() < 1e-4
    torch.testing.assert_close(s.x_d, o + s.t[:, None] * d, atol=1e-4, rtol=0)
    # a singular start Jacobian leaves Broyden at its seed: the regula-falsi point on the ray,
    # nearer the surface than b, is kept ...
    still = bracket_roots(job, rows, a, b, torch.zeros(4, 3, 3), torch.zeros(4, 3))
    w = a.sdf / (a.sdf - b.sdf)
    torch.testing.assert_close(still.t, a.t + w * (b.t - a.t), atol=1e-5, rtol=0)
    assert (still.sdf.abs() < b.sdf.abs()).all() and still.valid.all()
    # ... but a seed off the ray is not: b itself is
    a.x_c[:, 1] += 0.05
    off = bracket_roots(job, rows, a, b, torch.zeros(4, 3, 3), torch.zeros(4, 3))
    torch.testing.assert_close(off.t, b.t)
    torch.testing.assert_close(off.x_c, b.x_c)
