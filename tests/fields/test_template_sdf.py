"""The template's signed distance as a grid: the start of the canonical sdf."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from imavatar.errors import ImavatarError
from imavatar.fields.geometry import GeometryField
from imavatar.fields.presets import GeometryConfig
from imavatar.fields.template_prior import CORNERS, template_box
from imavatar.fields.template_sdf import (FACE_LANDMARKS, TemplateSDF, bake_parts, bake_signed_distance, bake_union,
                                          box_fade, grid_lookup, loop_smoothed, mesh_components, node_gradients)
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject
from imavatar.morphable.template_surface import TemplateSurface

RADIUS = 0.4


@pytest.fixture(scope="module")
def sphere():
    mesh = trimesh.creation.icosphere(subdivisions=5, radius=RADIUS)
    return TemplateSurface(torch.tensor(mesh.vertices, dtype=torch.float32), torch.tensor(mesh.faces), n_dense=100_000)


@pytest.fixture(scope="module")
def sphere_sdf(sphere):
    lo, hi = template_box(sphere.vertices.double().numpy())
    return TemplateSDF(40, lambda: (bake_signed_distance(sphere, lo, hi, 40), torch.from_numpy(lo),
                                    torch.from_numpy(hi)))


def test_baked_sphere_matches_the_analytic_distance(sphere_sdf):
    # inside the box, within the exact band and beyond it (where values are nearest-vertex coarse)
    x = (torch.rand(4000, 3, generator=torch.Generator().manual_seed(0)) * 2 - 1) * 0.42
    with torch.no_grad():
        got = sphere_sdf(x)
    exact = x.norm(dim=-1) - RADIUS
    near = exact.abs() < 0.05
    # near the surface: trilinear interpolation of exact node values (cell 0.022; measured max 4.8e-4)
    assert float((got - exact)[near].abs().max()) < 1e-3
    assert float((got - exact).abs().max()) < 5e-3  # coarse far values (nearest vertex): measured 2.8e-3
    assert (torch.sign(got[exact.abs() > 0.02]) == torch.sign(exact[exact.abs() > 0.02])).all()


def test_a_union_of_piercing_parts_is_baked_as_the_minimum_of_their_distances():
    # a small sphere standing out of a big one, as the head's eyeballs stand out of its skin
    big = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS)
    small = trimesh.creation.icosphere(subdivisions=3, radius=0.1)
    centre = torch.tensor([0.0, 0.0, RADIUS - 0.03])
    mesh = trimesh.util.concatenate([big, small.apply_translation(centre.numpy())])
    verts = torch.tensor(mesh.vertices, dtype=torch.float32)
    lo, hi = template_box(verts.double().numpy())
    grid = bake_union(verts, torch.tensor(mesh.faces), lo, hi, 48, n_dense=60_000)
    sdf = TemplateSDF(48, lambda: (grid, torch.from_numpy(lo), torch.from_numpy(hi)))
    x = centre + (torch.rand(3000, 3, generator=torch.Generator().manual_seed(2)) * 2 - 1) * 0.16
    exact = torch.minimum(x.norm(dim=-1) - RADIUS, (x - centre).norm(dim=-1) - 0.1)
    with torch.no_grad():
        got = sdf(x)
    clear = exact.abs() > 0.02  # two cells: away from the crease, where trilinear blending rounds it
    # one nearest-sample distance over both parts gets these signs wrong: inside the big sphere,
    # next to the small one's surface (a shell around it)
    assert (torch.sign(got[clear]) == torch.sign(exact[clear])).all()
    assert float((got - exact)[clear & (exact.abs() < 0.05)].abs().max()) < 5e-3


def _eyeball_case(big_subdivisions: int, small_subdivisions: int) -> tuple:
    """A big sphere with a small one standing out of it (the eyeball case) -> vertices [V, 3], faces [F, 3],
    the small one's centre [3], the template box's lo and hi."""
    big = trimesh.creation.icosphere(subdivisions=big_subdivisions, radius=RADIUS)
    small = trimesh.creation.icosphere(subdivisions=small_subdivisions, radius=0.1)
    centre = torch.tensor([0.0, 0.0, RADIUS - 0.03])
    mesh = trimesh.util.concatenate([big, small.apply_translation(centre.numpy())])
    verts, faces = torch.tensor(mesh.vertices, dtype=torch.float32), torch.tensor(mesh.faces)
    return (verts, faces, centre, *template_box(verts.double().numpy()))


def test_small_parts_on_their_own_grids_keep_the_crease_where_they_leave_the_big_one():
    # the eyeball case again: on one grid the min() is blended over a cell at the crease, so the
    # normals of the small part's rim are tilted toward the big part's; on its own grid they are not
    verts, faces, centre, lo, hi = _eyeball_case(4, 3)
    main, parts = bake_parts(verts, faces, lo, hi, 32, n_dense=60_000)
    assert parts[0].shape[0] == 1 and parts[0].shape[1] > 32  # the small sphere, on a finer grid
    split = TemplateSDF(32, lambda: (main, torch.from_numpy(lo), torch.from_numpy(hi), parts))
    one = bake_union(verts, faces, lo, hi, 32, n_dense=60_000)
    single = TemplateSDF(32, lambda: (one, torch.from_numpy(lo), torch.from_numpy(hi)))
    # points on the small sphere's visible rim, within a big-grid cell of the crease
    d = torch.nn.functional.normalize(torch.randn(20000, 3, generator=torch.Generator().manual_seed(3)), dim=-1)
    x = centre + 0.1 * d
    rim = (x.norm(dim=-1) - RADIUS > 0) & (x.norm(dim=-1) - RADIUS < 0.03)
    x, normal = x[rim], d[rim]
    errors = []
    for sdf in (split, single):
        p = x.clone().requires_grad_(True)
        grad, = torch.autograd.grad(sdf(p).sum(), p)
        errors.append(torch.rad2deg(torch.acos(torch.nn.functional.cosine_similarity(grad, normal, -1).clamp(-1, 1))))
    # measured: 1.7 deg on its own grid, 12.7 on one grid (3,320 rim points)
    assert float(errors[0].mean()) < 3.0 and float(errors[0].mean()) < 0.3 * float(errors[1].mean())
    # elsewhere the field is the union's distance
    q = centre + (torch.rand(3000, 3, generator=torch.Generator().manual_seed(4)) * 2 - 1) * 0.16
    exact = torch.minimum(q.norm(dim=-1) - RADIUS, (q - centre).norm(dim=-1) - 0.1)
    with torch.no_grad():
        got = split(q)
    near = exact.abs() < 0.05
    assert float((got - exact)[near].abs().max()) < 5e-3


def test_a_checkpoint_from_before_the_part_grids_loads_with_none(sphere_sdf):
    state = {k: v for k, v in sphere_sdf.state_dict().items() if not k.startswith("part_")}
    loaded = TemplateSDF(40, lambda: pytest.fail("loading must not bake"))
    loaded.load_state_dict(state)
    x = torch.rand(50, 3) - 0.5
    with torch.no_grad():
        assert loaded.part_grid.shape[0] == 0 and torch.equal(loaded(x), sphere_sdf(x))


def _normal_error_deg(field, sphere) -> float:
    pts, normals, _, _ = sphere.sample(2000, torch.Generator().manual_seed(1))
    x = pts.clone().requires_grad_(True)
    grad, = torch.autograd.grad(field(x).sum(), x)
    return float(torch.rad2deg(torch.acos(torch.nn.functional.cosine_similarity(grad, normals, -1).clamp(-1, 1))).mean())


def test_grid_normals_follow_the_surface_and_the_field_grows_outside_the_box(sphere_sdf, sphere):
    assert _normal_error_deg(sphere_sdf, sphere) < 2.0  # measured 1.2 deg
    far = torch.tensor([[2.0, 0.0, 0.0], [0.0, -3.0, 0.0]])
    with torch.no_grad():
        out = sphere_sdf(far)
    assert torch.allclose(out, far.norm(dim=-1) - RADIUS, atol=1e-3)  # box distance + the face's value


def test_node_gradients_give_the_same_values_and_smoother_normals_than_the_cells(sphere_sdf, sphere):
    node = TemplateSDF(40, gradient="node")
    node.load_state_dict(sphere_sdf.state_dict())
    x = torch.rand(500, 3) * 1.6 - 0.8  # inside and outside the box
    with torch.no_grad():
        assert torch.equal(node(x), sphere_sdf(x))
    cell, blended = _normal_error_deg(sphere_sdf, sphere), _normal_error_deg(node, sphere)
    assert blended < 0.6 * cell  # measured 1.23 against 0.59 deg (the rest: the icosphere's own facets)
    with pytest.raises(ValueError, match="gradient must be one of"):
        TemplateSDF(40, gradient="cubic")


def test_node_gradient_blend_is_the_slow_blend_of_central_differences_and_differentiable_again():
    """Oracle: the gradient grid from explicit central differences, blended with explicit trilinear
    weights; second derivatives against finite differences of the first."""
    R, lo, hi = 9, torch.tensor([-1.0, -0.5, -1.0]), torch.tensor([1.0, 1.5, 0.5])
    axes = [torch.linspace(float(lo[d]), float(hi[d]), R, dtype=torch.float64) for d in range(3)]
    nodes = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1)
    values = (nodes[..., 0] ** 2 * nodes[..., 1] + torch.sin(2 * nodes[..., 2]))  # [R, R, R]
    grid = values.reshape(-1)
    G = node_gradients(grid, lo.double(), hi.double(), R).reshape(R, R, R, 3)
    h = (hi - lo).double() / (R - 1)
    i = 4
    assert torch.allclose(G[i, i, i, 0], (values[i + 1, i, i] - values[i - 1, i, i]) / (2 * h[0]))
    assert torch.allclose(G[0, i, i, 1], (-3 * values[0, i, i] + 4 * values[0, i + 1, i] - values[0, i + 2, i]) / (2 * h[1]))
    torch.manual_seed(0)
    x = (lo + (hi - lo) * torch.rand(200, 3)).double().requires_grad_(True)
    value = grid_lookup(grid, lo.double(), hi.double(), R, x, G.reshape(-1, 3))
    grad, = torch.autograd.grad(value.sum(), x, create_graph=True)
    u = ((x.detach() - lo) / (hi - lo) * (R - 1))
    base = u.floor().clamp(max=R - 2).long()
    f = u - base
    slow = torch.zeros(200, 3, dtype=torch.float64)
    for c in CORNERS.tolist():
        w = torch.ones(200, dtype=torch.float64)
        for d in range(3):
            w = w * (f[:, d] if c[d] else 1 - f[:, d])
        b = base + torch.tensor(c)
        slow += w[:, None] * G[b[:, 0], b[:, 1], b[:, 2]]
    assert torch.allclose(grad, slow, atol=1e-12)
    assert torch.allclose(value, grid_lookup(grid, lo.double(), hi.double(), R, x), atol=1e-12)  # same values
    v = torch.randn(200, 3, dtype=torch.float64)
    hv, = torch.autograd.grad((grad * v).sum(), x, retain_graph=True)
    eps = 1e-6

    def grad_at(y):
        y = y.detach().requires_grad_(True)
        return torch.autograd.grad(grid_lookup(grid, lo.double(), hi.double(), R, y, G.reshape(-1, 3)).sum(), y)[0]
    fd = (grad_at(x + eps * v) - grad_at(x - eps * v)) / (2 * eps)  # J v, J the blended gradient's Jacobian
    jv = torch.stack([torch.autograd.grad(grad[:, k].sum(), x, retain_graph=True)[0] for k in range(3)], 1)
    assert torch.allclose(torch.einsum("nkd,nd->nk", jv, v), fd, atol=1e-5)
    assert torch.allclose(hv, torch.einsum("nkd,nk->nd", jv, v), atol=1e-9)


CAP_LO, CAP_HI = torch.tensor([-0.2, -0.2, 0.2]), torch.tensor([0.2, 0.2, 0.5])  # a box around the sphere's +z cap


def _sphere_nodes(lo, hi, resolution: int) -> torch.Tensor:
    """The exact distance to the sphere at a grid's nodes -> [R, R, R] (the grids alone, no facets)."""
    axes = [torch.linspace(float(lo[d]), float(hi[d]), resolution) for d in range(3)]
    return torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).norm(dim=-1) - RADIUS


@pytest.fixture(scope="module", params=["cell", "node"])
def capped(request):
    """The sphere on a coarse main grid, with and without a 4x finer grid over its +z cap."""
    lo, hi = torch.full((3,), -0.48), torch.full((3,), 0.48)
    main = _sphere_nodes(lo, hi, 20)
    box = (lo, hi)
    empty = (torch.zeros(0, 2, 2, 2), torch.zeros(0, 3), torch.zeros(0, 3))
    cap = _sphere_nodes(CAP_LO, CAP_HI, 33)
    plain = TemplateSDF(20, lambda: (main, *box), request.param)
    faced = TemplateSDF(20, lambda: (main, *box, empty, (cap, CAP_LO, CAP_HI)), request.param)
    return plain, faced


def test_box_fade_is_zero_outside_one_deep_inside_and_smooth():
    lo, hi = torch.zeros(3, dtype=torch.float64), torch.ones(3, dtype=torch.float64)
    x = (torch.rand(2000, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64) * 1.4 - 0.2)
    w = box_fade(x, lo, hi, 0.1)
    outside = ((x < lo) | (x > hi)).any(-1)
    deep = ((x > 0.1) & (x < 0.9)).all(-1)
    assert (w[outside] == 0).all() and (w[deep] == 1).all() and ((w >= 0) & (w <= 1)).all()
    assert torch.autograd.gradcheck(lambda y: box_fade(y, lo, hi, 0.1), (x[:50].clone().requires_grad_(True),))


def test_the_face_grid_replaces_the_main_grid_in_its_box_and_fades_into_it(capped):
    plain, faced = capped
    x = (torch.rand(6000, 3, generator=torch.Generator().manual_seed(5)) * 2 - 1) * 0.6
    with torch.no_grad():
        a, b = plain(x), faced(x)
    outside = ((x < CAP_LO) | (x > CAP_HI)).any(-1)
    assert torch.equal(a[outside], b[outside])  # beyond its box the face grid is not looked at
    assert faced.face_resolution == 33 and plain.face_resolution == 0
    # on the cap, deeper than the fade: the fine grid's normals (the coarse main grid's cells are 0.05)
    normals = torch.nn.functional.normalize(torch.randn(20000, 3, generator=torch.Generator().manual_seed(6)), dim=-1)
    pts = RADIUS * normals
    ramp = 2.0 * float(((plain.hi - plain.lo) / 19).max())
    deep = ((pts > CAP_LO + ramp) & (pts < CAP_HI - ramp)).all(-1)
    errors = []
    for field in (plain, faced):
        p = pts[deep].clone().requires_grad_(True)
        grad, = torch.autograd.grad(field(p).sum(), p)
        errors.append(float(torch.rad2deg(torch.acos(torch.nn.functional.cosine_similarity(
            grad, normals[deep], -1).clamp(-1, 1))).mean()))
    # measured on 438 cap points (cell / node gradients): 2.6 / 0.083 deg on the main grid, 0.65 / 0.0021 with the
    # cap's grid
    assert errors[1] < 0.5 * errors[0]
    # the fade keeps the field and its gradient continuous across the box's faces
    for axis, side in ((0, CAP_HI[0]), (2, CAP_LO[2])):
        base = torch.tensor([0.05, -0.03, 0.35]).repeat(2, 1)
        base[0, axis], base[1, axis] = side - 1e-5, side + 1e-5
        p = base.clone().requires_grad_(True)
        value = faced(p)
        grad, = torch.autograd.grad(value.sum(), p)
        value = value.detach()
        assert abs(float(value[0] - value[1])) < 1e-4 and float((grad[0] - grad[1]).norm()) < 1e-2, (axis, value, grad)


def test_the_face_grid_is_differentiable_twice(capped):
    """Second derivatives against finite differences of the first: in the fade with 'cell' gradients,
    whose values and gradients agree; with 'node' ones deeper than the fade (in the fade its term
    (face - main) grad w changes at the values' own rate, which the node gradients approximate)."""
    import copy

    faced = copy.deepcopy(capped[1])
    faced.ensure()
    faced = faced.double()
    ramp = 2.0 * float(((faced.hi - faced.lo) / 19).max())
    if faced.gradient == "cell":  # in the fade (off both grids' cell faces)
        x = torch.tensor([[0.183, 0.013, 0.377], [0.021, -0.187, 0.362], [0.047, 0.052, 0.213]], dtype=torch.float64)
    else:
        x = torch.tensor([[0.013, 0.027, 0.377], [-0.061, 0.042, 0.362]], dtype=torch.float64)
        assert (box_fade(x, faced.face_lo, faced.face_hi, ramp) == 1).all()
    v = torch.randn(x.shape, dtype=torch.float64, generator=torch.Generator().manual_seed(1))

    def grad_at(y):
        y = y.detach().requires_grad_(True)
        return torch.autograd.grad(faced(y).sum(), y)[0]
    eps = 1e-6
    fd = (grad_at(x + eps * v) - grad_at(x - eps * v)) / (2 * eps)  # J v, J the gradient's Jacobian
    y = x.clone().requires_grad_(True)
    grad, = torch.autograd.grad(faced(y).sum(), y, create_graph=True)
    jac = torch.stack([torch.autograd.grad(grad[:, k].sum(), y, retain_graph=True)[0] for k in range(3)], 1)
    assert torch.allclose(torch.einsum("nkd,nd->nk", jac, v), fd, atol=1e-5)


def test_the_heads_face_grid_covers_its_inner_face_and_sharpens_its_normals():
    head = MorphableHead(resolve_subject("builtin:0"))
    plain = TemplateSDF.from_head(head, resolution=64, parts=True, gradient="node")
    faced = TemplateSDF.from_head(head, resolution=64, parts=True, gradient="node", face=0.5)
    faced.ensure()
    with torch.no_grad():
        landmarks = head.landmarks(head.canonical_mesh()[None])[0][FACE_LANDMARKS]
    assert ((landmarks > faced.face_lo) & (landmarks < faced.face_hi)).all()
    main_cell = float(((faced.hi - faced.lo) / 63).max())
    face_cell = float(((faced.face_hi - faced.face_lo) / (faced.face_resolution - 1)).max())
    assert abs(face_cell / main_cell - 0.5) < 0.03
    # the skin's samples over the inner face (the landmarks' box, front-facing), visible ones only
    surface = TemplateSurface.from_head(head, n_dense=20_000)
    pts, _, face, bary = surface.sample(20000, torch.Generator().manual_seed(3))
    normals = torch.nn.functional.normalize(surface.interpolate(surface.vertex_normals, face, bary), dim=-1)
    inner = ((pts > landmarks.min(0).values) & (pts < landmarks.max(0).values)).all(-1) & (normals[:, 2] > 0.5)
    errors = []
    for field in (plain, faced):
        p = pts[inner].clone().requires_grad_(True)
        f = field(p)
        grad, = torch.autograd.grad(f.sum(), p)
        on = f.detach().abs() < 2e-3  # not the skin hidden inside an eyeball or behind the lips
        errors.append(torch.rad2deg(torch.acos(torch.nn.functional.cosine_similarity(
            grad[on], normals[inner][on], -1).clamp(-1, 1))))
    # measured at 64^3, the face grid at half its cell: 5.27 against 2.08 deg (699 and 776 samples on the surface)
    assert float(errors[1].mean()) < 0.8 * float(errors[0].mean())


def test_a_head_without_landmarks_gets_no_face_grid():
    from types import SimpleNamespace

    head = MorphableHead(resolve_subject("builtin:0"))
    bare = SimpleNamespace(spec=SimpleNamespace(has_landmarks=False), canonical_mesh=head.canonical_mesh,
                           faces=head.faces, landmarks=lambda *a: pytest.fail("no landmarks to read"))
    field = TemplateSDF.from_head(bare, resolution=24, parts=True, face=0.5)
    field.ensure()
    assert field.face_resolution == 0


def test_the_heads_grids_are_cached_by_template_and_settings(tmp_path, monkeypatch):
    from imavatar.fields.template_sdf import bake_arrays, bake_head

    monkeypatch.setenv("IMAVATAR_CACHE_DIR", str(tmp_path))
    head = MorphableHead(resolve_subject("builtin:0"))
    first = bake_head(head, 24, parts=True, face=0.5)
    assert len(list(tmp_path.glob("template-sdf-*.npz"))) == 1
    with torch.no_grad():
        verts = head.canonical_mesh()
        landmarks = head.landmarks(verts[None])[0]
    ref = bake_arrays(verts, head.faces, landmarks, 24, True, 0, 0.5)  # computed, not read
    again = bake_head(head, 24, parts=True, face=0.5)  # read back
    flat = lambda out: [out[0], out[1], out[2], *out[3], *out[4]]  # noqa: E731
    names = ["grid", "lo", "hi", "part_grid", "part_lo", "part_hi", "face_grid", "face_lo", "face_hi"]
    for name, a, b in zip(names, flat(first), flat(again)):
        assert a.dtype == b.dtype and torch.equal(a, b), name
        np.testing.assert_array_equal(a.numpy(), ref[name], err_msg=name)
    assert first[0].dtype == torch.float32 and first[1].dtype == torch.float64
    bake_head(head, 24, parts=True)  # other settings, other entries
    bake_head(head, 20, parts=True, face=0.5)
    assert len(bake_head(head, 20)) == 3
    assert len(list(tmp_path.glob("template-sdf-*.npz"))) == 4


def test_a_face_grid_travels_in_the_state_dict_and_old_ones_load_without(capped):
    _, faced = capped
    x = torch.rand(300, 3) * 0.8 - 0.4
    loaded = TemplateSDF(20, lambda: pytest.fail("loading must not bake"), faced.gradient)
    loaded.load_state_dict(faced.state_dict())
    old = TemplateSDF(20, lambda: pytest.fail("loading must not bake"), faced.gradient)
    old.load_state_dict({k: v for k, v in faced.state_dict().items() if not k.startswith("face_")})
    with torch.no_grad():
        assert loaded.face_resolution == 33 and torch.equal(loaded(x), faced(x))
        assert old.face_resolution == 0 and torch.equal(old(x), capped[0](x))


def test_attached_prior_is_the_field_until_the_network_learns(sphere_sdf):
    field = GeometryField(GeometryConfig(n_layers=2, hidden=32, feature_dim=8, n_freqs=2))
    field.attach_prior(sphere_sdf)
    x = torch.rand(300, 3) - 0.5
    with torch.no_grad():
        assert torch.allclose(field.sdf(x), sphere_sdf(x), atol=1e-6)
    field.sdf(x).sum().backward()
    g = field.layers[-1].parametrizations.weight.original0.grad
    assert g is not None and float(g[0].abs().sum()) > 0  # the residual's scale can grow from zero


def test_a_softer_softplus_gives_the_residual_a_smoother_gradient(sphere_sdf, sphere):
    """The same residual weights with beta 100 (nearly a ReLU: the gradient jumps at each unit's kink)
    and beta 10: the residual's gradient, what it adds to the normals, changes less between surface
    points 2 mm apart (0.008 scaled), relative to its size."""
    pts, normals, _, _ = sphere.sample(2000, torch.Generator().manual_seed(2))
    step = 0.008 * torch.nn.functional.normalize(torch.cross(normals, torch.randn_like(normals), dim=-1), dim=-1)
    change = {}
    for beta in (100.0, 10.0):
        torch.manual_seed(0)
        field = GeometryField(GeometryConfig(n_layers=3, hidden=64, feature_dim=8, n_freqs=4, softplus_beta=beta,
                                             weight_norm=False))
        field.attach_prior(sphere_sdf)
        with torch.no_grad():
            field.layers[-1].weight[0] = 0.02 * torch.randn_like(field.layers[-1].weight[0])  # a trained residual
        assert field.activation.beta == beta
        g = []
        for x in (pts, pts + step):
            x = x.clone().requires_grad_(True)
            g.append(torch.autograd.grad((field.sdf(x) - sphere_sdf(x)).sum(), x)[0])
        change[beta] = float((g[1] - g[0]).norm(dim=-1).mean() / g[0].norm(dim=-1).mean())
    assert change[10.0] < 0.5 * change[100.0], change
    with pytest.raises(ImavatarError, match="softplus_beta must be positive"):
        GeometryConfig(softplus_beta=0.0)


def test_the_residual_scale_scales_what_the_network_adds_to_the_template(sphere_sdf):
    x = torch.rand(300, 3) - 0.5
    added = []
    for scale in (1.0, 0.1):
        torch.manual_seed(0)
        field = GeometryField(GeometryConfig(n_layers=2, hidden=32, feature_dim=8, n_freqs=2, residual_scale=scale))
        field.attach_prior(sphere_sdf)
        with torch.no_grad():
            field.layers[-1].bias[0] = 0.05  # a trained residual
            added.append(field.sdf(x) - sphere_sdf(x))
    assert float(added[0].abs().min()) > 0.01
    assert torch.allclose(added[1], 0.1 * added[0], atol=1e-6)


def test_a_residual_kept_off_the_parts_fades_out_over_their_boxes():
    verts, faces, centre, lo, hi = _eyeball_case(3, 2)
    main, parts = bake_parts(verts, faces, lo, hi, 24, n_dense=20_000)
    prior = TemplateSDF(24, lambda: (main, torch.from_numpy(lo), torch.from_numpy(hi), parts))
    prior.ensure()
    fields = []
    for on_parts in (True, False):
        torch.manual_seed(0)
        field = GeometryField(GeometryConfig(n_layers=2, hidden=32, feature_dim=8, n_freqs=2,
                                             residual_on_parts=on_parts)).double()
        field.attach_prior(prior.double())
        with torch.no_grad():
            field.layers[-1].bias[0] = 0.05  # a trained residual
        fields.append(field)
    lo, hi = prior.part_lo[0], prior.part_hi[0]
    ramp = 2.0 * float(((prior.hi - prior.lo) / 23).max())
    g = torch.Generator().manual_seed(5)
    deep = lo + ramp + torch.rand(500, 3, generator=g, dtype=torch.float64) * (hi - lo - 2 * ramp)
    far = centre.double() + torch.tensor([0.0, 0.0, -2.0 * RADIUS]) + torch.rand(500, 3, generator=g) * 0.1
    with torch.no_grad():
        assert torch.equal(fields[1].sdf(deep), prior(deep))  # the part keeps the template's surface
        assert torch.equal(fields[1].sdf(far), fields[0].sdf(far))  # beyond its box the residual acts as before
        assert float((fields[0].sdf(deep) - prior(deep)).abs().min()) > 0.01
    # value and gradient continuous through the fade, twice differentiable (normals, eikonal)
    x = (lo + torch.rand(40, 3, generator=g, dtype=torch.float64) * (hi - lo)).requires_grad_(True)
    assert torch.autograd.gradcheck(fields[1].sdf, (x,))
    assert torch.autograd.gradgradcheck(fields[1].sdf, (x,))


def test_loading_a_state_dict_does_not_bake_again(sphere_sdf):
    state = sphere_sdf.state_dict()
    calls = []
    loaded = TemplateSDF(40, lambda: calls.append(1))
    loaded.load_state_dict(state)
    x = torch.rand(50, 3) - 0.5
    with torch.no_grad():
        assert torch.equal(loaded(x), sphere_sdf(x)) and not calls


@pytest.mark.parametrize("parts", [False, True])
def test_the_heads_grid_reproduces_its_canonical_surface(parts):
    head = MorphableHead(resolve_subject("builtin:0"))
    prior = TemplateSDF.from_head(head, resolution=96, parts=parts)
    prior.ensure()
    assert prior.part_grid.shape[0] == (2 if parts else 0)  # the eyeballs
    surface = TemplateSurface.from_head(head, n_dense=20_000)
    pts, normals, face, _ = surface.sample(3000, torch.Generator().manual_seed(2))
    # the union's surface: samples of one part that lie inside another (an eyeball's back inside
    # the skin, the skin inside an eyeball) are not on it
    parts = mesh_components(surface.faces.numpy())
    part_of_face = np.zeros(len(surface.faces), int)
    hidden = np.zeros(len(pts), bool)
    for k, idx in enumerate(parts):
        part_of_face[idx] = k
    for k, idx in enumerate(parts):
        used, local = torch.unique(surface.faces[idx], return_inverse=True)
        own = TemplateSurface(surface.vertices[used], local, n_dense=20_000)  # one closed part: its sign is right
        inside = (own.tangent_signed_distance(pts) < -1e-4).numpy()
        hidden |= inside & (part_of_face[face.numpy()] != k)
    assert 0 < hidden.sum() < 0.1 * len(pts)
    x = pts[~hidden].clone().requires_grad_(True)
    f = prior(x)
    grad, = torch.autograd.grad(f.sum(), x)
    angle = torch.rad2deg(torch.acos(torch.nn.functional.cosine_similarity(grad, normals[~hidden], -1).clamp(-1, 1)))
    # measured at 96^3 (66 of 3000 samples hidden): |f| mean 2.1e-4 scaled units, normal error 3.4 deg,
    # 3.3 with the eyeballs on their own 41^3 grids
    assert float(f.detach().abs().mean()) < 3e-4 and float(angle.mean()) < 4.5


def test_loop_smoothing_gives_a_faceted_template_smooth_normals_near_its_surface():
    # a coarse icosphere (edges ~0.1, as the head's facets are ~4x its grid cell here too): baked as
    # is, the field's normals are its facets'; after two Loop levels they follow the sphere
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=RADIUS)
    verts, faces = torch.tensor(mesh.vertices, dtype=torch.float32), torch.tensor(mesh.faces)
    lo, hi = template_box(verts.double().numpy())
    d = torch.nn.functional.normalize(torch.randn(3000, 3, generator=torch.Generator().manual_seed(4)), dim=-1)
    err, offset = {}, {}
    for levels in (0, 2):
        v, f = loop_smoothed(verts, faces, levels)
        assert len(f) == len(faces) * 4 ** levels
        grid = bake_union(v, f, lo, hi, 64, n_dense=60_000)
        sdf = TemplateSDF(64, lambda g=grid: (g, torch.from_numpy(lo), torch.from_numpy(hi)))
        x = (RADIUS * d).requires_grad_(True)
        value = sdf(x)
        grad, = torch.autograd.grad(value.sum(), x)
        err[levels] = float(torch.rad2deg(torch.acos(torch.nn.functional.cosine_similarity(grad, d, -1).clamp(-1, 1))).mean())
        offset[levels] = float(value.detach().abs().mean())
    # measured: 0 levels 3.9 deg, 2 levels 0.9 deg; the Loop surface lies 0.009 inside the vertices' sphere
    assert err[2] < 0.4 * err[0]
    assert offset[2] < 0.1 * float((verts[faces[:, 0]] - verts[faces[:, 1]]).norm(dim=-1).mean())


def test_far_nodes_take_the_sign_of_their_region_not_of_a_wrong_nearest_vertex():
    # a sphere's distance on a grid with a few deep-inside and far-outside nodes given the wrong sign, as
    # a nearest vertex's normal gives in a concave spot: each far region keeps one sign, its majority's
    from imavatar.fields.template_sdf import _majority_signs

    R = 32
    axes = torch.linspace(-1, 1, R)
    nodes = torch.stack(torch.meshgrid(axes, axes, axes, indexing="ij"), -1).reshape(-1, 3)
    exact = nodes.norm(dim=-1) - 0.6
    band = exact.abs() < 3 * (2 / (R - 1))
    wrong = exact.clone()
    deep, far_out = torch.nonzero(exact < -0.4).flatten()[:5], torch.nonzero(exact > 0.6).flatten()[:5]
    wrong[deep], wrong[far_out] = -wrong[deep], -wrong[far_out]
    fixed = _majority_signs(wrong, band, R)
    assert torch.equal(fixed, exact)


def test_only_closed_parts_take_region_signs():
    from imavatar.fields.template_sdf import is_closed

    sphere = trimesh.creation.icosphere(subdivisions=1)
    assert is_closed(np.asarray(sphere.faces))
    assert not is_closed(np.asarray(sphere.faces[1:]))  # a hole: the inside's region would join the outside's
    # an open sphere (a cap cut off, as a FLAME head is open at the neck) keeps its inside negative; its
    # far nodes inside and outside are one region through the hole, which region signs would make positive
    big = trimesh.creation.icosphere(subdivisions=3, radius=RADIUS)
    keep = big.triangles_center[:, 2] > -0.6 * RADIUS
    verts, faces = torch.tensor(big.vertices, dtype=torch.float32), torch.tensor(big.faces[keep])
    lo, hi = template_box(verts.double().numpy())
    for smooth in (0, 2):
        grid = bake_union(verts, faces, lo, hi, 32, n_dense=20_000, smooth=smooth)
        sdf = TemplateSDF(32, lambda g=grid: (g, torch.from_numpy(lo), torch.from_numpy(hi)))
        with torch.no_grad():
            inside = sdf(torch.tensor([[0.0, 0.0, 0.1], [0.15, 0.0, 0.15], [0.0, -0.15, 0.1]]))
        assert (inside < -0.1).all(), (smooth, inside)
