"""The narrow-band sdf grid against the dense one (extract/marching.py's sample_grid): the same
signs everywhere, exact values around the surface, and marching cubes gives the same mesh."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from imavatar.export.narrowband import band_canonical_mesh, sample_narrow_band
from imavatar.extract.marching import mesh_from_grid, sample_grid


def two_spheres_and_a_plate(points: torch.Tensor) -> torch.Tensor:
    """An exact-distance union: two spheres and a plate thinner than one grid step (thin parts are what a
    too-coarse band would lose)."""
    a = (points - torch.tensor([-0.35, 0.0, 0.0])).norm(dim=1) - 0.3
    b = (points - torch.tensor([0.4, 0.1, 0.0])).norm(dim=1) - 0.22
    q = (points - torch.tensor([0.0, -0.62, 0.0])).abs() - torch.tensor([0.5, 0.01, 0.3])  # between coarse nodes
    plate = q.clamp(min=0).norm(dim=1) + q.max(dim=1).values.clamp(max=0)
    return torch.minimum(torch.minimum(a, b), plate)


@pytest.mark.parametrize("res", [33, 64])  # 33: the lattice ends on a coarse node; 64: a short last cell
def test_band_grid_is_the_dense_grid_where_marching_cubes_looks(res):
    lo, hi = np.full(3, -1.0), np.full(3, 1.0)
    dense, spacing = sample_grid(two_spheres_and_a_plate, lo, hi, res)
    band, band_spacing, evaluated = sample_narrow_band(two_spheres_and_a_plate, lo, hi, res, lipschitz=1.0)
    assert np.allclose(band_spacing, spacing)
    assert evaluated < 0.5 * res ** 3  # the point of it
    assert np.array_equal(band > 0, dense > 0)
    # every grid cell with a sign change has its eight corners exact
    sign = dense > 0
    crossing = np.zeros((res - 1,) * 3, bool)
    for di in (0, 1):
        for dj in (0, 1):
            for dk in (0, 1):
                crossing |= sign[di:res - 1 + di, dj:res - 1 + dj, dk:res - 1 + dk] != sign[:-1, :-1, :-1]
    corner = np.zeros_like(sign)
    for di in (0, 1):
        for dj in (0, 1):
            for dk in (0, 1):
                corner[di:res - 1 + di, dj:res - 1 + dj, dk:res - 1 + dk] |= crossing
    np.testing.assert_array_equal(band[corner], dense[corner])
    a, b = mesh_from_grid(band, lo, spacing), mesh_from_grid(dense, lo, spacing)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.vertices, b.vertices)


def test_band_mesh_of_a_checkpoint_is_the_extracted_mesh(checkpoint):
    from imavatar.extract.avatar_mesh import canonical_mesh
    from imavatar.train.model_io import load_trained_avatar

    avatar = load_trained_avatar(checkpoint).avatar
    ref, mine = canonical_mesh(avatar, 40, progress=False), band_canonical_mesh(avatar, 40)
    np.testing.assert_array_equal(mine.faces, ref.faces)
    np.testing.assert_array_equal(mine.vertices, ref.vertices)
