import torch

from imavatar.train.pseudo_gt import NearestVertexLookup


def test_nearest_vertex_matches_brute_force():
    g = torch.Generator().manual_seed(0)
    verts = torch.rand(500, 3, generator=g)
    lookup = NearestVertexLookup(verts, torch.zeros(500, 50, 3), torch.zeros(500, 36, 3), torch.zeros(500, 5), 0.05)
    pts = torch.rand(300, 3, generator=g)
    idx, dist = lookup.nearest(pts)
    ref_idx, ref_dist = lookup.nearest_brute_force(pts)
    assert torch.equal(idx, ref_idx)
    assert torch.allclose(dist, ref_dist, atol=1e-6)
    _, valid = lookup(pts)
    assert torch.equal(valid, ref_dist < 0.05)
