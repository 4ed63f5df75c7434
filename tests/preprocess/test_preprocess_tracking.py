"""Tracking: the reduced landmark model against the full head, and recovery of known parameters."""
import numpy as np
import pytest
import torch

from imavatar.data.camera import default_world_mat, intrinsics_matrix, project
from imavatar.data.synth import synthetic_intrinsics
from imavatar.data.trajectory import MotionConfig, extrapolation_trajectory
from imavatar.errors import ImavatarError
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject
from imavatar.preprocess.tracking import LandmarkModel, fit_landmarks, initial_translation

S = 256


@pytest.fixture(scope="module")
def head():
    return MorphableHead(resolve_subject("builtin:0")).float()


@pytest.fixture(scope="module")
def model(head):
    return LandmarkModel(head)


@pytest.fixture(scope="module")
def camera(head):
    with torch.no_grad():
        rest = head(*head.zeros(1)).vertices[0].numpy()
    return intrinsics_matrix(torch.from_numpy(synthetic_intrinsics(rest, 0.75)), S)


def test_landmark_model_matches_the_full_head(head, model):
    rng = np.random.default_rng(3)
    expr = torch.from_numpy(rng.normal(0, 1, (4, 50)).astype(np.float32))
    pose = torch.from_numpy(rng.normal(0, 0.2, (4, 15)).astype(np.float32))
    with torch.no_grad():
        full = head(expr, pose)
        ours = model(expr, pose)
    assert ours.shape == (4, 70, 3)
    torch.testing.assert_close(ours[:, :68], full.landmarks, atol=1e-5, rtol=0)
    # iris points are eyeball vertices, carried by the eye joints: image-left (subject's right) eye first
    assert float(ours[0, 68, 0]) < float(ours[0, 69, 0])
    # and they are vertices of the full posed mesh
    d = (full.vertices[:, None] - ours[:, 68:, None]).norm(dim=-1).min(-1).values
    assert float(d.max()) < 1e-5


def test_initial_translation_is_exact_for_a_frontal_flat_face(camera):
    # a planar landmark set facing the camera: the weak-perspective estimate is exact
    rest = torch.tensor([[-0.2, 0.1, 0.3], [0.2, 0.1, 0.3], [0.0, -0.2, 0.3], [0.05, 0.0, 0.3]])
    t_true = torch.tensor([[0.1, -0.05, -4.2], [-0.2, 0.1, -3.5]])
    wm = torch.cat([torch.eye(3).expand(2, 3, 3), t_true[:, :, None]], 2)
    uv = project(rest.expand(2, -1, -1), wm, camera.expand(2, 3, 3))
    torch.testing.assert_close(initial_translation(rest, uv, camera), t_true, atol=1e-4, rtol=0)


def test_fit_recovers_known_expression_pose_and_translation(head, model, camera):
    """GT keypoints of a synthetic sequence (strong expressions, jaw up to 0.45 rad, neck up to
    0.3 rad, camera at distance 4) + 0.3 px noise at 256 px. Tolerances: reprojection < 0.6 px RMS,
    translation < 0.05 units (1.2% of the distance), neck < 0.02 rad, jaw < 0.06 rad, the
    expression's effect on the landmarks recovered to 35% of its size. Gaze is left to its
    prior (a 0.02 rad eye rotation moves the iris by a fraction of a pixel)."""
    N = 16
    expr, pose = extrapolation_trajectory(N, np.random.default_rng(0), MotionConfig())
    E, P = torch.from_numpy(expr), torch.from_numpy(pose)
    wm = default_world_mat().expand(N, 3, 4)
    with torch.no_grad():
        uv = project(model(E, P), wm, camera.expand(N, 3, 3)).numpy()
    obs = uv + np.random.default_rng(1).normal(0, 0.3, uv.shape)
    track = fit_landmarks(model, obs, camera.numpy(), S, progress=False)

    assert track.error_px.mean() < 0.6
    assert np.abs(track.pose[:, :3]).max() == 0  # global rotation fixed
    assert np.abs(track.translation - [0, 0, -4]).max() < 0.05
    assert np.abs(track.pose[:, 3:6] - pose[:, 3:6]).max() < 0.02
    assert np.abs(track.pose[:, 6:9] - pose[:, 6:9]).max() < 0.06
    with torch.no_grad():
        fitted = model(torch.from_numpy(track.expression), P)[:, :68]
        truth = model(E, P)[:, :68]
        neutral = model(torch.zeros_like(E), P)[:, :68]
    err = (fitted - truth).norm(dim=-1).mean()
    size = (truth - neutral).norm(dim=-1).mean()
    assert float(err) < 0.35 * float(size)
    wmats = track.world_mats()
    assert wmats.shape == (N, 3, 4) and np.allclose(wmats[:, :, :3], np.eye(3))


def test_fit_rejects_bad_observations(model, camera):
    with pytest.raises(ImavatarError, match="68 or 70"):
        fit_landmarks(model, np.zeros((3, 60, 2)), camera.numpy(), S, progress=False)
    bad = np.full((2, 68, 2), np.nan)
    with pytest.raises(ImavatarError, match="NaN"):
        fit_landmarks(model, bad, camera.numpy(), S, progress=False)
