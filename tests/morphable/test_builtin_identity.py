"""The built-in identity space: registration to one topology, the PCA shape space, its disk cache,
and subjects resolved with shape_params (the session's space is the small one of tests/conftest.py)."""
import warnings

import numpy as np
import pytest
import torch

from imavatar.errors import ImavatarError
from imavatar.morphable import JOINT_NAMES, MorphableHead
from imavatar.morphable.builtin import build_builtin_head, cache, shape_space
from imavatar.morphable.builtin.anatomy import anatomy_for
from imavatar.morphable.builtin.regions import lower_side
from imavatar.morphable.builtin.registration import registered_surface, skin_mesh, surface_quality
from imavatar.morphable.builtin.surface import subject_surface
from imavatar.morphable.subject import SPACE_SUBJECT, resolve_subject

SDF_TOL = 1e-6  # metres: registered skin vertices lie on their subject's zero level set


@pytest.mark.parametrize("k", [2, 5, 1000])
def test_registered_subjects_share_subject_0s_faces_and_lie_on_their_own_sdf(k):
    ref = subject_surface(0)
    s = registered_surface(k)
    a = anatomy_for(k)
    assert np.array_equal(s.faces, ref.faces) and np.array_equal(s.part, ref.part)
    q = surface_quality(s, a)
    assert q["sdf_max"] < SDF_TOL
    assert q["min_angle"] > 2.0  # subject 0's own mesh: 5.2 degrees
    assert q["flipped"] <= 12  # only the pits in the mouth slit's corners (subject 0's mesh has 2)
    n = skin_mesh(ref)[0]
    # correspondence: no vertex changes lips (which lip follows the jaw is what the rig relies on)
    changed = np.abs(lower_side(s.verts[:n], a) - lower_side(ref.verts[:n], anatomy_for(0))) > 0.5
    assert changed.sum() <= 2
    # the eyeballs are the subject's own spheres
    own = build_builtin_head(k) if k == 2 else None
    if own is not None:
        eyes = s.part != 0
        own_eyes = own.weights[:, JOINT_NAMES.index("eye_l")] + own.weights[:, JOINT_NAMES.index("eye_r")] > 0.99
        np.testing.assert_allclose(s.verts[eyes], own.v_template[own_eyes], atol=1e-6)


def test_subject_0_is_the_registered_topology():
    """builtin:0 is unchanged: it is the reference every subject is registered to."""
    spec = build_builtin_head(0)
    np.testing.assert_array_equal(registered_surface(0).verts.astype(np.float32), spec.v_template)


def test_zero_shape_is_the_mean_head_and_the_space_spans_its_subjects(small_identity_space):
    space = small_identity_space()
    X = np.stack([registered_surface(k).verts for k in shape_space.BUILD_SUBJECTS])
    np.testing.assert_allclose(space.shaped(np.zeros(100)).v_template, X.mean(0), atol=1e-6)
    np.testing.assert_array_equal(space.shaped(None).v_template, space.head.v_template)
    assert space.n_shape == 7 and np.all(np.diff(space.explained) <= 0)
    beta = space.fit(X[3])  # 8 subjects, 7 components: each subject is in the space exactly
    np.testing.assert_allclose(space.shaped(beta).v_template, X[3], atol=2e-6)
    assert np.abs(beta).max() < 4  # coefficients are about N(0, 1) over the build subjects
    # joints are regressed from the shaped template (as FLAME's): they follow the person
    shaped = space.shaped(beta)
    joints = shaped.j_regressor.astype(np.float64) @ shaped.v_template  # what MorphableHead regresses
    a = anatomy_for(int(shape_space.BUILD_SUBJECTS[3]))
    assert np.linalg.norm(joints[JOINT_NAMES.index("neck")] - np.asarray(a.neck_joint)) < 0.003
    assert np.linalg.norm(joints[JOINT_NAMES.index("jaw")][1:] - np.asarray(a.condyle)[1:]) < 0.003


def test_builtin_space_subject_takes_shape_params(small_identity_space):
    space = small_identity_space()
    beta = np.zeros(100, np.float32)
    beta[:3] = (1.5, -0.7, 0.4)
    spec = resolve_subject(SPACE_SUBJECT, shape_params=beta)
    assert spec.name == SPACE_SUBJECT and np.array_equal(spec.faces, build_builtin_head(0).faces)
    np.testing.assert_allclose(spec.v_template, space.head.v_template
                               + np.einsum("vsd,s->vd", space.shape_dirs, beta[:7]), atol=1e-6)
    np.testing.assert_array_equal(resolve_subject(SPACE_SUBJECT).v_template, space.head.v_template)
    beta[50] = 1.0
    with pytest.raises(ImavatarError, match="nonzero values beyond the space's 7 components"):
        resolve_subject(SPACE_SUBJECT, shape_params=beta)
    # builtin:K is a fixed person: FLAME shape_params of the authors' data do not touch it
    np.testing.assert_array_equal(resolve_subject("builtin:0", shape_params=beta).v_template,
                                  build_builtin_head(0).v_template)
    with pytest.raises(ImavatarError, match="builtin:space"):
        resolve_subject("builtin:spaces")


def _counting_builds(monkeypatch):
    calls = []
    real = shape_space.build_shape_space

    def build(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(shape_space, "build_shape_space", build)
    return calls


def test_the_cache_is_keyed_by_the_generators_code_version(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path))
    calls = _counting_builds(monkeypatch)
    subjects = range(1, 4)
    a = shape_space.builtin_shape_space(subjects, 2)
    shape_space._cached_space.cache_clear()  # a new process: read from disk, nothing built
    b = shape_space.builtin_shape_space(subjects, 2)
    assert len(calls) == 1 and np.array_equal(a.shape_dirs, b.shape_dirs)
    files = sorted(tmp_path.glob("*.npz"))
    assert len(files) == 1 and shape_space.generator_version() in files[0].name
    with np.load(files[0], allow_pickle=False) as z:  # plain arrays, no pickle
        assert z["shape_dirs"].dtype == np.float32
    monkeypatch.setattr(shape_space, "generator_version", lambda: "2-changed")
    shape_space.builtin_shape_space(subjects, 2)
    assert len(calls) == 2 and len(list(tmp_path.glob("*2-changed.npz"))) == 1


@pytest.mark.slow
def test_a_corrupt_or_foreign_cache_file_is_rebuilt_with_a_warning(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path))
    monkeypatch.setattr(shape_space, "generator_version", lambda: "test-v")
    calls = _counting_builds(monkeypatch)
    subjects = range(1, 4)
    good = shape_space.builtin_shape_space(subjects, 2)
    path = next(tmp_path.glob("*.npz"))
    for bad in (path.read_bytes()[:300], b"not a zip file"):
        path.write_bytes(bad)
        shape_space._cached_space.cache_clear()
        with pytest.warns(UserWarning, match="unreadable.*rebuilding"):
            again = shape_space.builtin_shape_space(subjects, 2)
        np.testing.assert_array_equal(again.shape_dirs, good.shape_dirs)
    # a file whose stored version differs from its name's is not trusted either
    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays[cache.VERSION_KEY] = np.array("old")
    np.savez(path, **arrays)
    shape_space._cached_space.cache_clear()
    with pytest.warns(UserWarning, match="code version 'old'"):
        shape_space.builtin_shape_space(subjects, 2)
    assert len(calls) == 4
    shape_space._cached_space.cache_clear()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the rebuilt file is good again
        shape_space.builtin_shape_space(subjects, 2)
    assert len(calls) == 4


def test_cache_folder_follows_the_environment(tmp_path, monkeypatch):
    monkeypatch.delenv(cache.ENV_VAR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache.cache_dir() == tmp_path / "xdg" / "imavatar"
    monkeypatch.setenv(cache.ENV_VAR, str(tmp_path / "mine"))
    assert cache.cache_dir() == tmp_path / "mine"


def test_registered_head_poses_like_subject_0(small_identity_space):
    """A registered subject carries subject 0's rig: opening the jaw moves its chin, not its brow."""
    spec = shape_space.registered_head(5)
    head = MorphableHead(spec).float()
    pose = torch.zeros(1, 15)
    pose[0, 6] = 0.3
    rest, open_ = head(*head.zeros(1)).vertices[0], head(torch.zeros(1, 50), pose).vertices[0]
    moved = (open_ - rest).norm(dim=-1).numpy()
    a = anatomy_for(5)
    nearest = lambda p: int(np.argmin(np.linalg.norm(spec.v_template - np.asarray(p), axis=1)))  # noqa: E731
    chin = nearest((0.0, a.chin_center[1] - a.chin_radii[1], a.chin_center[2] + 0.5 * a.chin_radii[2]))
    brow = nearest(np.asarray(a.glabella) + (0.0, 0.0, 0.01))
    assert moved[chin] > 0.01 and moved[brow] < 1e-4
