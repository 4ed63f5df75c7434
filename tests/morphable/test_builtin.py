"""The built-in procedural head: structure, rig, expressions, landmarks, colours, subjects."""
import numpy as np
import pytest
import torch

from imavatar.errors import ImavatarError
from imavatar.morphable import JOINT_NAMES, MorphableHead, N_EXPR
from imavatar.morphable.builtin import build_builtin_head
from imavatar.morphable.builtin.anatomy import anatomy_for
from imavatar.morphable.builtin.assemble import _build
from imavatar.morphable.builtin.decimate import unique_edges
from imavatar.morphable.builtin.expressions import EXPRESSION_NAMES, energies, vertex_areas
from imavatar.mesh_utils import closest_on_triangles
from imavatar.morphable.builtin.landmarks import MIRROR
from imavatar.morphable.builtin.sdf import Step, ellipsoid, evaluate, sphere
from imavatar.morphable.builtin.skin import HeadShape

JAW, EYE_L, EYE_R = (JOINT_NAMES.index(n) for n in ("jaw", "eye_l", "eye_r"))


@pytest.fixture(scope="module")
def spec():
    return build_builtin_head(0)


@pytest.fixture(scope="module")
def head(spec):
    return MorphableHead(spec, scale=1.0).double()


def _pose(head, expr=None, **joints):
    e, p = head.zeros(1)
    for i, v in (expr or {}).items():
        e[0, i] = v
    for name, v in joints.items():
        j = JOINT_NAMES.index(name)
        p[0, 3 * j:3 * j + 3] = torch.tensor(v, dtype=p.dtype)
    with torch.no_grad():
        return head(e, p)


def _eyeball(spec, joint):
    return (spec.weights[:, joint] == 1) & (spec.weights.sum(1) == spec.weights[:, joint])


# ------------------------------------------------------------------ structure
def test_spec_is_valid_and_sized(spec):
    spec.validate()
    assert 4000 <= spec.num_vertices <= 8500
    assert spec.name == "builtin:0"
    lo, hi = spec.v_template.min(0), spec.v_template.max(0)
    skull_width = np.ptp(spec.v_template[np.abs(spec.v_template[:, 1] - 0.03) < 0.01, 0])
    assert 0.14 < skull_width < 0.18  # ~0.16 m wide head
    assert hi[1] > 0.09 and lo[1] < -0.15  # top of the skull and a neck going down
    assert spec.v_template[:, 2].argmax() in np.flatnonzero(np.abs(spec.v_template[:, 0]) < 0.005)  # nose tip


def test_skin_is_a_closed_manifold_and_eyeballs_are_separate(spec):
    eye = _eyeball(spec, EYE_L) | _eyeball(spec, EYE_R)
    skin_faces = spec.faces[~eye[spec.faces].any(1)]
    edges = np.sort(np.concatenate([skin_faces[:, [0, 1]], skin_faces[:, [1, 2]], skin_faces[:, [2, 0]]]), 1)
    _, counts = np.unique(edges, axis=0, return_counts=True)
    assert (counts == 2).all()  # every edge shared by exactly two triangles: closed, manifold
    V, E, F = len(np.unique(skin_faces)), len(unique_edges(skin_faces)), len(skin_faces)
    assert V - E + F == 2  # a sphere: the mouth and eyes are pockets, not holes
    assert not eye[spec.faces].any(1)[~eye[spec.faces].all(1)].any()  # no face mixes skin and eye


def test_deterministic_and_distinct_across_subjects(spec):
    again = _build.__wrapped__(0)  # a fresh build, bypassing the cache
    for key, arr in spec.to_arrays().items():
        assert np.array_equal(arr, again.to_arrays()[key]), key
    other = build_builtin_head(1)
    assert other.num_vertices != spec.num_vertices or not np.allclose(other.v_template, spec.v_template)
    assert np.abs(other.colors.mean(0) - spec.colors.mean(0)).max() > 0.02


def _skin_euler(spec):
    eye = _eyeball(spec, EYE_L) | _eyeball(spec, EYE_R)
    skin = spec.faces[~eye[spec.faces].any(1)]
    return len(np.unique(skin)) - len(unique_edges(skin)) + len(skin)


@pytest.mark.parametrize("k", [13, 987654])
def test_other_subjects_are_sound_heads(k):
    spec = build_builtin_head(k)
    assert spec.name == f"builtin:{k}" and 4000 <= spec.num_vertices <= 8500
    assert _skin_euler(spec) == 2  # no tunnels through ears, nose or lips
    head = MorphableHead(spec, scale=1.0).double()
    L = _pose(head).landmarks[0].numpy()
    opened = _pose(head, jaw=(0.3, 0.0, 0.0)).landmarks[0].numpy()
    assert L[30, 2] > np.delete(L[17:], 30 - 17, 0)[:, 2].max()
    assert L[27, 1] > L[30, 1] > L[33, 1] > L[51, 1] > L[62, 1] > L[66, 1] > L[57, 1]
    assert np.linalg.norm(opened[62] - opened[66]) > np.linalg.norm(L[62] - L[66]) + 0.015


def test_copies_are_independent(spec):
    a = build_builtin_head(0)
    a.v_template[:] = 0
    assert not np.allclose(build_builtin_head(0).v_template, 0)


def test_many_distinct_subjects():
    anatomies = [anatomy_for(k) for k in range(12)]
    looks = {(a.skin, a.hair, a.iris) for a in anatomies}
    assert len(looks) == 12
    shapes = {(a.nose_tip, a.jaw_angle, a.skull_radii) for a in anatomies}
    assert len(shapes) == 12
    big = anatomy_for(10 ** 9)  # any k works
    assert all(np.isfinite(np.asarray(v, dtype=float)).all() for v in big.__dict__.values())


@pytest.mark.parametrize("bad", [-1, 1.5, "0", None, True])
def test_bad_subject_index(bad):
    with pytest.raises(ImavatarError, match="builtin head"):
        build_builtin_head(bad)


# ------------------------------------------------------------------------ rig
def test_rest_pose_gives_the_template(spec):
    head = MorphableHead(spec)  # scaled x4
    out = head(*head.zeros(2))
    assert torch.allclose(out.vertices, head.v_template.expand(2, -1, -1), atol=1e-6)
    assert torch.allclose(out.vertices[0], torch.as_tensor(spec.v_template) * 4, atol=1e-6)


def test_weights_and_regressor(spec):
    assert (spec.weights >= 0).all() and np.allclose(spec.weights.sum(1), 1, atol=1e-5)
    assert np.allclose(spec.j_regressor.sum(1), 1, atol=1e-5) and (spec.j_regressor >= 0).all()
    joints = spec.j_regressor.astype(np.float64) @ spec.v_template
    glob, neck, jaw, eye_l, eye_r = joints
    assert glob[1] < neck[1] < jaw[1] < eye_l[1]  # neck base, top of the neck, jaw, eyes
    assert abs(jaw[0]) < 1e-4 and -0.03 < jaw[2] < 0.02  # between the jaw joints, in front of the ears
    for joint, pos, side in ((EYE_L, eye_l, 1), (EYE_R, eye_r, -1)):
        ball = spec.v_template[_eyeball(spec, joint)]
        r = np.linalg.norm(ball - pos, axis=1)
        assert r.std() < 1e-5 and 0.01 < r.mean() < 0.014  # joint at the eyeball centre
        assert np.sign(pos[0]) == side  # eye_l is the subject's left (+x)


def test_upper_lip_stays_on_the_head_and_lower_lip_on_the_jaw(spec):
    w = spec.weights[spec.faces[spec.lmk_faces]][:, :, JAW]  # [68, 3]
    assert (w[[50, 51, 52, 61, 62, 63]] == 0).all()  # upper lip, outer and inner
    assert (w[[56, 57, 58, 65, 66, 67]] > 0.99).all()  # lower lip
    assert (w[[8]] > 0.95).all() and (w[17:48] == 0).all()  # chin moves; brows, nose, eyes don't


def test_jaw_rotation_moves_only_the_jaw_and_opens_the_mouth(spec, head):
    rest = _pose(head)
    opened = _pose(head, jaw=(0.3, 0.0, 0.0))
    moved = np.linalg.norm((opened.vertices - rest.vertices)[0].numpy(), axis=1) > 1e-9
    # the jaw's pose correctives (cheeks, under the chin) move a few more, by millimetres
    jaw_corrective = np.abs(spec.pose_dirs[:, 9:18]).sum((1, 2)) > 0
    still = (spec.weights[:, JAW] == 0) & ~jaw_corrective
    assert still.sum() > 0.5 * spec.num_vertices and not moved[still].any()
    assert moved[spec.weights[:, JAW] > 0.5].all()
    plain = build_builtin_head(0)
    plain.pose_dirs[:] = 0
    rigid = MorphableHead(plain, scale=1.0).double()
    skinned = (_pose(rigid, jaw=(0.3, 0.0, 0.0)).vertices - _pose(rigid).vertices)[0].numpy()
    assert not (np.abs(skinned[spec.weights[:, JAW] == 0]) > 0).any()  # pure skinning: exactly still
    gap = lambda out: np.linalg.norm((out.landmarks[0, 62] - out.landmarks[0, 66]).numpy())  # noqa: E731
    assert gap(rest) < 0.006 and gap(opened) > gap(rest) + 0.015
    chin = opened.landmarks[0, 8] - rest.landmarks[0, 8]
    assert chin[1] < -0.01  # the chin goes down


def test_eyeballs_move_only_with_eye_poses(spec, head):
    rest = _pose(head).vertices[0].numpy()
    left, right = _eyeball(spec, EYE_L), _eyeball(spec, EYE_R)
    for out in (_pose(head, {i: 3.0 for i in range(N_EXPR)}), _pose(head, jaw=(0.4, 0.1, 0.0))):
        v = out.vertices[0].numpy()
        assert np.allclose(v[left | right], rest[left | right], atol=1e-9)
    out = _pose(head, eye_l=(0.25, 0.35, 0.0))
    v = out.vertices[0].numpy()
    center = out.joints[0, EYE_L].numpy()
    assert np.allclose(np.linalg.norm(v[left] - center, axis=1), np.linalg.norm(rest[left] - center, axis=1))
    assert np.abs(v[left] - rest[left]).max() > 0.003  # it really turned
    assert np.allclose(v[right], rest[right])
    skin_moved = np.linalg.norm(v - rest, axis=1) > 1e-9
    skin_moved &= ~left
    # only the upper lid follows the eye (pose corrective), nothing far from the left eye
    assert (np.linalg.norm(rest[skin_moved] - center, axis=1) < 0.035).all()


def test_pose_correctives_are_small_local_and_plausible(spec, head):
    assert np.abs(spec.pose_dirs).max() < 0.02
    plain = build_builtin_head(0)
    plain.pose_dirs[:] = 0
    rigid = MorphableHead(plain, scale=1.0).double()
    a = anatomy_for(0)
    # turning the head bulges the neck's sides outwards (feature (R_neck - I)[0, 0])
    bulge = (_pose(head, neck=(0.0, 0.6, 0.0)).vertices - _pose(rigid, neck=(0.0, 0.6, 0.0)).vertices)[0].numpy()
    size = np.linalg.norm(bulge, axis=1)
    assert 0.001 < size.max() < 0.005
    where = spec.v_template[size > 0.3 * size.max()]
    assert (where[:, 1] < a.neck_joint[1]).all() and (where[:, 1] > a.global_joint[1] - 0.02).all()
    rest = spec.v_template.astype(np.float64)
    radial = rest * np.array([1, 0, 1]) - np.array([0, 0, a.neck_center_z])
    strong = size > 0.3 * size.max()
    assert np.mean(np.einsum("ij,ij->i", bulge[strong], radial[strong]) > 0) > 0.9  # mostly outwards
    # opening the jaw hollows the cheeks a little; the correctives vanish at rest
    hollow = (_pose(head, jaw=(0.3, 0.0, 0.0)).vertices - _pose(rigid, jaw=(0.3, 0.0, 0.0)).vertices)[0].numpy()
    assert 0.0005 < np.linalg.norm(hollow, axis=1).max() < 0.003
    assert np.allclose(_pose(head).vertices, _pose(rigid).vertices)


# ---------------------------------------------------------------- expressions
def test_expressions_ordered_and_eyeballs_fixed(spec):
    assert len(EXPRESSION_NAMES) == N_EXPR == spec.expr_dirs.shape[1]
    e = energies(spec.expr_dirs.astype(np.float64), vertex_areas(spec.v_template.astype(np.float64), spec.faces))
    assert (e > 0).all() and (np.diff(e) <= 1e-6 * e[0]).all()  # float32 rounding
    eyes = _eyeball(spec, EYE_L) | _eyeball(spec, EYE_R)
    assert (spec.expr_dirs[eyes] == 0).all()


@pytest.mark.parametrize("k", range(10))
def test_leading_expressions_are_local_and_visible(spec, k):
    d = np.linalg.norm(spec.expr_dirs[:, k], axis=1)
    assert 0.002 < d.max() < 0.008, EXPRESSION_NAMES[k]  # mm-scale at coefficient 1
    active = d > 0.05 * d.max()
    assert active.mean() < 0.2, EXPRESSION_NAMES[k]  # a region, not the whole head
    assert (spec.v_template[active, 2] > -0.01).all()  # on the face, never the back of the head
    assert (d[spec.v_template[:, 1] < -0.12] == 0).all()  # nor the neck


def test_smile_raises_the_mouth_corners(head):
    rest = _pose(head).landmarks[0]
    smile = _pose(head, {EXPRESSION_NAMES.index("smile"): 1.0}).landmarks[0]
    assert (smile[[48, 54], 1] - rest[[48, 54], 1] > 0.002).all()
    wink = _pose(head, {EXPRESSION_NAMES.index("wink left"): 3.0}).landmarks[0]
    lid = lambda L, u, d: float(L[u, 1] - L[d, 1])  # noqa: E731
    assert lid(wink, 44, 46) < 0.4 * lid(rest, 44, 46)  # left eye (42-47) closes
    assert abs(lid(wink, 37, 41) - lid(rest, 37, 41)) < 1e-4  # right eye stays open


# ------------------------------------------------------------------ landmarks
def test_landmarks_on_the_skin_in_semantic_order(spec, head):
    assert (spec.lmk_bary >= -1e-6).all() and np.allclose(spec.lmk_bary.sum(1), 1, atol=1e-5)
    eyes = _eyeball(spec, EYE_L) | _eyeball(spec, EYE_R)
    assert not eyes[spec.faces[spec.lmk_faces]].any()
    L = _pose(head).landmarks[0].numpy()
    d = HeadShape(anatomy_for(0))(L)
    assert np.abs(d).max() < 1e-3  # on the skin surface (flat triangles on a curved one)
    face = np.delete(np.arange(17, 68), 30 - 17)
    assert L[30, 2] > L[face, 2].max()  # nose tip sticks out most
    assert L[8, 1] == L[:, 1].min()  # chin lowest
    assert L[0, 0] < 0 < L[16, 0] and (np.diff(L[0:9, 0]) > 0).all()  # jaw line from the right ear to the chin
    assert L[36, 0] < L[39, 0] < L[42, 0] < L[45, 0]
    assert L[17:27, 1].min() > L[36:48, 1].max()  # brows above the eyes
    assert L[27, 1] > L[30, 1] > L[33, 1] > L[51, 1] > L[62, 1] > L[66, 1] > L[57, 1]
    assert L[48, 0] < L[51, 0] < L[54, 0]


def test_landmarks_mirror_symmetric(head):
    L = _pose(head).landmarks[0].numpy()
    assert np.abs(L - L[MIRROR] * np.array([-1, 1, 1])).max() < 0.002
    assert (MIRROR[MIRROR] == np.arange(68)).all()


def test_closest_point_on_triangle_matches_brute_force():
    rng = np.random.default_rng(3)
    tri = rng.normal(size=(1, 40, 3, 3))
    p = rng.normal(size=(1, 3)) * 2
    d2, bary = closest_on_triangles(p, tri)
    assert (bary >= -1e-12).all() and np.allclose(bary.sum(-1), 1)
    # dense sampling of each triangle never gets closer than the analytic answer
    u, v = np.meshgrid(np.linspace(0, 1, 120), np.linspace(0, 1, 120))
    keep = (u + v) <= 1
    w = np.stack([1 - u[keep] - v[keep], u[keep], v[keep]], -1)
    samples = np.einsum("sk,tkd->tsd", w, tri[0])
    brute = ((samples - p[0]) ** 2).sum(-1).min(1)
    assert (d2[0] <= brute + 1e-12).all() and np.allclose(d2[0], brute, atol=2e-3)


# -------------------------------------------------------------- appearance
def test_colors(spec):
    c = spec.colors
    assert c.shape == (spec.num_vertices, 3) and (c >= 0).all() and (c <= 1).all()
    left = _eyeball(spec, EYE_L)
    assert (c[left].min(1) > 0.85).any() and (c[left].max(1) < 0.1).any()  # sclera and pupil
    lips = spec.faces[spec.lmk_faces[[51, 57]]].ravel()
    cheek = np.flatnonzero((np.abs(spec.v_template[:, 0] - 0.045) < 0.005) & (np.abs(spec.v_template[:, 1] + 0.01) < 0.005))
    redness = lambda rgb: rgb[..., 0] - rgb[..., 1]  # noqa: E731
    assert redness(c[lips]).mean() > redness(c[cheek]).mean()
    top = spec.v_template[:, 1].argmax()
    assert np.abs(c[top] - np.asarray(anatomy_for(0).hair)).max() < 0.05  # hair cap


# ----------------------------------------------------------- sdf building blocks
def test_culled_csg_matches_full_evaluation_near_the_surface():
    base = lambda p: sphere(p, (0, 0, 0), 0.05)  # noqa: E731
    steps = [Step("union", lambda p: ellipsoid(p, (0.06, 0, 0), (0.02, 0.01, 0.01)), (0.04, -0.01, -0.01),
                  (0.08, 0.01, 0.01), 0.01),
             Step("carve", lambda p: sphere(p, (0, 0.05, 0), 0.01), (-0.01, 0.04, -0.01), (0.01, 0.06, 0.01), 0.003)]
    p = np.random.default_rng(0).uniform(-0.1, 0.1, (20000, 3))
    culled, full = evaluate(base, steps, p, margin=0.01), evaluate(base, steps, p, margin=10.0)
    near = np.abs(full) < 0.01
    assert np.allclose(culled[near], full[near]) and (np.sign(culled) == np.sign(full)).all()


# ------------------------------------------------------------- meshing pipeline
def _sphere_mesh(radius=0.05, target=None):
    from imavatar.morphable.builtin.grid import Fisheye
    from imavatar.morphable.builtin.mesh import mesh_sdf

    warp = Fisheye(center=(0.01, 0.0, 0.0), radii=(0.03, 0.03, 0.03), fine=0.002, coarse=0.005)
    sdf = lambda p: sphere(p, (0.0, 0.0, 0.0), radius)  # noqa: E731
    return mesh_sdf(sdf, (-0.07, -0.07, -0.07), (0.07, 0.07, 0.07), warp, target)


def test_fisheye_is_one_to_one_and_narrow_band_matches_full_sampling():
    from imavatar.morphable.builtin.grid import Fisheye, grid_axes, sample_full, sample_narrow_band

    warp = Fisheye(center=(0.0, -0.02, 0.02), radii=(0.05, 0.05, 0.05), fine=0.002, coarse=0.008)
    q = np.random.default_rng(1).uniform(-40, 40, (500, 3))
    eps = 1e-4
    J = np.stack([(warp(q + eps * e) - warp(q - eps * e)) / (2 * eps) for e in np.eye(3)], -1)
    assert (np.linalg.det(J) > 0).all()  # orientation-preserving everywhere: no folds
    sdf = HeadShape(anatomy_for(0))
    axes = grid_axes(warp, (-0.1, -0.22, -0.12), (0.1, 0.13, 0.12))
    band, full = sample_narrow_band(sdf, warp, axes), sample_full(sdf, warp, axes)
    assert (np.sign(band) == np.sign(full)).all()
    near = np.abs(full) < 0.004
    assert np.array_equal(band[near], full[near])


def test_decimation_keeps_a_clean_closed_surface():
    from imavatar.morphable.builtin.mesh import signed_volume

    dense_v, dense_f = _sphere_mesh()
    target = lambda p: np.where(p[:, 0] > 0, 0.004, 0.009)  # noqa: E731 - finer on one half
    v, f = _sphere_mesh(target=target)
    assert len(v) < 0.6 * len(dense_v)
    assert len(v) - len(unique_edges(f)) + len(f) == 2  # still a sphere
    assert np.allclose(np.linalg.norm(v, axis=1), 0.05, atol=1e-5)  # on the surface
    assert abs(signed_volume(v, f) - 4 / 3 * np.pi * 0.05 ** 3) < 0.03 * 4 / 3 * np.pi * 0.05 ** 3
    e = unique_edges(f)
    length = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    mid_x = 0.5 * (v[e[:, 0], 0] + v[e[:, 1], 0])
    assert np.median(length[mid_x < -0.02]) > 1.5 * np.median(length[mid_x > 0.02])  # follows the target
    tri = v[f]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    assert area.min() > 1e-3 * np.median(area)  # no slivers left
