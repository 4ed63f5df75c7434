"""Retargeting and the Driver on keypoints of known parameters (no face detector): the identity's batch fit
on the first frames, then one fit per frame, frames without a face, relative and absolute transfer."""
import numpy as np
import pytest
import torch

from imavatar.data.camera import default_world_mat, intrinsics_matrix, project
from imavatar.data.synth import synthetic_intrinsics
from imavatar.data.trajectory import MotionConfig, extrapolation_trajectory
from imavatar.drive.driver import DriveConfig, Driver
from imavatar.drive.fit import FitConfig
from imavatar.drive.identity import DriverHead
from imavatar.drive.retarget import Neutral, RetargetConfig, mean_neutral, retarget
from imavatar.errors import ImavatarError
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject
from imavatar.preprocess.tracking import LandmarkModel, TrackingConfig

S = 256


def test_relative_and_absolute_transfer():
    rng = np.random.default_rng(0)
    expr, pose = rng.normal(size=50), rng.normal(0, 0.1, 15)
    driver = Neutral(rng.normal(size=50), rng.normal(0, 0.1, 15))
    avatar = Neutral(rng.normal(size=50), rng.normal(0, 0.1, 15))
    e, p = retarget(expr, pose, RetargetConfig(expression_scale=1.5), driver, avatar)
    np.testing.assert_allclose(e, avatar.expression + 1.5 * (expr - driver.expression), rtol=1e-6)
    np.testing.assert_allclose(p[6:9], avatar.pose[6:9] + pose[6:9] - driver.pose[6:9], rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(p[3:6], pose[3:6], rtol=1e-6)  # head rotation -> the neck
    np.testing.assert_allclose(p[9:], pose[9:], rtol=1e-6)
    assert np.all(p[:3] == 0)  # the global rotation (and so the camera) never moves
    e, p = retarget(expr, pose, RetargetConfig(mode="absolute", expression_scale=0.5), driver, avatar)
    np.testing.assert_allclose(e, 0.5 * expr, rtol=1e-6)
    np.testing.assert_allclose(p[3:], pose[3:], rtol=1e-6)
    n = mean_neutral(np.stack([expr, 3 * expr]), np.stack([pose, pose]))
    np.testing.assert_allclose(n.expression, 2 * expr)
    with pytest.raises(ImavatarError, match="mode"):
        RetargetConfig(mode="mirror").check()


@pytest.fixture(scope="module")
def sequence():
    """builtin:0's 68 + 2 keypoints along a trajectory at 256 px, their parameters, the camera."""
    head = MorphableHead(resolve_subject("builtin:0")).float()
    with torch.no_grad():
        rest = head(*head.zeros(1)).vertices[0].numpy()
        K = intrinsics_matrix(torch.from_numpy(synthetic_intrinsics(rest, 0.75)), S)
        n = 12
        expr, pose = extrapolation_trajectory(n, np.random.default_rng(4), MotionConfig())
        uv = project(LandmarkModel(head)(torch.from_numpy(expr), torch.from_numpy(pose)),
                     default_world_mat().expand(n, 3, 4), K.expand(n, 3, 3)).numpy()
    return DriverHead(head.spec, None, "builtin:0"), K.numpy(), uv, expr, pose


def _config(mode):
    quick = TrackingConfig(iters_rigid=40, iters=120)  # a few frames: the batch fit converges quickly
    return DriveConfig(identity_frames=4, smooth=False, fit=FitConfig(tracking=quick),
                       retarget=RetargetConfig(mode=mode, neutral_seconds=0.1))


def test_driver_calibrates_then_fits_each_frame_and_holds_the_pose_without_a_face(sequence):
    head, K, uv, expr, pose = sequence
    driver = Driver(head, K, _config("absolute"))
    out = []
    for i in range(len(uv)):
        kp = None if i in (2, 7) else uv[i]
        steps = driver.step_keypoints(kp, i / 25)
        if i < 4:
            assert steps == []  # held for the identity: 4 faces needed, frame 2 has none
        out += steps
    assert [s.index for s in out] == list(range(len(uv)))
    assert all(s.calibration for s in out[:5]) and not any(s.calibration for s in out[5:])
    assert driver.identity is not None and len(driver.identity.shape) == 0  # a fixed person: no shape
    for s in out:
        d_expr, d_pose, _ = s.driver_parameters()
        if s.found:
            assert abs(d_pose[6] - pose[s.index, 6]) < 0.06 and np.abs(d_pose[3:6] - pose[s.index, 3:6]).max() < 0.03
        np.testing.assert_allclose(s.expression, d_expr, atol=1e-5)  # absolute, unsmoothed: copied
        np.testing.assert_allclose(s.pose[3:], d_pose[3:], atol=1e-6)
    np.testing.assert_array_equal(out[7].params, out[6].params)  # no face: the last pose is kept
    assert not out[7].found and out[7].error_px is None and out[8].found


def test_relative_mode_rests_the_avatar_on_its_neutral(sequence):
    head, K, uv, expr, pose = sequence
    avatar = Neutral(np.full(50, 0.3, np.float32), np.zeros(15, np.float32))
    driver = Driver(head, K, _config("relative"), avatar_neutral=avatar)
    out = []
    for i in range(6):
        out += driver.step_keypoints(uv[i], i / 25)
    neutral = driver.driver_neutral()  # the mean of the frames within neutral_seconds (0.1 s: 3 frames)
    first = [s.driver_parameters() for s in out[:3]]
    np.testing.assert_allclose(neutral.expression, np.mean([f[0] for f in first], 0), atol=1e-6)
    d_expr, d_pose, _ = out[5].driver_parameters()
    np.testing.assert_allclose(out[5].expression, 0.3 + d_expr - neutral.expression, atol=1e-5)
    np.testing.assert_allclose(out[5].pose[6:9], d_pose[6:9] - neutral.pose[6:9], atol=1e-6)


def test_the_neutral_can_be_taken_again_while_driving(sequence):
    head, K, uv, expr, pose = sequence
    driver = Driver(head, K, _config("relative"))
    for i in range(6):
        driver.step_keypoints(uv[i], i / 25)
    first = driver.driver_neutral()
    driver.restart_neutral()  # the window's "neutral now": the next 0.1 s (frames 6, 7, 8) from here
    later = [s for i in range(6, 10) for s in driver.step_keypoints(uv[i], i / 25)]
    neutral = driver.driver_neutral()
    window = [s.driver_parameters() for s in later[:3]]
    np.testing.assert_allclose(neutral.expression, np.mean([f[0] for f in window], 0), atol=1e-6)
    assert np.abs(neutral.expression - first.expression).max() > 1e-3  # a different face: a different neutral
    d_expr, _, _ = later[3].driver_parameters()
    np.testing.assert_allclose(later[3].expression, d_expr - neutral.expression, atol=1e-5)
