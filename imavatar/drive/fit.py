"""The per-frame fit: a few Levenberg-Marquardt steps on the tracker's own objective for one frame.

The objective is preprocess/tracking.py's, restricted to the newest frame t with everything before
it held fixed: that frame's robust reprojection cost and priors (`frame_costs`) plus the smoothness
cost of the step from frame t-1 (`step_costs`), with the identity (shape, camera) fixed. It is
minimised over x = (translation, neck, jaw, eyes, expression) [65], warm-started from frame t-1.

Gauss-Newton for the Cauchy cost rho(s) = log(1 + s / sigma^2) of a squared residual s = |e|^2
(iteratively reweighted least squares): with e(x + d) ~ e + J d,
    gradient  g = sum_i w_i rho'(s_i) 2 J_i^T e_i + 2 Q_p x + 2 Q_s (x - x_{t-1})
    Hessian   H ~ sum_i w_i rho'(s_i) 2 J_i^T J_i + 2 (Q_p + Q_s),        rho'(s) = 1 / (sigma^2 + s)
with Q_p, Q_s the diagonal prior and smoothness weights (exact gradient; the Hessian drops rho''). Levenberg-Marquardt solves
(H + lambda diag H) d = -g and keeps a step only when it lowers the exact objective.

With the face mesh's other points (dense.py: each of its 468 points as a fixed surface point of the
built-in topology) a second pass follows: the same objective plus those points' reprojection cost
(FitConfig.dense_weight), minimised over jaw, eyes and expression only, with the translation and the
neck as the first pass left them. The 68 points alone hold the head's placement best (the dense table's
constant offsets move the neck), and the lips' and brows' many points tell the expression apart
(benchmarks/README.md, "Driving").
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import numpy as np
import torch
from torch import Tensor

from ..errors import ImavatarError
from ..preprocess.crop import face_box
from ..preprocess.tracking import (PARTS, LandmarkModel, TrackingConfig, assemble_pose, data_costs, frame_costs,
                                   initial_translation, point_weights, prior_weights, project_points, smooth_weights,
                                   step_costs)
from .rig import LandmarkRig

N_PARAMS = sum(PARTS.values())  # 65: translation 3, neck 3, jaw 3, eyes 6, expression 50
POSE_STEP = 1e-6  # radians: forward-difference step of the pose columns (float64)
CROP_SCALE = 2.0  # residuals are fractions of the crop preprocess would take: this x the landmarks' extent


@dataclass
class FitConfig:
    iters: int = 2
    """Levenberg-Marquardt iterations per frame (each starts from the previous frame); with dense points the
    second pass takes dense_iters of them and the first pass the rest (at least 1)"""
    first_iters: int = 30  # on a frame without a previous one
    damping: float = 1e-3  # initial lambda, relative to diag H
    max_tries: int = 6  # rejected steps (lambda x 10 each) before an iteration gives up
    tracking: TrackingConfig = field(default_factory=TrackingConfig)  # the objective's weights
    expr_prior: float = 2e-2
    """weight of each expression coefficient's prior in the per-frame fit: 10x the batch tracker's, since one
    frame's points carry the detector's noise with nothing to average it over"""
    dense_weight: float = 6.0
    """total loss weight of the face mesh's other points in a second pass that refines jaw, eyes and
    expression (the 68 (+2) keypoints weigh 1; built-in driver heads only); 0: the keypoints alone"""
    dense_iters: int = 1  # iterations of the second pass (from the first pass's result)

    def check(self) -> "FitConfig":
        if not (np.isfinite(self.dense_weight) and self.dense_weight >= 0):
            raise ImavatarError(f"--dense-weight must be a number >= 0, got {self.dense_weight}")
        if self.iters < 1:
            raise ImavatarError(f"--fit-iters must be >= 1, got {self.iters}")
        if self.dense_iters < 1:
            raise ImavatarError(f"FitConfig.dense_iters must be >= 1, got {self.dense_iters}")
        return self


def split(x: Tensor) -> dict[str, Tensor]:
    """Parameter vectors [..., 65] -> parts by name (PARTS order) [..., size]."""
    out, i = {}, 0
    for name, n in PARTS.items():
        out[name] = x[..., i:i + n]
        i += n
    return out


def join(p: dict[str, Tensor]) -> Tensor:
    """Parts by name [..., size] -> vectors [..., 65]."""
    return torch.cat([p[name] for name in PARTS], -1)


def _columns(names) -> Tensor:
    """Indices into the parameter vector of the named parts."""
    starts = dict(zip(PARTS, np.cumsum([0] + list(PARTS.values()))))
    return torch.cat([torch.arange(starts[n], starts[n] + PARTS[n]) for n in names])


POSE_COLUMNS = _columns(("neck", "jaw", "eyes"))  # 12 values: pose[3:15]
EXPR_COLUMNS = _columns(("expr",))
FACE_COLUMNS = _columns(("jaw", "eyes", "expr"))  # what the dense pass moves
ALL_COLUMNS = torch.arange(N_PARAMS)


def _pose(x: Tensor) -> Tensor:
    """A parameter vector [65] -> its pose [15]: the global rotation stays zero, so the pose's values 3..14 are
    the vector's POSE_COLUMNS."""
    return torch.cat([x.new_zeros(3), x[POSE_COLUMNS]])


def robust_weight(r2: Tensor, sigma: float) -> Tensor:
    """d/ds log(1 + s / sigma^2) at s = r2: the IRLS weight of the Cauchy cost (tracking.robust)."""
    return 1.0 / (sigma ** 2 + r2)


@dataclass
class FrameFit:
    x: np.ndarray  # [65] fitted parameters (PARTS order)
    cost: float  # the objective at x
    error_px: float  # RMS reprojection error of the 68 (+2) points, pixels
    iterations: int  # of both passes


class FrameFitter:
    """Fits one frame at a time against a LandmarkModel whose identity is baked in."""

    def __init__(self, model: LandmarkModel, K: np.ndarray, count: int, cfg: FitConfig | None = None):
        """model: the driver's head (shape in its template; its dense points, if any, are used by the second
        pass); K [3, 3] pixel intrinsics (K00 < 0); count: observed points per frame (68 or 70; irises used
        when the model has them)."""
        self.cfg = cfg or FitConfig()
        self.model = copy.deepcopy(model).double().eval()  # the reference (the tracker's own evaluation)
        self.K = torch.as_tensor(np.asarray(K), dtype=torch.float64)
        self.focal, self.centre = self.K.diagonal()[:2].clone(), self.K[:2, 2].clone()  # [2], [2]
        self.n_pts = min(int(count), model.count)
        self.n_dense = model.n_dense if self.cfg.dense_weight > 0 else 0
        # the model's output rows fitted: the first n_pts points, then the dense points (the model puts them
        # after all of its 68 (+2))
        self.rows = torch.cat([torch.arange(self.n_pts), model.count + torch.arange(self.n_dense)])  # [P + D]
        # the fast twins of the model, for the linearisations: the first pass's P points, the dense pass's P + D
        self.rigs = {False: LandmarkRig(self.model, self.rows[:self.n_pts])}
        if self.n_dense:
            self.rigs[True] = LandmarkRig(self.model, self.rows)
        self.objective = replace(self.cfg.tracking, expr_prior=self.cfg.expr_prior)  # the per-frame priors
        tc = self.objective
        w = point_weights(tc, self.n_pts).double()  # [P], sums to 1
        dense = torch.full((self.n_dense,), self.cfg.dense_weight / max(self.n_dense, 1), dtype=torch.float64)
        self.w_points = w  # [P]: the first pass
        self.w = torch.cat([w, dense])  # [P + D]: the dense pass
        self.q_prior = join(prior_weights(tc)).double()  # [65]
        smooth = smooth_weights(tc)
        self.q_smooth = join({k: torch.full((n,), smooth[k]) for k, n in PARTS.items()}).double()  # [65]
        self._linear: dict[bool, tuple[Tensor, Tensor, Tensor]] = {}  # per rig: (x, uv, J) of its last linearisation
        with torch.no_grad():
            zero = torch.zeros(1, N_PARAMS, dtype=torch.float64)
            self.rest = self.model(zero[:, EXPR_COLUMNS], zero[:, :15])[0, :68]  # [68, 3] the neutral landmarks

    # ------------------------------------------------------------ the objective
    def project(self, x: Tensor) -> Tensor:
        """x [B, 65] -> uv [B, P + D, 2] pixels (the tracker's projection; the reference for `jacobian`)."""
        return torch.cat(project_points(self.model, split(x), self.K, self.n_pts, self.n_dense)[:2], 1)

    def reference_cost(self, x: Tensor, prev: Tensor | None, obs: Tensor, size: float,
                       w: Tensor | None = None) -> Tensor:
        """The tracker's objective of frame x [65] after prev [65] (None: no smoothness), observed points obs
        [R, 2] weighted w [R] (R = P: the first pass, w_points; R = P + D: the dense pass, w; None: the first
        pass's), through its own pieces (tracking.frame_costs, step_costs, project_points) -> scalar; `cost`
        is its fast twin."""
        tc = self.objective
        w = self.w_points if w is None else w
        uv = self.project(x[None])[:, :len(w)]
        out = frame_costs(tc, split(x[None]), data_costs(uv, obs[None, :len(w)], w, size, tc.sigma))[0]
        if prev is not None:
            out = out + step_costs(tc, split(torch.stack([prev, x])))[0]
        return out

    def cost(self, x: Tensor, prev: Tensor | None, obs: Tensor, size: float, uv: Tensor,
             w: Tensor | None = None) -> Tensor:
        """`reference_cost` given x's projection uv [R, 2] (R = len(w)): the priors and the smoothness are the
        diagonal quadratic forms of the tracker's weights (q_prior, q_smooth)."""
        w = self.w_points if w is None else w
        out = data_costs(uv[None], obs[None, :len(w)], w, size, self.objective.sigma)[0] + (self.q_prior * x * x).sum()
        if prev is not None:
            out = out + (self.q_smooth * (x - prev).pow(2)).sum()
        return out

    def jacobian(self, x: Tensor, dense: bool = False) -> tuple[Tensor, Tensor]:
        """uv [R, 2] at x [65] and its Jacobian d uv / d x [R, 2, 65]; R = P, or P + D with `dense`.

        The expression block is exact and the 12 pose columns are forward differences (LandmarkRig.linearise),
        the translation and the projection are differentiated analytically.
        """
        last = self._linear.get(dense)
        if last is not None and torch.equal(last[0], x):
            return last[1], last[2]
        pts, d_pose, d_expr = self.rigs[dense].linearise(x[EXPR_COLUMNS], _pose(x), POSE_COLUMNS, POSE_STEP)
        n = pts.shape[0]
        dL = torch.cat([torch.eye(3, dtype=x.dtype).expand(n, 3, 3), d_pose, d_expr], 2)  # [P + D, 3, 65]
        cam = pts + x[:3]  # camera coordinates = L + t
        z = cam[:, 2:]
        uv = self.focal * cam[:, :2] / z + self.centre  # u = K00 X / Z + K02, v = K11 Y / Z + K12
        # d(u, v) = (K00 dX, K11 dY) / Z - (u - K02, v - K12) dZ / Z
        J = (self.focal[:, None] * dL[:, :2] - (uv - self.centre)[:, :, None] * dL[:, 2:]) / z[:, :, None]
        self._linear[dense] = (x.clone(), uv, J)  # the next frame starts where this one ended
        return uv, J

    def points(self, x: Tensor, dense: bool = False) -> Tensor:
        """uv [R, 2] at x [65] without the Jacobian (one skinning instead of linearise's 63)."""
        cam = self.rigs[dense](x[None, EXPR_COLUMNS], _pose(x)[None])[0] + x[:3]
        return self.focal * cam[:, :2] / cam[:, 2:] + self.centre

    def normal_equations(self, x: Tensor, prev: Tensor | None, obs: Tensor, size: float,
                         w: Tensor | None = None) -> tuple[Tensor, Tensor]:
        """Gauss-Newton (IRLS) gradient g [65] and Hessian H [65, 65] of `cost` at x (module docstring)."""
        w = self.w_points if w is None else w
        uv, J = self.jacobian(x, len(w) > self.n_pts)
        e = (uv - obs[:len(w)]) / size  # [R, 2]
        c = w * robust_weight(e.pow(2).sum(-1), self.objective.sigma)  # [R]
        Jf = J.reshape(-1, N_PARAMS) / size  # [2R, 65]
        cf = c.repeat_interleave(2)  # [2R]
        g = 2 * Jf.T @ (cf * e.reshape(-1)) + 2 * self.q_prior * x
        q = self.q_prior
        if prev is not None:
            g, q = g + 2 * self.q_smooth * (x - prev), q + self.q_smooth
        return g, 2 * (Jf.T * cf) @ Jf + torch.diag(2 * q)

    # ------------------------------------------------------------ fitting
    def initial(self, obs: np.ndarray) -> np.ndarray:
        """Parameters [65] of a frontal neutral head over observed points [P, 2] (translation only)."""
        obs_t = torch.as_tensor(np.asarray(obs)[:68], dtype=torch.float64)[None]
        x = torch.zeros(N_PARAMS, dtype=torch.float64)
        x[:3] = initial_translation(self.rest, obs_t, self.K)[0]
        return x.numpy()

    def _observed(self, obs: np.ndarray, dense: np.ndarray | None) -> tuple[Tensor, bool]:
        """The frame's points -> obs [P + D, 2] (the dense rows zero when not observed), whether they are."""
        obs_a = np.asarray(obs, dtype=np.float64)
        if obs_a.ndim != 2 or obs_a.shape[0] < self.n_pts or obs_a.shape[1] != 2 or not np.isfinite(obs_a).all():
            raise ImavatarError(f"per-frame fit: observed points must be [{self.n_pts}, 2] finite pixels, "
                                f"got {list(obs_a.shape)}")
        rows = np.zeros((self.n_dense, 2))
        used = dense is not None and self.n_dense > 0
        if used:
            rows = np.asarray(dense, dtype=np.float64)
            if rows.shape != (self.n_dense, 2) or not np.isfinite(rows).all():
                raise ImavatarError(f"per-frame fit: dense points must be [{self.n_dense}, 2] finite pixels, "
                                    f"got {list(rows.shape)}")
        return torch.from_numpy(np.concatenate([obs_a[:self.n_pts], rows])), used

    def _levenberg_marquardt(self, x: Tensor, prev: Tensor | None, obs: Tensor, size: float, w: Tensor,
                             free: Tensor, n: int, end_linearised: bool = True) -> tuple[Tensor, Tensor, Tensor, int]:
        """Up to n iterations over the columns `free` of x [65] (the rest held) -> (x, cost, uv, iterations).
        end_linearised: the result's Jacobian is cached for what comes next (the first pass: the next frame);
        without it the last iteration's trials are evaluated without their Jacobians."""
        lam = self.cfg.damping
        dense = len(w) > self.n_pts
        uv = self.jacobian(x, dense)[0]
        f = self.cost(x, prev, obs, size, uv, w)
        done = 0
        for done in range(1, n + 1):
            g, H = self.normal_equations(x, prev, obs, size, w)
            g, H = g[free], H[free][:, free]
            step = False
            linearise = end_linearised or done < n
            for _ in range(self.cfg.max_tries):
                x_new = x.clone()
                x_new[free] += torch.linalg.solve(H + lam * torch.diag(H.diagonal()), -g)
                uv_new = self.jacobian(x_new, dense)[0] if linearise else self.points(x_new, dense)
                f_new = self.cost(x_new, prev, obs, size, uv_new, w)
                if f_new < f:
                    x, f, uv, lam, step = x_new, f_new, uv_new, max(lam / 10, 1e-9), True
                    break
                lam *= 10
            if not step:
                break
        if end_linearised:
            self.jacobian(x, dense)  # a rejected last trial left another point linearised
        return x, f, uv, done

    def fit(self, obs: np.ndarray, prev: np.ndarray | None = None, iters: int | None = None,
            dense: np.ndarray | None = None) -> FrameFit:
        """obs [68 or 70, 2] pixels -> FrameFit; prev [65]: the previous frame (warm start and smoothness;
        None: start from `initial`, with cfg.first_iters iterations); dense [D, 2]: the frame's dense points
        (the model's, in its order; None: no second pass).

        Every trial point is linearised at once (one batched evaluation gives its cost and its
        Jacobian), so an accepted step costs one evaluation and the next frame starts linearised.
        """
        obs_t, use_dense = self._observed(obs, dense)
        size = float(face_box(obs_t[:68].numpy(), CROP_SCALE)[2])
        prev_t = None if prev is None else torch.as_tensor(np.asarray(prev), dtype=torch.float64)
        x = (prev_t if prev_t is not None else torch.from_numpy(self.initial(obs))).clone()
        n = iters if iters is not None else (self.cfg.iters if prev is not None else self.cfg.first_iters)
        with torch.no_grad():
            n_dense = (self.cfg.dense_iters if prev is not None else n) if use_dense else 0
            n_points = max(1, n - n_dense) if prev is not None else n
            # the next frame starts from the dense pass's result when there is one: no need to linearise here
            x, f, uv, done = self._levenberg_marquardt(x, prev_t, obs_t, size, self.w_points, ALL_COLUMNS, n_points,
                                                       end_linearised=not use_dense)
            if use_dense:
                x, f, uv, more = self._levenberg_marquardt(x, prev_t, obs_t, size, self.w, FACE_COLUMNS, n_dense,
                                                           end_linearised=False)
                done += more
        err = float((uv[:self.n_pts] - obs_t[:self.n_pts]).pow(2).sum(-1).mean().sqrt())
        return FrameFit(x.numpy().copy(), float(f), err, done)


def frame_parameters(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A parameter vector [65] -> (expression [50], pose [15] with zero global rotation, translation [3])."""
    p = split(torch.as_tensor(np.asarray(x, np.float64))[None])
    pose = assemble_pose(p["neck"], p["jaw"], p["eyes"])[0]
    return p["expr"][0].numpy().copy(), pose.numpy().copy(), p["trans"][0].numpy().copy()


def frame_vector(expression: np.ndarray, pose: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """(expression [50], pose [15], translation [3]) -> the parameter vector [65]; the global rotation
    (pose[:3]) is not a fitted parameter and must be zero."""
    pose = np.asarray(pose, np.float64)
    if np.abs(pose[:3]).max() > 0:
        raise ImavatarError("per-frame fit: the global rotation is held at zero (the neck carries the head)")
    p = {"trans": translation, "neck": pose[3:6], "jaw": pose[6:9], "eyes": pose[9:15], "expr": expression}
    return join({k: torch.as_tensor(np.asarray(v, np.float64)) for k, v in p.items()}).numpy()
