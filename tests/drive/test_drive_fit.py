"""The per-frame fit: the fast landmark rig against LandmarkModel, the Jacobian and the Gauss-Newton
gradient against automatic differentiation of the tracker's own objective, and Levenberg-Marquardt
against a known optimum."""
import numpy as np
import pytest
import torch

from imavatar.data.camera import default_world_mat, intrinsics_matrix, project
from imavatar.data.synth import synthetic_intrinsics
from imavatar.data.trajectory import MotionConfig, extrapolation_trajectory
from imavatar.drive.fit import CROP_SCALE, FrameFitter, frame_parameters, frame_vector, split
from imavatar.drive.rig import LandmarkRig
from imavatar.errors import ImavatarError
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject
from imavatar.preprocess.crop import face_box
from imavatar.preprocess.dense import dense_table
from imavatar.preprocess.tracking import LandmarkModel

S = 256


@pytest.fixture(scope="module")
def head():
    return MorphableHead(resolve_subject("builtin:0")).float()


@pytest.fixture(scope="module")
def camera(head):
    with torch.no_grad():
        rest = head(*head.zeros(1)).vertices[0].numpy()
    return intrinsics_matrix(torch.from_numpy(synthetic_intrinsics(rest, 0.75)), S).numpy()


@pytest.fixture(scope="module")
def fitter(head, camera):
    return FrameFitter(LandmarkModel(head), camera, 70)


def _truth(n, seed=0):
    expr, pose = extrapolation_trajectory(n, np.random.default_rng(seed), MotionConfig())
    return expr.astype(np.float64), pose.astype(np.float64)


def test_rig_matches_the_landmark_model_with_dense_points(head):
    table = dense_table()
    model = LandmarkModel(head, None, (table.index, table.weight)).double()
    rig = LandmarkRig(model)
    expr, pose = (torch.from_numpy(a) for a in _truth(3))
    with torch.no_grad():
        torch.testing.assert_close(rig(expr, pose), model(expr, pose), atol=1e-12, rtol=0)
    columns = torch.arange(3, 15)
    pts, d_pose, d_expr = rig.linearise(expr[1], pose[1], columns, 1e-7)
    torch.testing.assert_close(pts, model(expr[1:2], pose[1:2])[0], atol=1e-12, rtol=0)
    reference = torch.func.jacfwd(lambda e: model(e[None], pose[1:2])[0])(expr[1])  # [P, 3, 50]
    torch.testing.assert_close(d_expr, reference, atol=1e-12, rtol=0)  # exact
    reference = torch.func.jacfwd(lambda p: model(expr[1:2], p[None])[0])(pose[1])[:, :, columns]
    torch.testing.assert_close(d_pose, reference, atol=1e-6, rtol=0)  # forward differences


def test_jacobian_cost_and_gradient_agree_with_the_tracker_objective(fitter, camera):
    expr, pose = _truth(2, seed=1)
    x = torch.from_numpy(frame_vector(expr[1], pose[1], np.array([0.02, -0.01, -4.1])))
    prev = torch.from_numpy(frame_vector(expr[0], pose[0], np.array([0.0, 0.0, -4.0])))
    with torch.no_grad():
        obs = fitter.project(prev[None])[0] + 0.7  # not the optimum: the data term matters
    uv, J = fitter.jacobian(x)
    reference = torch.func.jacfwd(lambda v: fitter.project(v[None])[0])(x)  # [P, 2, 65] through the tracker
    torch.testing.assert_close(uv, fitter.project(x[None])[0], atol=1e-9, rtol=0)
    assert float((J - reference).abs().max()) < 1e-5 * float(reference.abs().max())  # pose columns: differences
    size = 120.0
    fast, reference = fitter.cost(x, prev, obs, size, uv), fitter.reference_cost(x, prev, obs, size)
    assert float(fast) == pytest.approx(float(reference), rel=1e-8)  # the tracker's frame_costs + step_costs
    xg = x.clone().requires_grad_(True)
    (grad,) = torch.autograd.grad(fitter.reference_cost(xg, prev, obs, size), xg)
    g, H = fitter.normal_equations(x, prev, obs, size)
    torch.testing.assert_close(g, grad, atol=1e-6 * float(grad.abs().max()), rtol=1e-5)  # IRLS: the exact gradient
    assert torch.allclose(H, H.T) and float(torch.linalg.eigvalsh(H).min()) > 0


def test_levenberg_marquardt_reaches_the_known_optimum(fitter, camera):
    """Noise-free landmarks of known parameters: from a neutral start the fit lands on a stationary point of
    the tracker's objective (gradient ~ 0) close to the truth; warm-started, a few steps follow a sequence."""
    n = 6
    expr, pose = _truth(n, seed=2)
    with torch.no_grad():
        points = fitter.model(torch.from_numpy(expr), torch.from_numpy(pose))
        uv = project(points, default_world_mat().double().expand(n, 3, 4),
                     torch.from_numpy(camera).double().expand(n, 3, 3)).numpy()
    first = fitter.fit(uv[0], None, iters=40)
    e, p, t = frame_parameters(first.x)
    assert np.abs(p[3:6] - pose[0, 3:6]).max() < 0.01 and abs(p[6] - pose[0, 6]) < 0.03
    assert np.abs(t - [0, 0, -4]).max() < 0.05 and first.error_px < 0.5
    x = torch.from_numpy(first.x).requires_grad_(True)
    size = float(face_box(uv[0, :68], CROP_SCALE)[2])  # the residual scale fit() uses
    (grad,) = torch.autograd.grad(fitter.reference_cost(x, None, torch.from_numpy(uv[0]), size), x)
    assert float(grad.abs().max()) < 1e-4
    prev, costs = first.x, []
    for i in range(1, n):
        step = fitter.fit(uv[i], prev)
        e, p, _ = frame_parameters(step.x)
        assert np.abs(p[3:6] - pose[i, 3:6]).max() < 0.02 and abs(p[6] - pose[i, 6]) < 0.05, i
        assert step.iterations <= fitter.cfg.iters
        prev = step.x
        costs.append(step.cost)
    assert max(costs) < 0.05


def test_parameter_vectors_round_trip_and_bad_input_is_refused(fitter):
    expr, pose = _truth(1, seed=3)
    x = frame_vector(expr[0], pose[0], np.array([0.1, 0.2, -4.0]))
    e, p, t = frame_parameters(x)
    np.testing.assert_allclose(e, expr[0])
    np.testing.assert_allclose(p, pose[0])
    assert split(torch.from_numpy(x))["jaw"].shape == (3,)
    with pytest.raises(ImavatarError, match="global rotation"):
        frame_vector(expr[0], np.r_[0.1, np.zeros(14)], np.zeros(3))
    with pytest.raises(ImavatarError, match=r"\[70, 2\]"):
        fitter.fit(np.zeros((12, 2)))
