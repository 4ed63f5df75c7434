"""The template prior of the deformation field: the template's E, P, W as a continuous field."""
from __future__ import annotations

import pytest
import torch

from imavatar.fields.deformation import DeformationField
from imavatar.fields.presets import DeformationConfig
from imavatar.fields.template_prior import TemplatePrior, trilinear_corners
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject


@pytest.fixture(scope="module")
def head():
    return MorphableHead(resolve_subject("builtin:0"))


@pytest.fixture(scope="module")
def field(head):
    f = DeformationField(DeformationConfig(n_layers=2, hidden=32))
    f.attach_prior(TemplatePrior.from_head(head, resolution=64))
    return f


def test_trilinear_weights_are_a_partition_of_unity_and_exact_at_nodes():
    lo, hi, R = torch.zeros(3), torch.ones(3), 5
    x = torch.rand(200, 3)
    flat, w = trilinear_corners(x, lo, hi, R)
    assert torch.allclose(w.sum(-1), torch.ones(200), atol=1e-6) and (w >= 0).all()
    assert flat.min() >= 0 and flat.max() < R ** 3
    node = torch.tensor([[0.25, 0.5, 0.75]])  # a grid node: all weight on it
    flat, w = trilinear_corners(node, lo, hi, R)
    assert float(w.max()) == pytest.approx(1.0) and int(flat[0, w[0].argmax()]) == (1 * R + 2) * R + 3


def test_untrained_field_with_prior_deforms_as_the_template_at_its_vertices(head, field):
    verts = head.canonical_mesh().detach()
    with torch.no_grad():
        out = field(verts)
    # a vertex blends the vertices nearest its 8 grid nodes: neighbours, whose values are close
    # (relative squared error at 64^3: E 0.022, P 0.060, W 0.025; 0.09, 0.22, 0.08 at 32^3)
    for pred, gt in ((out.E, head.expr_dirs), (out.P, head.pose_dirs), (out.W, head.weights)):
        rel = float((pred - gt).pow(2).mean() / gt.pow(2).mean())
        assert rel < 0.1
    assert torch.allclose(out.W.sum(-1), torch.ones(len(verts)), atol=1e-5)


def test_blended_path_equals_contracting_the_full_bases(field):
    x = torch.rand(300, 3) * 0.8 - 0.4
    coeffs, frame = torch.randn(3, 86), torch.randint(0, 3, (300,))
    with torch.no_grad():
        out = field(x)
        offset, W = field.blended(x, coeffs, frame)
        assert torch.allclose(offset, torch.einsum("nkd,nk->nd", out.bases, coeffs[frame]), atol=1e-6)
        assert torch.allclose(W, out.W, atol=1e-6)
        assert torch.allclose(field.skinning_weights(x), out.W, atol=1e-6)


def test_prior_offset_is_continuous_and_its_gradient_matches_finite_differences(field):
    torch.manual_seed(0)
    x = (torch.rand(16, 3) * 0.6 - 0.3).double().requires_grad_(True)
    coeffs, frame = torch.randn(1, 86).double(), torch.zeros(16, dtype=torch.long)
    prior = field.prior
    offset, _ = prior.blended(x, coeffs, frame)
    grad = torch.autograd.grad(offset[:, 0].sum(), x)[0]
    h = 1e-6
    for d in range(3):
        e = torch.zeros(3, dtype=torch.float64)
        e[d] = h
        with torch.no_grad():
            fd = (prior.blended(x + e, coeffs, frame)[0][:, 0] - prior.blended(x - e, coeffs, frame)[0][:, 0]) / (2 * h)
        assert torch.allclose(grad[:, d], fd, rtol=1e-4, atol=1e-7)


def test_prior_adds_no_state_so_checkpoints_keep_their_keys(head, field):
    plain = DeformationField(DeformationConfig(n_layers=2, hidden=32))
    assert list(field.state_dict()) == list(plain.state_dict())


def _plane(n: int = 9):
    """A square of (n-1)^2 x 2 triangles in z = 0 over [-0.5, 0.5]^2 -> vertices [n^2, 3], faces [F, 3]."""
    u = torch.linspace(-0.5, 0.5, n)
    verts = torch.stack([*torch.meshgrid(u, u, indexing="ij"), torch.zeros(n, n)], -1).reshape(-1, 3)
    i = torch.arange(n - 1)
    a = (i[:, None] * n + i[None, :]).reshape(-1)
    faces = torch.cat([torch.stack([a, a + n, a + 1], -1), torch.stack([a + 1, a + n, a + n + 1], -1)])
    return verts, faces


@pytest.mark.parametrize("sampling", ["vertex", "surface"])
def test_a_tangential_linear_field_is_reproduced_by_surface_sampling_only(sampling):
    # E_0 = (x, 0, 0) on a plane: the mesh interpolates it exactly, so a prior that samples the
    # surface must too (to its sample spacing); the nearest vertex is up to half a diagonal away
    verts, faces = _plane()
    bases = torch.zeros(len(verts), 86, 3)
    bases[:, 0, 0] = verts[:, 0]
    W = torch.zeros(len(verts), 5)
    W[:, 0] = 1
    prior = TemplatePrior(bases, W, verts, resolution=40, faces=faces, sampling=sampling)
    torch.manual_seed(0)
    x = torch.rand(500, 3) * torch.tensor([0.8, 0.8, 0.02]) - torch.tensor([0.4, 0.4, 0.01])
    x.requires_grad_(True)
    b, w = prior.fields(x)
    err = (b[:, 0, 0] - x[:, 0]).abs().detach()
    slope = torch.autograd.grad(b[:, 0, 0].sum(), x)[0][:, 0]  # the field's tangential derivative: 1
    assert torch.allclose(w.sum(-1), torch.ones(500), atol=1e-5)
    if sampling == "surface":
        assert float(err.max()) < 0.01 and float((slope - 1).abs().mean()) < 0.1
    else:  # edges 0.125 long: steps of up to half an edge, slopes that jump between 0 and ~3
        assert float(err.max()) > 0.03 and float((slope - 1).abs().mean()) > 0.5


def test_surface_sampling_varies_along_the_template_as_its_interpolation_does(head):
    # the change of the head's E, P, W between two points of one canonical face (what the Jacobian,
    # and so the deformed normals, see), against the mesh's own barycentric interpolation (relative
    # squared error, measured at 64^3: vertex 0.17 / 0.26 / 0.32, surface 0.13 / 0.04 / 0.21)
    from imavatar.morphable.template_surface import TemplateSurface

    surface = TemplateSurface.from_head(head, n_dense=20_000)
    gen = torch.Generator().manual_seed(3)
    _, _, face, b1 = surface.sample(4000, gen)
    b2 = torch.distributions.Dirichlet(torch.ones(3)).sample((4000,))
    ends = [surface.interpolate(surface.vertices, face, b) for b in (b1, b2)]
    truth = [surface.interpolate(v, face, b2) - surface.interpolate(v, face, b1)
             for v in (head.expr_dirs, head.pose_dirs, head.weights)]
    rel = {}
    for sampling in ("vertex", "surface"):
        prior = TemplatePrior.from_head(head, resolution=64, sampling=sampling)
        with torch.no_grad():
            (b_1, w_1), (b_2, w_2) = (prior.fields(p.float()) for p in ends)
        pred = (b_2[:, :50] - b_1[:, :50], b_2[:, 50:] - b_1[:, 50:], w_2 - w_1)
        rel[sampling] = [float((p - t).pow(2).mean() / t.pow(2).mean()) for p, t in zip(pred, truth)]
    assert all(s < v for s, v in zip(rel["surface"], rel["vertex"]))
    assert sum(rel["surface"]) < 0.7 * sum(rel["vertex"])


def test_trilinear_corners_and_row_blends_match_their_definitions():
    from imavatar.fields.template_prior import blend_rows, gather_rows, trilinear_corners, trilinear_corners_reference

    torch.manual_seed(0)
    lo, hi = torch.tensor([-1.0, 0.0, -0.5]), torch.tensor([1.0, 2.0, 0.5])
    x = (torch.rand(300, 3) * 3 - 1).double().requires_grad_(True)  # some outside the box
    fast, slow = trilinear_corners(x, lo.double(), hi.double(), 7), trilinear_corners_reference(x, lo.double(), hi.double(), 7)
    assert torch.equal(fast[0], slow[0]) and torch.allclose(fast[1], slow[1], atol=1e-15)
    u = torch.randn(300, 8, dtype=torch.float64)
    g_fast, = torch.autograd.grad((fast[1] * u).sum(), x)
    g_slow, = torch.autograd.grad((slow[1] * u).sum(), x)
    assert torch.allclose(g_fast, g_slow, atol=1e-12)
    table = torch.randn(7 ** 3, 5, dtype=torch.float64)
    assert torch.equal(gather_rows(table, fast[0]), table[fast[0]])
    assert torch.allclose(blend_rows(table, fast[0], fast[1]), (table[fast[0]] * fast[1][..., None]).sum(1), atol=1e-12)


def test_node_sources_are_cached_by_mesh_and_grid(head, tmp_path, monkeypatch):
    import numpy as np

    from imavatar.fields.template_prior import grid_nearest_surface, node_sources, template_box

    monkeypatch.setenv("IMAVATAR_CACHE_DIR", str(tmp_path))
    v = head.canonical_mesh().detach().double().numpy()
    f = head.faces.numpy()
    lo, hi = template_box(v)
    vid, bary = node_sources(v, f, lo, hi, 16, "surface")
    assert len(list(tmp_path.glob("prior-*.npz"))) == 1
    ref_vid, ref_bary = grid_nearest_surface(v, f, lo, hi, 16)
    np.testing.assert_array_equal(vid, ref_vid)
    np.testing.assert_allclose(bary, ref_bary, atol=1e-7)
    again = node_sources(v, f, lo, hi, 16, "surface")  # read back: the same numbers
    np.testing.assert_array_equal(again[0], vid)
    np.testing.assert_array_equal(again[1], bary)
    node_sources(v + 1e-3, f, lo, hi, 16, "surface")  # another mesh, another entry
    node_sources(v, f, lo, hi, 16, "vertex")
    assert len(list(tmp_path.glob("prior-*.npz"))) == 3
