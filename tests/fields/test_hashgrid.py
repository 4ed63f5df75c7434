import dataclasses

import pytest
import torch

from imavatar.errors import ImavatarError
from imavatar.fields import FieldsConfig, GeometryConfig, GeometryField, preset
from imavatar.fields.hashgrid import HashGridEncoding, encode_reference, level_is_hashed

# resolutions 2, 4, 8, 16: level 0 is dense (27 <= 64 rows), the others hashed into 64 rows
TINY = dict(n_levels=4, n_features=2, log2_table_size=6, base_resolution=2, growth=2.0, bound=1.0, coarse_levels=2)


def tiny_grid(dtype=torch.float32) -> HashGridEncoding:
    torch.manual_seed(0)
    enc = HashGridEncoding(**TINY).to(dtype)
    with torch.no_grad():
        enc.table.normal_()  # visible features, not the 1e-4 start
    return enc


def hash_geometry(**kw) -> GeometryConfig:
    return GeometryConfig(n_layers=2, hidden=32, feature_dim=4, n_freqs=2, encoding="hashgrid", hash_levels=4,
                          hash_log2_size=8, hash_base_resolution=4, hash_growth=2.0, hash_coarse_levels=2, **kw)


def test_tiny_grid_has_dense_and_hashed_levels():
    enc = tiny_grid()
    assert enc.resolutions == [2, 4, 8, 16]
    assert [level_is_hashed(r, enc.table_size) for r in enc.resolutions] == [False, True, True, True]
    assert enc.table.shape == (2, 27 + 3 * 64) and enc.out_dim == 8


@pytest.mark.parametrize("progress,log2_size", [(0.0, 6), (0.37, 6), (1.0, 6), (1.0, 4), (1.0, 14)])
def test_fast_path_matches_reference(progress, log2_size):
    # 2^4 rows: every level hashed; 2^14: every level dense; 2^6: both kinds
    torch.manual_seed(0)
    enc = HashGridEncoding(**{**TINY, "log2_table_size": log2_size}).double()
    with torch.no_grad():
        enc.table.normal_()
    assert enc.n_dense == {4: 0, 6: 1, 14: 4}[log2_size]
    enc.set_progress(progress)
    # inside the box, outside it (reads the faces) and exactly on its faces
    x = torch.cat([torch.rand(200, 3, dtype=torch.float64) * 2.6 - 1.3,
                   torch.tensor([[1.0, -1.0, 0.3], [-1.0, 1.0, 1.0]], dtype=torch.float64)]).requires_grad_(True)
    fast, ref = enc(x), encode_reference(enc, x)
    torch.testing.assert_close(fast, ref)
    r = torch.randn_like(fast)
    g_fast = torch.autograd.grad((fast * r).sum(), [x, enc.table])
    g_ref = torch.autograd.grad((ref * r).sum(), [x, enc.table])
    for a, b in zip(g_fast, g_ref):
        torch.testing.assert_close(a, b)


def test_gradcheck_and_gradgradcheck():
    enc = tiny_grid(torch.float64)
    x = (torch.rand(6, 3, dtype=torch.float64) * 1.8 - 0.9).requires_grad_(True)
    table = enc.table.detach().clone().requires_grad_(True)

    def fn(x, table):
        return torch.func.functional_call(enc, {"table": table}, (x,))

    assert torch.autograd.gradcheck(fn, (x, table))
    # second derivatives: what the eikonal term and the implicit-gradient step backprop through
    assert torch.autograd.gradgradcheck(fn, (x, table))


def test_field_second_derivatives_reach_the_table():
    torch.manual_seed(0)
    g = GeometryField(hash_geometry()).double()
    with torch.no_grad():
        for p in g.parameters():
            p.add_(0.1 * torch.randn_like(p))
    x = (torch.rand(5, 3, dtype=torch.float64) - 0.5).requires_grad_(True)
    assert torch.autograd.gradgradcheck(g.sdf, (x,))
    grad, = torch.autograd.grad(g.sdf(x).sum(), x, create_graph=True)
    ((grad.norm(dim=-1) - 1) ** 2).sum().backward()
    assert g.hashgrid.table.grad.abs().sum() > 0


def test_coarse_to_fine_opens_levels_in_order():
    enc = tiny_grid()
    x = torch.rand(50, 3) * 2 - 1
    enc.set_progress(0.0)
    torch.testing.assert_close(enc.weights(), torch.tensor([1.0, 1.0, 0.0, 0.0]))
    out = enc(x).view(50, 4, 2)
    assert (out[:, 2:] == 0).all() and (out[:, :2] != 0).all()  # only the coarsest levels at the start
    enc.set_progress(0.5)
    torch.testing.assert_close(enc.weights(), torch.tensor([1.0, 1.0, 1.0, 0.0]))
    enc.set_progress(1.0)
    assert (enc(x) != 0).all()
    for bad in (-0.1, 1.5):
        with pytest.raises(ImavatarError, match="progress"):
            enc.set_progress(bad)


def test_hashgrid_features_are_unread_at_initialisation():
    torch.manual_seed(0)
    g = GeometryField(hash_geometry())
    plain = GeometryField(dataclasses.replace(hash_geometry(), encoding="frequency"))
    x = torch.randn(100, 3)
    with torch.no_grad():
        before = g.sdf(x)
        g.hashgrid.table.normal_()  # the hash features are not read at initialisation
        torch.testing.assert_close(g.sdf(x), before)
    assert g.hashgrid.table.numel() > 0 and plain.hashgrid is None
    plain.set_progress(0.5)  # a no-op without a hash grid


def test_hashgrid_config_and_state_round_trip():
    cfg = preset("cpu")
    cfg.geometry = hash_geometry()
    data = cfg.to_dict()
    assert FieldsConfig.from_dict(data) == cfg
    torch.manual_seed(0)
    g = GeometryField(cfg.geometry)
    with torch.no_grad():
        g.hashgrid.table.normal_()
    g.set_progress(0.3)
    torch.manual_seed(1)
    h = GeometryField(FieldsConfig.from_dict(data).geometry)
    h.load_state_dict(g.state_dict())
    x = torch.randn(20, 3)
    torch.testing.assert_close(h(x)[0], g(x)[0])
    assert float(h.hashgrid.progress) == pytest.approx(0.3)


def test_old_configs_load_and_bad_values_fail_in_one_line():
    old = preset("cpu").to_dict()
    for key in [k for k in old["geometry"] if k == "encoding" or k.startswith("hash_")]:
        del old["geometry"][key]  # a checkpoint written before the hash grid existed
    assert FieldsConfig.from_dict(old).geometry.encoding == "frequency"
    with pytest.raises(ImavatarError, match="encoding"):
        FieldsConfig.from_dict({"geometry": {"encoding": "grid"}})
    bad = [dict(hash_levels=0), dict(hash_features=0), dict(hash_log2_size=40), dict(hash_base_resolution=0),
           dict(hash_growth=0.5), dict(hash_bound=0.0), dict(hash_coarse_levels=9)]
    for values in bad:
        name = next(iter(values))
        with pytest.raises(ImavatarError, match=name):
            GeometryField(dataclasses.replace(hash_geometry(), **values))
