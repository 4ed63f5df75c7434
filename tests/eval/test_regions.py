import numpy as np
import pytest
from skimage.measure import points_in_poly
from scipy.spatial import ConvexHull

from imavatar.errors import ImavatarError
from imavatar.eval.regions import face_interior_mask, keypoints_to_pixels, normal_angular_error_deg


def square_keypoints(lo, hi, n=68, seed=0):
    """n points: the 4 corners, more on the edges and the rest strictly inside."""
    rng = np.random.default_rng(seed)
    corners = np.array([[lo, lo], [hi, lo], [hi, hi], [lo, hi]], float)
    t = rng.uniform(lo, hi, 20)
    edges = np.stack([t, np.full(20, lo)], 1)
    inside = rng.uniform(lo + 1, hi - 1, size=(n - 24, 2))
    return np.concatenate([corners, edges, inside])


@pytest.mark.parametrize("n", [68, 70])
def test_square_of_keypoints_gives_that_square(n):
    k = square_keypoints(10.5, 20.5, n)  # pixel centres of columns/rows 10 and 20
    mask = face_interior_mask(k, 32, 40)
    expected = np.zeros((32, 40), bool)
    expected[10:21, 10:21] = True
    assert np.array_equal(mask, expected)


def test_square_on_pixel_edges():
    k = square_keypoints(4.0, 12.0)  # edges between pixels: columns 4..11 have centres inside
    mask = face_interior_mask(k, 16, 16)
    expected = np.zeros((16, 16), bool)
    expected[4:12, 4:12] = True
    assert np.array_equal(mask, expected)


def test_hull_matches_half_plane_reference():
    rng = np.random.default_rng(1)
    k = rng.normal([30, 25], [9, 12], size=(68, 2))  # (u, v)
    mask = face_interior_mask(k, 50, 60)
    hull = k[ConvexHull(k).vertices]  # counter-clockwise in (u, v)
    vv, uu = np.mgrid[:50, :60]
    c = np.stack([uu + 0.5, vv + 0.5], -1)  # pixel centres [H, W, 2]
    a, b = hull, np.roll(hull, -1, axis=0)
    edge = b - a
    side = edge[:, 0] * (c[..., None, 1] - a[:, 1]) - edge[:, 1] * (c[..., None, 0] - a[:, 0])
    side /= np.linalg.norm(edge, axis=1)  # signed distance to each edge line [H, W, E]
    inside, clear = (side >= 0).all(-1), np.abs(side).min(-1) > 1e-6
    assert inside.sum() > 200
    assert np.array_equal(mask[clear], inside[clear])
    assert np.array_equal(points_in_poly(c[clear], hull), inside[clear])


def test_keypoints_to_pixels():
    k = np.array([[-1.0, -1.0], [1.0, 1.0], [0.0, 0.5]])
    assert np.allclose(keypoints_to_pixels(k, 256), [[0, 0], [256, 256], [128, 192]])


@pytest.mark.parametrize("k, match", [
    (np.zeros((10, 2)), "68 or 70"),
    (np.zeros((68, 3)), r"\[N, 2\]"),
    (np.full((68, 2), np.nan), "NaN"),
    (np.stack([np.arange(68.0), np.arange(68.0)], 1), "degenerate"),
])
def test_bad_keypoints(k, match):
    with pytest.raises(ImavatarError, match=match):
        face_interior_mask(k, 32, 32)


def rotate_x(n, deg):
    t = np.radians(deg)
    R = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    return n @ R.T


@pytest.fixture
def normals():
    rng = np.random.default_rng(2)
    n = rng.normal(size=(12, 14, 3))
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def test_normal_error_known_angles(normals):
    assert normal_angular_error_deg(normals, normals) == 0.0
    # rotating normals that are perpendicular to the axis by 30 deg gives exactly 30 deg
    perp = normals.copy()
    perp[..., 0] = 0
    perp /= np.linalg.norm(perp, axis=-1, keepdims=True)
    assert normal_angular_error_deg(rotate_x(perp, 30), perp) == pytest.approx(30.0)
    assert normal_angular_error_deg(rotate_x(perp, 1e-4), perp) == pytest.approx(1e-4, rel=1e-6)
    assert normal_angular_error_deg(-perp, perp) == pytest.approx(180.0)
    # lengths do not matter
    assert normal_angular_error_deg(3 * rotate_x(perp, 30), 0.5 * perp) == pytest.approx(30.0)


def test_normal_error_region(normals):
    mask = np.zeros(normals.shape[:2], bool)
    mask[2:5, 3:9] = True
    pred = normals.copy()
    pred[~mask] = -pred[~mask]
    assert normal_angular_error_deg(pred, normals, mask) == pytest.approx(0.0, abs=1e-6)


def test_normal_error_bad_inputs(normals):
    with pytest.raises(ImavatarError, match="differ in shape"):
        normal_angular_error_deg(normals[:, :-1], normals)
    zero = normals.copy()
    zero[0, 0] = 0
    with pytest.raises(ImavatarError, match="zero-length"):
        normal_angular_error_deg(zero, normals)
    with pytest.raises(ImavatarError, match="region is empty"):
        normal_angular_error_deg(normals, normals, np.zeros(normals.shape[:2], bool))
