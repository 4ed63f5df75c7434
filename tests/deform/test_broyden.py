import torch

from imavatar.deform import broyden
from imavatar.morphable.lbs import batch_rodrigues, skin_points, transform_mat


def _random_lbs(seed: int, n_bones: int = 5):
    """A known LBS map with random bones and smooth random weights W(x) = softmax(A x + b)."""
    g = torch.Generator().manual_seed(seed)
    d = dict(dtype=torch.float64)
    R = batch_rodrigues(0.3 * torch.randn(n_bones, 3, generator=g, **d))
    T = transform_mat(R, 0.1 * torch.randn(n_bones, 3, generator=g, **d))  # [J, 4, 4]
    A, b = torch.randn(n_bones, 3, generator=g, **d), torch.randn(n_bones, generator=g, **d)

    def weights(x):
        return torch.softmax(x @ A.t() + b, -1)

    def forward(x):  # [M, 3] -> [M, 3]
        return skin_points(x[:, None], weights(x)[:, None], T[None].expand(x.shape[0], -1, -1, -1))[:, 0]

    return forward, weights, T


def test_broyden_inverts_random_lbs():
    forward, weights, T = _random_lbs(0)
    g = torch.Generator().manual_seed(1)
    x_true = torch.randn(500, 3, generator=g, dtype=torch.float64)
    x_true = 0.5 * x_true / x_true.norm(dim=-1, keepdim=True).clamp_min(1.0)
    x_d = forward(x_true)
    found = torch.zeros(500, dtype=torch.bool)
    # SNARF-style: several rigid initial guesses (inverse bones), inverse blended rotation as J^-1
    for j in range(T.shape[0]):
        Tinv = torch.linalg.inv(T[j])
        x0 = x_d @ Tinv[:3, :3].t() + Tinv[:3, 3]
        J0 = torch.linalg.inv(torch.einsum("mj,jrc->mrc", weights(x0), T[:, :3, :3]))
        res = broyden(lambda x, idx: forward(x) - x_d[idx], x0, J0, max_steps=30, cvg_thresh=1e-9)
        err = (res.x - x_true).norm(dim=-1)
        assert (res.residual[res.valid] < 1e-9).all()
        found |= res.valid & (err < 1e-5)
        assert (err[res.valid] < 1e-5).all()  # every converged candidate is the true point
    assert found.all()


def test_broyden_reports_invalid_where_no_root_exists():
    target = torch.tensor([[0.5, -0.2, 0.1], [1.5, 0.0, 0.0], [0.0, -3.0, 0.0]], dtype=torch.float64)

    def fn(x, idx):  # tanh maps R^3 into the open unit cube
        return torch.tanh(x) - target[idx]

    res = broyden(fn, torch.zeros(3, 3, dtype=torch.float64), torch.eye(3, dtype=torch.float64).expand(3, 3, 3),
                  max_steps=50, cvg_thresh=1e-8, dvg_thresh=1e3)
    assert res.valid.tolist() == [True, False, False]
    torch.testing.assert_close(torch.tanh(res.x[0]), target[0])


def test_broyden_stops_diverging_systems_and_evaluates_only_active_ones():
    calls = []

    def fn(x, idx):
        calls.append(idx.numel())
        return x * torch.tensor([1.0, 2.0, 3.0]) - 1.0

    x0 = torch.zeros(6, 3)
    x0[3:] = 100.0  # residual above the divergence threshold from the start
    res = broyden(fn, x0, torch.eye(3).expand(6, 3, 3) * 0.5, max_steps=40, cvg_thresh=1e-5, dvg_thresh=50.0)
    assert res.valid.tolist() == [True, True, True, False, False, False]
    assert calls[0] == 6 and max(calls[1:]) == 3  # diverged systems are never stepped
    torch.testing.assert_close(res.x[:3], torch.tensor([1.0, 0.5, 1 / 3]).expand(3, 3), atol=1e-5, rtol=0)
