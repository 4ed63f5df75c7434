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
"""
from __future__ import annotations

import copy
from dataclasses import dataclass, field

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
    """Levenberg-Marquardt iterations per frame (each starts from the previous frame)"""
    first_iters: int = 30  # on a frame without a previous one
    damping: float = 1e-3  # initial lambda, relative to diag H
    max_tries: int = 6  # rejected steps (lambda x 10 each) before an iteration gives up
    tracking: TrackingConfig = field(default_factory=TrackingConfig)  # the objective's weights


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


def robust_weight(r2: Tensor, sigma: float) -> Tensor:
    """d/ds log(1 + s / sigma^2) at s = r2: the IRLS weight of the Cauchy cost (tracking.robust)."""
    return 1.0 / (sigma ** 2 + r2)


@dataclass
class FrameFit:
    x: np.ndarray  # [65] fitted parameters (PARTS order)
    cost: float  # the objective at x
    error_px: float  # RMS reprojection error of the 68 (+2) points, pixels
    iterations: int


class FrameFitter:
    """Fits one frame at a time against a LandmarkModel whose identity is baked in."""

    def __init__(self, model: LandmarkModel, K: np.ndarray, count: int, cfg: FitConfig | None = None):
        """model: the driver's head (shape in its template); K [3, 3] pixel intrinsics (K00 < 0);
        count: observed points per frame (68 or 70; irises used when the model has them)."""
        self.cfg = cfg or FitConfig()
        self.model = copy.deepcopy(model).double().eval()  # the reference (the tracker's own evaluation)
        self.rig = LandmarkRig(self.model)  # its fast twin, for the linearisations
        self.K = torch.as_tensor(np.asarray(K), dtype=torch.float64)
        self.focal, self.centre = self.K.diagonal()[:2].clone(), self.K[:2, 2].clone()  # [2], [2]
        self.n_pts = min(int(count), model.count)
        tc = self.cfg.tracking
        self.w = point_weights(tc, self.n_pts).double()  # [P]
        self.q_prior = join(prior_weights(tc)).double()  # [65]
        smooth = smooth_weights(tc)
        self.q_smooth = join({k: torch.full((n,), smooth[k]) for k, n in PARTS.items()}).double()  # [65]
        self._linear: tuple[Tensor, Tensor, Tensor] | None = None  # (x, uv, J) of the last linearisation
        with torch.no_grad():
            zero = torch.zeros(1, N_PARAMS, dtype=torch.float64)
            self.rest = self.model(zero[:, EXPR_COLUMNS], zero[:, :15])[0, :68]  # [68, 3] the neutral landmarks

    # ------------------------------------------------------------ the objective
    def project(self, x: Tensor) -> Tensor:
        """x [B, 65] -> uv [B, P, 2] pixels (the tracker's projection; the reference for `jacobian`)."""
        return project_points(self.model, split(x), self.K, self.n_pts)[0]

    def reference_cost(self, x: Tensor, prev: Tensor | None, obs: Tensor, size: float) -> Tensor:
        """The tracker's objective of frame x [65] after prev [65] (None: no smoothness), through its own
        pieces (tracking.frame_costs, step_costs, project_points) -> scalar; `cost` is its fast twin."""
        tc = self.cfg.tracking
        out = frame_costs(tc, split(x[None]), data_costs(self.project(x[None]), obs[None], self.w, size, tc.sigma))[0]
        if prev is not None:
            out = out + step_costs(tc, split(torch.stack([prev, x])))[0]
        return out

    def cost(self, x: Tensor, prev: Tensor | None, obs: Tensor, size: float, uv: Tensor) -> Tensor:
        """`reference_cost` given x's projection uv [P, 2]: the priors and the smoothness are the diagonal
        quadratic forms of the tracker's weights (q_prior, q_smooth)."""
        tc = self.cfg.tracking
        out = data_costs(uv[None], obs[None], self.w, size, tc.sigma)[0] + (self.q_prior * x * x).sum()
        if prev is not None:
            out = out + (self.q_smooth * (x - prev).pow(2)).sum()
        return out

    def jacobian(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """uv [P, 2] at x [65] and its Jacobian d uv / d x [P, 2, 65].

        The expression block is exact and the 12 pose columns are forward differences (LandmarkRig.linearise),
        the translation and the projection are differentiated analytically.
        """
        if self._linear is not None and torch.equal(self._linear[0], x):
            return self._linear[1], self._linear[2]
        pose = torch.cat([x.new_zeros(3), x[POSE_COLUMNS]])  # [15]: the global rotation stays zero, so
        # the pose's values 3..14 are the vector's POSE_COLUMNS 3..14
        pts, d_pose, d_expr = self.rig.linearise(x[EXPR_COLUMNS], pose, POSE_COLUMNS, POSE_STEP)
        n = self.n_pts
        dL = torch.cat([torch.eye(3, dtype=x.dtype).expand(n, 3, 3), d_pose[:n], d_expr[:n]], 2)  # [P, 3, 65]
        cam = pts[:n] + x[:3]  # camera coordinates = L + t
        z = cam[:, 2:]
        uv = self.focal * cam[:, :2] / z + self.centre  # u = K00 X / Z + K02, v = K11 Y / Z + K12
        # d(u, v) = (K00 dX, K11 dY) / Z - (u - K02, v - K12) dZ / Z
        J = (self.focal[:, None] * dL[:, :2] - (uv - self.centre)[:, :, None] * dL[:, 2:]) / z[:, :, None]
        self._linear = (x.clone(), uv, J)  # the next frame starts where this one ended
        return uv, J

    def normal_equations(self, x: Tensor, prev: Tensor | None, obs: Tensor, size: float) -> tuple[Tensor, Tensor]:
        """Gauss-Newton (IRLS) gradient g [65] and Hessian H [65, 65] of `cost` at x (module docstring)."""
        uv, J = self.jacobian(x)
        e = (uv - obs) / size  # [P, 2]
        c = self.w * robust_weight(e.pow(2).sum(-1), self.cfg.tracking.sigma)  # [P]
        Jf = J.reshape(-1, N_PARAMS) / size  # [2P, 65]
        cf = c.repeat_interleave(2)  # [2P]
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

    def fit(self, obs: np.ndarray, prev: np.ndarray | None = None, iters: int | None = None) -> FrameFit:
        """obs [68 or 70, 2] pixels -> FrameFit; prev [65]: the previous frame (warm start and smoothness;
        None: start from `initial`, with cfg.first_iters iterations).

        Every trial point is linearised at once (one batched evaluation gives its cost and its
        Jacobian), so an accepted step costs one evaluation and the next frame starts linearised.
        """
        obs_a = np.asarray(obs, dtype=np.float64)
        if obs_a.ndim != 2 or obs_a.shape[0] < self.n_pts or obs_a.shape[1] != 2 or not np.isfinite(obs_a).all():
            raise ImavatarError(f"per-frame fit: observed points must be [{self.n_pts}, 2] finite pixels, "
                                f"got {list(obs_a.shape)}")
        obs_t = torch.from_numpy(obs_a[:self.n_pts])
        size = float(face_box(obs_a[:68], CROP_SCALE)[2])
        prev_t = None if prev is None else torch.as_tensor(np.asarray(prev), dtype=torch.float64)
        x = (prev_t if prev_t is not None else torch.from_numpy(self.initial(obs_a))).clone()
        n = iters if iters is not None else (self.cfg.iters if prev is not None else self.cfg.first_iters)
        lam = self.cfg.damping
        with torch.no_grad():
            uv = self.jacobian(x)[0]
            f = self.cost(x, prev_t, obs_t, size, uv)
            done = 0
            for done in range(1, n + 1):
                g, H = self.normal_equations(x, prev_t, obs_t, size)
                step = False
                for _ in range(self.cfg.max_tries):
                    x_new = x + torch.linalg.solve(H + lam * torch.diag(H.diagonal()), -g)
                    uv_new = self.jacobian(x_new)[0]
                    f_new = self.cost(x_new, prev_t, obs_t, size, uv_new)
                    if f_new < f:
                        x, f, uv, lam, step = x_new, f_new, uv_new, max(lam / 10, 1e-9), True
                        break
                    lam *= 10
                if not step:
                    break
            self.jacobian(x)  # a rejected last trial left another point linearised
        err = float((uv - obs_t).pow(2).sum(-1).mean().sqrt())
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
