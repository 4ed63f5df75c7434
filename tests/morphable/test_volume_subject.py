"""Volume subjects: hair, beard and torso beyond the template, skinned rigidly, with true classes."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from imavatar.morphable.builtin import build_builtin_head
from imavatar.morphable.volume import (CLOTH, EYES, HAIR, MOUTH, SKIN, HeadFrame, VolumeParams, VolumeSubject,
                                       hair_solid, head_labels, keep_visible, mesh_solid, torso_solid)

pytestmark = pytest.mark.slow  # a subject meshes its parts in ~10 s


@pytest.fixture(scope="module")
def subject():
    return VolumeSubject(build_builtin_head(7)).float()  # a bob and a beard


def _rot_y(a):
    return torch.tensor([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]], dtype=torch.float32)


def test_parts_have_their_classes_and_reach_beyond_the_head(subject):
    labels = subject.labels.numpy()
    assert {SKIN, EYES, MOUTH, HAIR, CLOTH} <= set(np.unique(labels))
    e, p = subject.base.zeros(1)
    with torch.no_grad():
        v = subject(e, p).vertices[0].numpy()
        head = subject.base(e, p).vertices[0].numpy()
    used = np.unique(subject.faces.numpy())
    hair, torso = used[labels[used] == HAIR], used[labels[used] == CLOTH]
    # the hair stands ~5 cm (x4 scaled units) above the head's top and covers the ears at the sides
    assert v[hair, 1].max() - head[:, 1].max() > 0.045 * 4 and v[hair, 0].max() - head[:, 0].max() > 0.02 * 4
    assert v[torso, 0].max() > 0.2 * 4  # shoulders: about twice the head's half-width
    assert v[torso, 1].max() < head[:, 1].min() + 0.1 * 4  # the torso starts at the neck's end


def test_hair_moves_with_the_head_and_the_torso_with_the_global_joint(subject):
    e, p = subject.base.zeros(2)
    p[1, 3:6] = torch.tensor([0.0, 0.4, 0.0])  # neck yaw
    p[1, 0:3] = torch.tensor([0.0, 0.0, 0.0])
    with torch.no_grad():
        out = subject(e, p)
    n_head, n_hair = subject.n_head, subject.hair_rest.shape[0]
    rest_hair, posed_hair = out.vertices[0, n_head:n_head + n_hair], out.vertices[1, n_head:n_head + n_hair]
    # rigid: pairwise distances are kept, and the rotation is the neck's
    i = torch.randperm(n_hair, generator=torch.Generator().manual_seed(0))[:200]
    exact = dict(compute_mode="donot_use_mm_for_euclid_dist")
    torch.testing.assert_close(torch.cdist(rest_hair[i], rest_hair[i], **exact),
                               torch.cdist(posed_hair[i], posed_hair[i], **exact), atol=1e-5, rtol=0)
    A = out.transforms[1, 1]
    torch.testing.assert_close(posed_hair, rest_hair @ A[:3, :3].T + A[:3, 3], atol=1e-5, rtol=0)
    torso = slice(n_head + n_hair, None)
    torch.testing.assert_close(out.vertices[0, torso], out.vertices[1, torso])  # no global pose: the torso stays
    p[1, 0:3] = torch.tensor([0.0, 0.3, 0.0])  # the global joint turns everything, about the root joint
    with torch.no_grad():
        turned = subject(e, p)
    A0 = turned.transforms[1, 0]
    torch.testing.assert_close(A0[:3, :3], _rot_y(0.3), atol=1e-5, rtol=0)
    torch.testing.assert_close(turned.vertices[1, torso], out.vertices[0, torso] @ A0[:3, :3].T + A0[:3, 3],
                               atol=1e-5, rtol=0)


def test_the_beard_follows_the_jaw(subject):
    e, p = subject.base.zeros(2)
    p[1, 6] = 0.3  # jaw open
    with torch.no_grad():
        v = subject(e, p).vertices
    labels = subject.labels.numpy()[:subject.n_head]
    beard = torch.tensor(np.flatnonzero(subject.beard.numpy() > 0.001))
    assert len(beard) > 100
    assert np.isin(labels[beard], [SKIN, MOUTH]).all()  # skin (a few lip corners are mouth), as preprocess labels beards
    assert float((v[1, beard, 1] - v[0, beard, 1]).mean()) < -0.02  # the chin's hair drops with the jaw


def test_visible_faces_keep_the_seams_closed():
    hidden = np.array([True, True, True, False])
    faces = np.array([[0, 1, 2], [1, 2, 3]])
    np.testing.assert_array_equal(keep_visible(faces, hidden), [[1, 2, 3]])


def test_mesh_solid_of_a_sphere_is_the_sphere():
    v, f = mesh_solid(lambda p: np.linalg.norm(p, axis=1) - 0.1, np.full(3, -0.153), np.full(3, 0.15), cell=0.01)
    r = np.linalg.norm(v, axis=1)
    assert abs(r.mean() - 0.1) < 0.002
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    assert ((normal * tri.mean(1)).sum(1) > 0).mean() > 0.99  # wound outwards


def test_every_style_covers_the_crown_and_leaves_the_face_open():
    spec = build_builtin_head(0)
    rest = spec.v_template.astype(np.float64)
    lmk = np.einsum("lkd,lk->ld", rest[spec.faces[spec.lmk_faces]], spec.lmk_bary)
    frame = HeadFrame.of(rest, lmk, spec.weights)
    top = rest[np.argmax(rest[:, 1])] + np.array([0.0, 0.01, 0.0])  # just above the crown
    for style in ("bob", "bun", "long"):
        v = VolumeParams(style, 0.065, 0.0, np.zeros(3), np.zeros(3), np.ones(3))
        assert hair_solid(top[None], frame, v)[0] < 0, style
        assert (hair_solid(lmk[[30, 33, 8, 36, 45]] + [0, 0, 0.005], frame, v) > 0).all(), style  # nose, chin, eyes
    assert torso_solid(np.array([[0.0, frame.bottom_y, frame.neck_center[2]]]), frame)[0] < 0  # the neck's end
    labels = head_labels(spec)
    assert (labels == EYES).sum() > 0 and (labels == MOUTH).sum() > 0 and (labels == HAIR).sum() == 0


def test_the_solids_sdf_is_zero_on_the_hair_and_torso_meshes_and_negative_inside(subject):
    with torch.no_grad():
        v = subject.canonical_mesh()
    used = np.unique(subject.faces.numpy())
    parts = used[used >= subject.n_head]  # the hair's and torso's vertices the union's surface keeps
    d = subject.solids_sdf(v[parts]).numpy()
    on = np.abs(d) < 0.001 * subject.scale  # a mesh vertex can lie just inside the other part's solid
    assert on.mean() > 0.95
    assert np.abs(d).max() < 0.01 * subject.scale  # and no deeper than the seams the meshes straddle
    top = v[:subject.n_head][v[:subject.n_head, 1].argmax()]  # the scalp's top is under the hair
    assert float(subject.solids_sdf(top[None])[0]) < -0.02 * subject.scale
    nose = v[:subject.n_head][v[:subject.n_head, 2].argmax()]  # the face is open
    assert float(subject.solids_sdf(nose[None])[0]) > 0.0
