"""The per-frame fit: the fast landmark rig against LandmarkModel, the Jacobian and the Gauss-Newton
gradient against automatic differentiation of the tracker's own objective, and Levenberg-Marquardt
against a known optimum."""
import numpy as np
import pytest
import torch

from imavatar.data.camera import default_world_mat, intrinsics_matrix, project
from imavatar.data.synth import synthetic_intrinsics
from imavatar.data.trajectory import MotionConfig, extrapolation_trajectory
from imavatar.drive.fit import CROP_SCALE, FitConfig, FrameFitter, frame_parameters, frame_vector, split
from imavatar.drive.rig import LandmarkRig
from imavatar.errors import ImavatarError
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject
from imavatar.preprocess.crop import face_box
from imavatar.preprocess.dense import dense_table
from imavatar.preprocess.tracking import LandmarkModel, TrackingConfig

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


@pytest.fixture(scope="module")
def dense_fitter(head, camera):
    table = dense_table()
    return FrameFitter(LandmarkModel(head, None, (table.index, table.weight)), camera, 70)


def _observe(fitter, camera, expr, pose):
    """Noise-free points of parameters [n, 50], [n, 15] -> uv [n, P + D, 2] pixels (the fitter's rows)."""
    n = len(expr)
    with torch.no_grad():
        points = fitter.model(torch.from_numpy(expr), torch.from_numpy(pose))[:, fitter.rows]
        return project(points, default_world_mat().double().expand(n, 3, 4),
                       torch.from_numpy(camera).double().expand(n, 3, 3)).numpy()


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
    rows = torch.tensor([69, 3, 70 + 5, 0])  # a subset in another order: those outputs, in that order
    sub = LandmarkRig(model, rows)
    with torch.no_grad():
        torch.testing.assert_close(sub(expr, pose), model(expr, pose)[:, rows], atol=1e-12, rtol=0)
    sub_pts, sub_pose, sub_expr = sub.linearise(expr[1], pose[1], columns, 1e-7)
    torch.testing.assert_close(sub_expr, d_expr[rows], atol=1e-12, rtol=0)
    torch.testing.assert_close(sub_pose, d_pose[rows], atol=1e-9, rtol=0)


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
    prev = first.x
    translation = default_world_mat()[:, 3].double().numpy()
    for i in range(1, n):
        size = float(face_box(uv[i, :68], CROP_SCALE)[2])
        step = fitter.fit(uv[i], prev)
        e, p, _ = frame_parameters(step.x)
        assert np.abs(p[3:6] - pose[i, 3:6]).max() < 0.02 and abs(p[6] - pose[i, 6]) < 0.05, i
        assert step.iterations <= fitter.cfg.iters
        # at least as good as the truth (whose cost is its priors and its step from prev)
        truth = torch.from_numpy(frame_vector(expr[i], pose[i], translation))
        with torch.no_grad():
            at_truth = fitter.reference_cost(truth, torch.from_numpy(prev), torch.from_numpy(uv[i]), size)
        assert step.cost <= float(at_truth) + 1e-3, i
        prev = step.x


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


def test_dense_pass_objective_and_gradient_agree_with_the_tracker(dense_fitter):
    """With dense points the fast cost, its Jacobian and its IRLS gradient are the tracker's own, for the first
    pass (the 68 + 2 points) and the dense pass (those and the dense points, weighted as FitConfig.dense_weight
    says)."""
    f = dense_fitter
    D = f.n_dense
    assert D == len(dense_table().point) and len(f.rows) == 70 + D
    assert float(f.w[70:].sum()) == pytest.approx(f.cfg.dense_weight) and float(f.w[:70].sum()) == pytest.approx(1)
    torch.testing.assert_close(f.w[:70], f.w_points)
    expr, pose = _truth(2, seed=4)
    x = torch.from_numpy(frame_vector(expr[1], pose[1], np.array([0.01, 0.02, -4.05])))
    prev = torch.from_numpy(frame_vector(expr[0], pose[0], np.array([0.0, 0.0, -4.0])))
    with torch.no_grad():
        obs = f.project(prev[None])[0] + 0.5  # [P + D, 2]
    reference = torch.func.jacfwd(lambda v: f.project(v[None])[0])(x)  # [P + D, 2, 65]
    size = 120.0
    for dense, w in ((True, f.w), (False, f.w_points)):
        uv, J = f.jacobian(x, dense)
        R = len(w)
        assert uv.shape == (R, 2) and J.shape == (R, 2, 65)
        torch.testing.assert_close(uv, f.project(x[None])[0, :R], atol=1e-9, rtol=0)
        assert float((J - reference[:R]).abs().max()) < 1e-5 * float(reference.abs().max())
        fast, slow = f.cost(x, prev, obs, size, uv, w), f.reference_cost(x, prev, obs, size, w)
        assert float(fast) == pytest.approx(float(slow), rel=1e-8)
        xg = x.clone().requires_grad_(True)
        (grad,) = torch.autograd.grad(f.reference_cost(xg, prev, obs, size, w), xg)
        g, _ = f.normal_equations(x, prev, obs, size, w)
        torch.testing.assert_close(g, grad, atol=1e-6 * float(grad.abs().max()), rtol=1e-5)


def test_dense_pass_holds_the_placement_and_sharpens_the_expression(head, camera, dense_fitter):
    """Noisy 68 (+2) points with exact dense points: the second pass leaves translation and neck where the
    points-only pass put them, and (priors and smoothness nearly off, so the data decide) brings the expression
    closer to the truth than the points alone."""
    n = 8
    expr, pose = _truth(n, seed=5)
    uv = _observe(dense_fitter, camera, expr, pose)
    noisy = uv[:, :70] + np.random.default_rng(0).normal(0, 1.5, (n, 70, 2))

    def run(f, dense):
        prev, out = f.fit(uv[0, :70], None, iters=40).x, []
        for i in range(1, n):
            step = f.fit(noisy[i], prev, dense=uv[i, 70:] if dense else None)
            out.append(step.x)
            prev = step.x
        return np.stack(out)

    placement = np.arange(6)  # translation and neck
    f = dense_fitter
    start = f.fit(uv[0, :70], None, iters=40).x
    both = f.fit(noisy[1], start, dense=uv[1, 70:])
    first = f.fit(noisy[1], start, iters=f.cfg.iters - f.cfg.dense_iters)  # the first pass alone
    np.testing.assert_allclose(both.x[placement], first.x[placement], atol=1e-12)
    assert both.iterations == f.cfg.iters and np.abs(both.x[6:] - first.x[6:]).max() > 1e-3
    cfg = FitConfig(iters=10, expr_prior=1e-4, tracking=TrackingConfig(smooth_expr=0, smooth_pose=0, smooth_trans=0))
    table = dense_table()
    alone = run(FrameFitter(LandmarkModel(head), camera, 70, cfg), False)
    with_dense = run(FrameFitter(LandmarkModel(head, None, (table.index, table.weight)), camera, 70, cfg), True)
    E = dense_fitter.model.expr_dirs.reshape(-1, 50).numpy()  # [3U, 50] the observed vertices' displacements
    err = [np.linalg.norm((x[:, 15:] - expr[1:]) @ E.T, axis=1).mean() for x in (alone, with_dense)]
    assert err[1] < 0.75 * err[0], err


def test_driver_takes_dense_points_on_the_builtin_topology_only(camera):
    from imavatar.drive.driver import DriveConfig, Driver
    from imavatar.drive.identity import DriverHead, driver_head
    from imavatar.drive.stream import FaceMeshHit

    head = driver_head()  # builtin:space, the dense table's topology
    driver = Driver(head, camera, DriveConfig())
    table = dense_table()
    points = np.random.default_rng(1).uniform(0, S, (478, 3)).astype(np.float32)
    np.testing.assert_array_equal(driver.dense_points(FaceMeshHit(points, True)), points[table.point, :2])
    assert driver.dense_points(FaceMeshHit(points, False)) is None
    assert Driver(head, camera, DriveConfig(fit=FitConfig(dense_weight=0))).dense is None
    # a FLAME driver (iBUG landmarks; here the built-in head under a FLAME name) keeps the keypoints alone,
    # even on a topology of the table's size
    flame = DriverHead(resolve_subject("builtin:0"), None, "flame:/models/generic_model.pkl")
    assert flame.convention == "ibug" and Driver(flame, camera, DriveConfig()).dense is None
    with pytest.raises(ImavatarError, match="--dense-weight must be a number >= 0"):
        DriveConfig(fit=FitConfig(dense_weight=-1)).check()
