"""Error-driven ray sampling (train/error_tiles.py) against slow references and analytic answers."""
from __future__ import annotations

import torch

from imavatar.data.ray_sampling import sample_from_tiles, tile_of
from imavatar.train.error_tiles import ErrorTiles, ray_errors


def slow_tile(p: int, H: int, W: int, T: int) -> int:
    """The cell whose span [i H / T, (i + 1) H / T) x [j W / T, (j + 1) W / T) holds the pixel (real numbers)."""
    r, c = divmod(p, W)
    for i in range(T):
        for j in range(T):
            if i * H / T <= r < (i + 1) * H / T and j * W / T <= c < (j + 1) * W / T:
                return i * T + j
    raise AssertionError(p)


def test_cells_cover_the_image_like_the_reference():
    H, W, T = 37, 50, 16  # sizes the grid does not divide
    p = torch.arange(H * W)
    fast = tile_of(p, H, W, T)
    assert fast.tolist() == [slow_tile(int(i), H, W, T) for i in p]
    assert set(fast.tolist()) == set(range(T * T))  # every cell holds pixels
    w = torch.zeros(T, T, dtype=torch.float64)
    w[5, 11] = 1.0  # the sampler draws exactly the pixels tile_of puts in the cell
    drawn = set(sample_from_tiles(w, H, W, 4000, torch.Generator().manual_seed(1)).tolist())
    assert drawn == set(p[fast == 5 * T + 11].tolist())


def test_samples_fall_in_the_weighted_cells_in_proportion():
    H, W, T = 64, 48, 4
    w = torch.zeros(T, T, dtype=torch.float64)
    w[1, 2], w[3, 0] = 1.0, 3.0
    g = torch.Generator().manual_seed(0)
    p = sample_from_tiles(w, H, W, 20000, g)
    cells = tile_of(p, H, W, T)
    assert set(cells.tolist()) == {1 * T + 2, 3 * T + 0}
    share = (cells == 3 * T).double().mean().item()
    assert abs(share - 0.75) < 0.015  # 4 sigma of a binomial share at n = 20000
    rows, cols = p // W, p % W  # uniform inside the cell: both halves of cell (1, 2) are used
    in_12 = cells == T + 2
    assert rows[in_12].min() == 16 and rows[in_12].max() == 31 and cols[in_12].min() == 24 and cols[in_12].max() == 35


def test_ray_errors():
    rgb = torch.tensor([[0.5, 0.5, 0.5], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [0.2, 0.2, 0.2]])
    gt = torch.tensor([[0.2, 0.5, 0.8], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.0, 1.0, 1.0]])
    hit = torch.tensor([True, True, False, False])
    mask = torch.tensor([True, False, True, False])
    e = ray_errors(rgb, gt, hit, mask)
    assert torch.allclose(e, torch.tensor([0.2, 1.0, 1.0, 0.0]))  # colour, 2 silhouette disagreements, background


def test_update_blends_visited_cells_only_and_round_trips():
    t = ErrorTiles(tiles=2, blend=0.1)
    H = W = 4
    t.update(torch.tensor([0, 1, 15]), torch.tensor([0.2, 0.4, 0.0]), H, W)
    assert torch.allclose(t.error, torch.tensor([[0.9 + 0.1 * 0.3, 1.0], [1.0, 0.9]], dtype=torch.float64))
    assert (t.weights() > 0).all()
    other = ErrorTiles(tiles=2)
    other.load_state_dict(t.state_dict())
    assert torch.equal(other.error, t.error)
    fresh = ErrorTiles(tiles=3)
    fresh.load_state_dict(t.state_dict())  # another grid: starts afresh
    assert torch.equal(fresh.error, torch.ones(3, 3, dtype=torch.float64))
