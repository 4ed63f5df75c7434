"""The hash-grid texture (TextureConfig.encoding = 'hashgrid', preset cpu-tex)."""
import torch

from imavatar.fields.presets import TextureConfig, preset
from imavatar.fields.texture import TextureField
from imavatar.train.template_init import TABLE_LR_FACTOR, parameter_groups


def _inputs(x: torch.Tensor, feature_dim: int):
    n = x.shape[0]
    return (x, torch.nn.functional.normalize(torch.ones(n, 3), dim=-1), torch.zeros(n, 50), torch.zeros(n, 3),
            torch.zeros(n, feature_dim))


def _stripes(x: torch.Tensor) -> torch.Tensor:
    """An albedo with 2 mm stripes (scaled units: the head is ~0.64 wide): [N, 3] -> [N, 3]"""
    s = (torch.sin(x[:, :1] * 2 * torch.pi / 0.01) > 0).float()
    return torch.cat([0.2 + 0.6 * s, 0.3 + 0.2 * s, 0.5 - 0.3 * s], 1)


def _fit(cfg: TextureConfig, steps: int, seed: int = 0) -> float:
    torch.manual_seed(seed)
    tf = TextureField(cfg, feature_dim=8)
    groups = parameter_groups(tf)
    opt = torch.optim.Adam([{"params": g["params"], "lr": 2e-3 * g["lr_factor"]} for g in groups])
    g = torch.Generator().manual_seed(seed)
    for _ in range(steps):
        x = torch.rand(512, 3, generator=g) * 0.1 - 0.05
        loss = (tf(*_inputs(x, 8)) - _stripes(x)).abs().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        x = torch.rand(4096, 3, generator=g) * 0.1 - 0.05
        return float((tf(*_inputs(x, 8)) - _stripes(x)).abs().mean())


def test_hash_texture_tables_learn_at_the_table_rate_and_x_gets_a_gradient():
    cfg = preset("cpu-tex").texture
    tf = TextureField(cfg, feature_dim=8)
    tables = {id(p) for p in tf.table_parameters()}
    assert tables and tables == {id(p) for p in tf.hashgrid.parameters()}
    group = [g for g in parameter_groups(tf) if g["lr_factor"] == TABLE_LR_FACTOR]
    assert len(group) == 1 and {id(p) for p in group[0]["params"]} == tables
    x = (torch.rand(64, 3) * 0.4 - 0.2).requires_grad_(True)
    rgb = tf(*_inputs(x, 8))
    assert rgb.shape == (64, 3) and ((rgb > 0) & (rgb < 1)).all()
    (grad,) = torch.autograd.grad(rgb.sum(), x)  # the implicit surface gradient flows through x_c
    assert torch.isfinite(grad).all()
    # the frequency texture has no tables
    assert TextureField(preset("cpu").texture, feature_dim=8).table_parameters() == []


def test_hash_texture_fits_millimetre_stripes_that_the_frequency_texture_blurs():
    base = TextureConfig(n_layers=2, hidden=32, n_freqs=8, shading="none")
    hashed = TextureConfig(n_layers=2, hidden=32, n_freqs=8, shading="none", encoding="hashgrid",
                           hash_levels=12, hash_log2_size=15, hash_growth=1.5)
    err_freq, err_hash = _fit(base, 150), _fit(hashed, 150)
    assert err_freq > 0.12  # the stripes are finer than 8 frequencies resolve in 150 steps
    assert err_hash < 0.6 * err_freq, (err_hash, err_freq)
