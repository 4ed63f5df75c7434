import numpy as np
import pytest
import trimesh

from imavatar.errors import ImavatarError
from imavatar.eval import geometry_metrics as gm

PLATE_V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
PLATE_F = np.array([[0, 1, 2], [0, 2, 3]])


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=4, radius=1.0)
    return np.asarray(m.vertices), np.asarray(m.faces)


def test_mesh_to_itself(sphere):
    r = gm.compare_meshes(*sphere, *sphere, n_samples=20_000)
    assert r["chamfer"] == 0.0 and r["normal_consistency"] == pytest.approx(1.0)


def test_plate_translated_along_its_normal():
    d = 0.1
    r = gm.compare_meshes(PLATE_V, PLATE_F, PLATE_V + [0, 0, d], PLATE_F, n_samples=20_000)
    assert r["chamfer_a_to_b"] == pytest.approx(d, rel=0.01)
    assert r["chamfer_b_to_a"] == pytest.approx(d, rel=0.01)
    assert gm.chamfer_distance(PLATE_V, PLATE_F, PLATE_V + [0, 0, d], PLATE_F, 20_000) == pytest.approx(d, rel=0.01)


def test_sphere_shifted_by_a_translation(sphere):
    # point p of the unit sphere lies | |p - t| - 1 | from the shifted sphere; cos(p, t) is
    # uniform in [-1, 1] on a sphere, which gives the expected distance (about |t| / 2)
    d = 0.2
    c = np.linspace(-1, 1, 200_001)
    expected = np.abs(np.sqrt(1 - 2 * d * c + d * d) - 1).mean()
    v, f = sphere
    cd = gm.chamfer_distance(v, f, v + [d, 0, 0], f, n_samples=50_000)
    assert cd == pytest.approx(expected, rel=0.03)  # sampling adds a small positive bias
    assert cd > expected


def test_matches_brute_force_nearest_neighbours(sphere):
    v, f = sphere
    v2 = v * [1.1, 0.9, 1.0] + [0.02, 0, 0]
    n = 1000
    r = gm.compare_meshes(v, f, v2, f, n_samples=n, seed=3)
    pa, _ = gm.surface_samples(trimesh.Trimesh(v, f, process=False), n, 3)
    pb, _ = gm.surface_samples(trimesh.Trimesh(v2, f, process=False), n, 3)
    dist = np.linalg.norm(pa[:, None] - pb[None], axis=-1)  # [n, n]
    assert r["chamfer_a_to_b"] == pytest.approx(dist.min(1).mean(), rel=1e-12)
    assert r["chamfer_b_to_a"] == pytest.approx(dist.min(0).mean(), rel=1e-12)


def test_normal_consistency_of_tilted_plate():
    a = np.radians(20)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    tilted = (PLATE_V - 0.5) @ R.T + 0.5
    assert gm.normal_consistency(PLATE_V, PLATE_F, tilted, PLATE_F, 5000) == pytest.approx(np.cos(a))
    # orientation does not count
    assert gm.normal_consistency(PLATE_V, PLATE_F, PLATE_V, PLATE_F[:, ::-1], 5000) == pytest.approx(1.0)


def test_keypoint_error():
    gt = np.array([[0.0, 0.0], [10.0, 10.0]])
    pred = gt + [[3.0, 4.0], [0.0, -1.0]]
    assert gm.keypoint_error_px(pred, gt) == pytest.approx(3.0)
    assert gm.keypoint_error_px(gt, gt) == 0.0


@pytest.mark.parametrize("faces, match", [
    (np.array([[0, 1, 4]]), r"indices must lie in \[0, 3\]"),
    (np.array([[0, 1]]), r"\[F, 3\]"),
    (np.array([[0.0, 1.0, 2.0]]), "integer"),
    (np.zeros((0, 3), int), "F > 0"),
    (np.array([[0, 0, 0]]), "zero surface area"),
])
def test_bad_meshes(faces, match):
    with pytest.raises(ImavatarError, match=match):
        gm.chamfer_distance(PLATE_V, PLATE_F, PLATE_V, faces, 100)


def test_bad_keypoints():
    with pytest.raises(ImavatarError, match="differ in shape"):
        gm.keypoint_error_px(np.zeros((68, 2)), np.zeros((70, 2)))
    with pytest.raises(ImavatarError, match="NaN"):
        gm.keypoint_error_px(np.full((2, 2), np.nan), np.zeros((2, 2)))


def test_smooth_normals_at_a_fine_spheres_closest_points_are_radial():
    m = trimesh.creation.icosphere(subdivisions=5)
    rng = np.random.default_rng(1)
    p = rng.normal(size=(2000, 3))
    p = p / np.linalg.norm(p, axis=1, keepdims=True) * rng.uniform(0.99, 1.01, (2000, 1))  # off the surface too
    n = gm.smooth_normals_at(np.asarray(m.vertices), np.asarray(m.faces), p)
    radial = p / np.linalg.norm(p, axis=1, keepdims=True)
    angle = np.degrees(np.arccos(np.clip((n * radial).sum(1), -1, 1)))
    assert angle.mean() < 0.05 and angle.max() < 0.3  # measured 0.03 and 0.17 deg (the facets' vertex normals)


def test_the_shading_normal_gap_vanishes_on_spheres_and_is_large_at_a_boxs_edges():
    # an icosphere's interpolated normals are the sphere's own: the gap is the Loop surface's distance
    # from a sphere, which halves with each subdivision (measured 0.94, 0.34, 0.15 deg)
    gaps = [gm.shading_normal_gap(*map(np.asarray, (m.vertices, m.faces)), n_samples=5000)["mean_deg"]
            for m in (trimesh.creation.icosphere(subdivisions=s) for s in (1, 2, 3))]
    assert gaps[0] > gaps[1] > gaps[2] and gaps[2] < 0.3
    box = trimesh.creation.box()
    gap = gm.shading_normal_gap(np.asarray(box.vertices), np.asarray(box.faces), n_samples=5000)
    assert gap["mean_deg"] > 5.0 and gap["triangles"] == 12  # shading normals bent round a cube's corners
    region = np.zeros(12, bool)
    region[:2] = True
    assert gm.shading_normal_gap(np.asarray(box.vertices), np.asarray(box.faces), region, n_samples=500)["triangles"] == 2
    with pytest.raises(ImavatarError, match="no triangle with an area"):
        gm.shading_normal_gap(np.asarray(box.vertices), np.asarray(box.faces), np.zeros(12, bool))
