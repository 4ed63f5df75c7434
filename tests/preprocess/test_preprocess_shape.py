"""One shared shape fitted across frames: the FLAME shape space reader, the shaped landmark model
against the full head with the shape baked in, and recovery of a known shape."""
import numpy as np
import pytest
import torch

from imavatar.data.camera import default_world_mat, intrinsics_matrix, project
from imavatar.data.synth import synthetic_intrinsics
from imavatar.data.trajectory import MotionConfig, extrapolation_trajectory
from imavatar.errors import ImavatarError
from imavatar.morphable.builtin import shape_space
from imavatar.morphable.flame import load_flame, load_flame_shape_space, with_shape
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject
from imavatar.preprocess.tracking import LandmarkModel, TrackingConfig, fit_landmarks
from preprocess_helpers import smooth_shape_basis, write_flame_npz

S = 256
N_TRUE = 10  # identity components of the test model


def observed_landmarks(head, model, beta, frames: int = 16, noise_px: float = 0.3):
    """Pixels [frames, 70, 2] of `model` with shape beta under strong expressions and poses, plus
    Gaussian noise, seen by a centred camera framing `head`; -> (observations, K [3, 3])."""
    with torch.no_grad():
        rest = head(*head.zeros(1)).vertices[0].numpy()
    K = intrinsics_matrix(torch.from_numpy(synthetic_intrinsics(rest, 0.75)), S)
    expr, pose = extrapolation_trajectory(frames, np.random.default_rng(0), MotionConfig())
    E, P, B = torch.from_numpy(expr), torch.from_numpy(pose), torch.from_numpy(np.asarray(beta))
    with torch.no_grad():
        uv = project(model(E, P, B), default_world_mat().expand(frames, 3, 4), K.expand(frames, 3, 3)).numpy()
    return uv + np.random.default_rng(1).normal(0, noise_px, uv.shape), K


def shape_effect(model, beta) -> torch.Tensor:
    """How far shape beta moves the 68 rest-pose landmarks [68, 3]."""
    zero_e, zero_p = torch.zeros(1, 50), torch.zeros(1, 15)
    with torch.no_grad():
        return (model(zero_e, zero_p, torch.as_tensor(beta)) - model(zero_e, zero_p))[0, :68]


@pytest.fixture(scope="module")
def flame_file(tmp_path_factory):
    base = resolve_subject("builtin:0")
    return write_flame_npz(tmp_path_factory.mktemp("flame") / "flame.npz", base, smooth_shape_basis(base, N_TRUE))


@pytest.fixture(scope="module")
def space(flame_file):
    return load_flame_shape_space(flame_file, n_shape=N_TRUE)


def test_shape_space_gives_the_same_head_as_load_flame(flame_file):
    spec, dirs = load_flame_shape_space(flame_file, n_shape=100)
    assert dirs.shape == (spec.num_vertices, 100, 3) and np.abs(dirs[:, N_TRUE:]).max() == 0
    beta = np.random.default_rng(0).normal(size=100)
    ours = with_shape(spec, dirs, beta)
    ref = load_flame(flame_file, shape_params=beta)
    np.testing.assert_allclose(ours.v_template, ref.v_template, atol=1e-7)
    # joints are regressed from the shaped template by the head itself
    j0 = MorphableHead(spec).float()(*MorphableHead(spec).zeros(1)).joints
    j1 = MorphableHead(ours).float()(*MorphableHead(ours).zeros(1)).joints
    assert float((j1 - j0).abs().max()) > 1e-4
    with pytest.raises(ImavatarError, match=r"\[0, 300\]"):
        load_flame_shape_space(flame_file, n_shape=301)
    with pytest.raises(ImavatarError, match="shape_dirs"):
        with_shape(spec, dirs, beta[:5])


def test_shaped_landmark_model_matches_the_baked_head(space):
    """The reduced model with beta as a parameter == the full head with beta baked into the
    template (how training with --flame and the dataset's shape_params builds it)."""
    spec, dirs = space
    rng = np.random.default_rng(1)
    beta = rng.normal(size=N_TRUE).astype(np.float32) * 2
    expr = torch.from_numpy(rng.normal(0, 1, (3, 50)).astype(np.float32))
    pose = torch.from_numpy(rng.normal(0, 0.2, (3, 15)).astype(np.float32))
    model = LandmarkModel(MorphableHead(spec).float(), dirs)
    assert model.n_shape == N_TRUE
    baked = MorphableHead(with_shape(spec, dirs, beta)).float()
    with torch.no_grad():
        ours = model(expr, pose, torch.from_numpy(beta))
        per_frame = model(expr, pose, torch.from_numpy(beta).expand(3, -1))
        full = baked(expr, pose).landmarks
    torch.testing.assert_close(ours[:, :68], full, atol=2e-6, rtol=0)
    torch.testing.assert_close(per_frame, ours)
    with pytest.raises(ImavatarError, match="shape_dirs"):
        LandmarkModel(MorphableHead(spec).float(), dirs[:10])


def test_fit_recovers_a_known_shape(space):
    """GT keypoints from the head with a known shape (10 smooth components, |beta| up to 2.5,
    3.2 px mean effect on the landmarks) + 0.3 px noise over 16 frames of strong expressions.
    Tolerances: reprojection < 0.6 px RMS (the shape-free fit of the same data stays above
    2 px); the five strongest components within 0.25 of the truth; the shape's effect on the
    rest-pose landmarks recovered to 12% (the weakest components, 0.4 px effect each, are
    pulled towards zero by the prior)."""
    spec, dirs = space
    head = MorphableHead(spec).float()
    model, plain = LandmarkModel(head, dirs), LandmarkModel(head)
    beta = (np.random.default_rng(5).normal(size=N_TRUE) * 1.5).astype(np.float32)
    obs, K = observed_landmarks(head, model, beta)

    track = fit_landmarks(model, obs, K.numpy(), S, progress=False)
    free = fit_landmarks(plain, obs, K.numpy(), S, progress=False)
    assert track.shape.shape == (N_TRUE,) and free.shape.shape == (0,)
    assert track.error_px.mean() < 0.6
    assert free.error_px.mean() > 2.0 and track.error_px.mean() < 0.3 * free.error_px.mean()
    assert np.abs(track.shape[:5] - beta[:5]).max() < 0.25
    truth, fitted = shape_effect(model, beta), shape_effect(model, track.shape)
    assert float((fitted - truth).norm(dim=-1).mean()) < 0.12 * float(truth.norm(dim=-1).mean())
    # without the shape space (or with fit_shape off) nothing about identity moves
    off = fit_landmarks(model, obs[:4], K.numpy(), S, TrackingConfig(fit_shape=False, iters=20, iters_rigid=10),
                        progress=False)
    assert off.shape.shape == (0,)


def test_fit_recovers_a_known_builtin_shape(small_identity_space):
    """The built-in identity space (the session's 8-subject one): landmarks of registered subject 4
    (inside that space) under 16 frames of strong expressions, 0.3 px noise, 256 px. Measured: 0.41 px
    RMS (shape-free 0.63 px: the expressions absorb much of a 2 mm identity change), the shape's
    effect on the rest-pose landmarks recovered to 21%, the template 0.37 mm from the truth (mean
    head 1.93 mm). Tolerances: < 0.6 px and below the shape-free fit; 30%; a third of the mean's."""
    space = small_identity_space()
    truth_head = shape_space.registered_head(4)
    beta = space.fit(truth_head.v_template).astype(np.float32)
    head = MorphableHead(space.head).float()
    model, plain = LandmarkModel(head, space.shape_dirs), LandmarkModel(head)
    obs, K = observed_landmarks(head, model, beta)
    track = fit_landmarks(model, obs, K.numpy(), S, progress=False)
    free = fit_landmarks(plain, obs, K.numpy(), S, progress=False)
    assert track.error_px.mean() < 0.6 and track.error_px.mean() < free.error_px.mean()
    truth, fitted = shape_effect(model, beta), shape_effect(model, track.shape)
    err = lambda v: float(np.linalg.norm(v - truth_head.v_template, axis=1).mean())  # noqa: E731
    assert float((fitted - truth).norm(dim=-1).mean()) < 0.3 * float(truth.norm(dim=-1).mean())
    assert err(space.shaped(track.shape).v_template) < err(space.head.v_template) / 3
