"""Fitting the morphable head to 2D landmarks: one shared shape, per-frame expression,
neck/jaw/eye pose and camera translation.

As in the authors' tracker the global rotation stays zero (the neck carries the head's
rotation) and the camera rotation is the identity, so world_mat = [I | t] per frame.
The loss is a robust (Cauchy) 2D reprojection error of the 68 landmarks and the two
iris centres, plus priors on shape, expression and pose and first-difference smoothness
over consecutive frames; all frames are optimised together with Adam. Heads on the built-in
topology also fit the face mesh's other points (dense.py), each a fixed surface point of the head,
in the same robust loss with its own weight. The objective's pieces (data_costs, frame_costs,
step_costs, objective) are pure functions, shared with the per-frame fit of imavatar/drive/fit.py.

Shape: a FLAME model brings its identity space (`load_flame_shape_space`), the built-in
head its own (`builtin_shape_space`, subject `builtin:space`), and one coefficient vector
beta is fitted for the whole video; joints are regressed from the shaped template, exactly
as MorphableHead does once beta is baked in. A fixed built-in person (`builtin:K`) has no
shape space: nothing about identity is fitted and differences in proportions end up in
the expression coefficients. In every case a uniform scale of the head is exactly absorbed by the
camera distance under perspective projection (s X + t projects like X + t / s), so
the overall head size is not observable from landmarks and stays with the prior.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from ..errors import ImavatarError
from ..morphable import lbs as L
from ..morphable.head import MorphableHead
from ..morphable.spec import JOINT_NAMES, N_EXPR
from ..data.camera import project
from .landmarks import landmark_weights

NECK, JAW, EYE_L, EYE_R = (JOINT_NAMES.index(n) for n in ("neck", "jaw", "eye_l", "eye_r"))


class LandmarkModel(nn.Module):
    """The head restricted to the vertices its landmarks need: the same math as
    MorphableHead.forward(...).landmarks (the reference it is tested against), a few hundred vertices instead of the whole mesh.

    Outputs the 68 landmarks and, when the head has eyeballs, 2 iris points (the most
    forward eyeball vertex of the subject's right eye, then the left).
    """

    def __init__(self, head: MorphableHead, shape_dirs: np.ndarray | Tensor | None = None,
                 dense: tuple[np.ndarray, np.ndarray] | None = None):
        """shape_dirs: [V, S, 3] identity components in the head spec's units (metres), or None;
        dense: (index [D, n] vertex ids, weight [D, n]) extra surface points (dense.DenseTable), or None."""
        super().__init__()
        if not head.spec.has_landmarks:
            raise ImavatarError(head.spec.missing_landmarks("fitting the video (preprocess)"))
        tri = head.faces[head.lmk_faces]  # [68, 3] vertex ids
        iris = self._iris_vertices(head)
        d_index, d_weight = self._check_dense(head, dense)
        ids = torch.cat([tri.reshape(-1), iris, d_index.reshape(-1)])
        uniq, inverse = torch.unique(ids, return_inverse=True)
        n_tri, n_iris = tri.numel(), len(iris)
        self.register_buffer("tri", inverse[:n_tri].reshape(tri.shape))  # [68, 3] local ids
        self.register_buffer("iris", inverse[n_tri:n_tri + n_iris])  # [0 or 2]
        self.register_buffer("dense_index", inverse[n_tri + n_iris:].reshape(d_index.shape))  # [D, n] local ids
        self.register_buffer("dense_weight", d_weight)  # [D, n]
        self.register_buffer("bary", head.lmk_bary.clone())  # [68, 3]
        self.register_buffer("v_template", head.v_template[uniq])  # [U, 3]
        self.register_buffer("expr_dirs", head.expr_dirs[uniq])  # [U, 50, 3]
        self.register_buffer("pose_dirs", head.pose_dirs[uniq])  # [U, 36, 3]
        self.register_buffer("weights", head.weights[uniq])  # [U, 5]
        self.register_buffer("parents", head.parents.clone())
        # joints are linear in the expression: J(psi) = J_0 + sum_k psi_k J_k
        self.register_buffer("j_template", head.j_regressor @ head.v_template)  # [5, 3]
        self.register_buffer("j_dirs", torch.einsum("jv,vkd->jkd", head.j_regressor, head.expr_dirs))  # [5, 50, 3]
        sd = self._check_shape_dirs(head, shape_dirs) * head.scale  # [V, S, 3] scaled units
        self.register_buffer("shape_dirs", sd[uniq])  # [U, S, 3]
        self.register_buffer("j_shape_dirs", torch.einsum("jv,vsd->jsd", head.j_regressor, sd))  # [5, S, 3]

    @staticmethod
    def _check_shape_dirs(head: MorphableHead, shape_dirs) -> Tensor:
        V = head.v_template.shape[0]
        if shape_dirs is None:
            return head.v_template.new_zeros(V, 0, 3)
        sd = torch.as_tensor(np.asarray(shape_dirs), dtype=head.v_template.dtype, device=head.v_template.device)
        if sd.dim() != 3 or sd.shape[0] != V or sd.shape[2] != 3:
            raise ImavatarError(f"tracking: shape_dirs must be [{V}, S, 3] for head '{head.spec.name}', "
                                f"got {list(sd.shape)}")
        if not torch.isfinite(sd).all():
            raise ImavatarError(f"tracking: shape_dirs of head '{head.spec.name}' contain NaN or inf")
        return sd

    @staticmethod
    def _check_dense(head: MorphableHead, dense) -> tuple[Tensor, Tensor]:
        dtype, dev = head.v_template.dtype, head.v_template.device
        if dense is None:
            return torch.zeros(0, 1, dtype=torch.long, device=dev), torch.zeros(0, 1, dtype=dtype, device=dev)
        index = torch.as_tensor(np.asarray(dense[0]), dtype=torch.long, device=dev)
        weight = torch.as_tensor(np.asarray(dense[1]), dtype=dtype, device=dev)
        V = head.v_template.shape[0]
        bad_ids = index.numel() > 0 and (int(index.min()) < 0 or int(index.max()) >= V)
        if index.dim() != 2 or weight.shape != index.shape or bad_ids:
            raise ImavatarError(f"tracking: dense points must be index and weight [D, n] with vertex ids below {V} "
                                f"(head '{head.spec.name}'), got {list(index.shape)} and {list(weight.shape)}")
        return index, weight

    @staticmethod
    def _iris_vertices(head: MorphableHead) -> Tensor:
        out = []
        with torch.no_grad():
            rest = head.v_template
            x = (head.j_regressor @ rest)[:, 0]
            eyes = sorted((EYE_L, EYE_R), key=lambda j: float(x[j]))  # subject's right eye has the smaller x
            for j in eyes:
                ball = (head.weights[:, j] > 0.9).nonzero()[:, 0]
                if len(ball) == 0:
                    return torch.zeros(0, dtype=torch.long, device=rest.device)
                out.append(ball[rest[ball, 2].argmax()])
        return torch.stack(out)

    @property
    def count(self) -> int:
        return 68 + len(self.iris)

    @property
    def n_dense(self) -> int:
        return int(self.dense_index.shape[0])

    @property
    def n_shape(self) -> int:
        return int(self.shape_dirs.shape[1])

    def forward(self, expression: Tensor, pose: Tensor, shape: Tensor | None = None) -> Tensor:
        """expression [B, 50], pose [B, 15], shape [S] or [B, S] (None: zero)
        -> landmarks [B, 68 (+2) + D, 3] in world (head) space (the dense points last)."""
        B = expression.shape[0]
        v_shaped = self.v_template + L.blend_shapes(expression, self.expr_dirs)  # [B, U, 3]
        joints = self.j_template + torch.einsum("bk,jkd->bjd", expression, self.j_dirs)  # [B, 5, 3]
        if shape is not None and self.n_shape:
            beta = shape.expand(B, -1) if shape.dim() == 1 else shape  # [B, S]
            v_shaped = v_shaped + L.blend_shapes(beta, self.shape_dirs)
            joints = joints + torch.einsum("bs,jsd->bjd", beta, self.j_shape_dirs)
        rot = L.batch_rodrigues(pose.reshape(B, -1, 3))
        v_posed = v_shaped + L.blend_shapes(L.pose_features(rot), self.pose_dirs)
        _, A = L.batch_rigid_transform(rot, joints, self.parents)
        verts = L.skin_points(v_posed, self.weights, A)  # [B, U, 3]
        lmk = torch.einsum("blkd,lk->bld", verts[:, self.tri], self.bary)
        dense = torch.einsum("bjnd,jn->bjd", verts[:, self.dense_index], self.dense_weight)
        return torch.cat([lmk, verts[:, self.iris], dense], 1)


@dataclass
class TrackingConfig:
    iters_rigid: int = 150  # Adam steps on neck rotation + translation only
    iters: int = 500
    """tracking steps (Adam on everything, after iters_rigid steps on the neck rotation and translation)"""
    lr: float = 0.02
    sigma: float = 0.01  # Cauchy scale of the reprojection error, fraction of the image size
    jaw_weight: float = 0.5  # loss weight of the jaw-line landmarks (contours differ between conventions)
    iris_weight: float = 1.0
    expr_prior: float = 2e-3  # on mean psi^2
    # on sum beta^2 of the one shared shape (FLAME's beta ~ N(0, 1)); the data term is a mean
    # over frames, so this weighs the same against it for any video length
    shape_prior: float = 1e-3
    fit_shape: bool = True  # fit beta when the model has a shape space
    shape_lr: float = 0.05  # Adam lr of beta (at the common lr it is still far from converged after 500 steps)
    jaw_prior: float = 1e-2  # on the jaw's sideways/twist components (it mostly opens about x)
    neck_prior: float = 1e-3
    eye_prior: float = 1e-1
    smooth_expr: float = 2e-2  # on mean squared change between consecutive frames
    smooth_pose: float = 2e-1
    smooth_trans: float = 2e-1
    # total loss weight of the dense points when given (the 68 (+2) points' weights sum to 1); 0 leaves them out
    dense_weight: float = 3.0


@dataclass
class Track:
    expression: np.ndarray  # [N, 50]
    pose: np.ndarray  # [N, 15] (global rotation zero)
    translation: np.ndarray  # [N, 3] world_mat = [I | t]
    landmarks: np.ndarray  # [N, K, 2] fitted landmarks, pixels
    error_px: np.ndarray  # [N] RMS reprojection error per frame, pixels
    shape: np.ndarray  # [S] shape coefficients shared by all frames (S = 0: no shape space)
    dense_error_px: np.ndarray | None = None  # [N] RMS error of the dense points per frame (None: not used)

    def world_mats(self) -> np.ndarray:
        """[N, 3, 4]."""
        mats = np.zeros((len(self.translation), 3, 4), np.float32)
        mats[:, :3, :3] = np.eye(3)
        mats[:, :, 3] = self.translation
        return mats


def assemble_pose(neck: Tensor, jaw: Tensor, eyes: Tensor) -> Tensor:
    """neck [N, 3], jaw [N, 3], eyes [N, 6] (eye_l, eye_r) -> pose [N, 15] with zero global rotation."""
    return torch.cat([torch.zeros_like(neck), neck, jaw, eyes], 1)


def initial_translation(rest: Tensor, observed: Tensor, K: Tensor) -> Tensor:
    """Translations [N, 3] that put the rest landmarks [68, 3] over the observed ones [N, 68, 2]
    (frontal, weak-perspective estimate; pixels, K [3, 3] with K00 < 0)."""
    f = K[1, 1]
    c = K[:2, 2]
    spread_obs = (observed - observed.mean(1, keepdim=True)).norm(dim=-1).mean(1)  # [N]
    spread_rest = (rest[:, :2] - rest[:, :2].mean(0)).norm(dim=-1).mean()
    d = f * spread_rest / spread_obs.clamp_min(1e-6)  # distance of the landmarks' centre
    m = observed.mean(1) - c  # [N, 2]
    centre = rest.mean(0)
    # u - cx = -K00 X/d ... with K00 = -f: u - cx = f X / d; v - cy = -f Y / d (y up)
    tx = m[:, 0] * d / f - centre[0]
    ty = -m[:, 1] * d / f - centre[1]
    tz = -d - centre[2]
    return torch.stack([tx, ty, tz], 1)


def robust(r2: Tensor, sigma: float) -> Tensor:
    """Cauchy penalty log(1 + r^2 / sigma^2) of squared residuals."""
    return torch.log1p(r2 / sigma ** 2)


# ---------------------------------------------------------------- the objective, in pieces
# A frame's parameters by name (p[name]: [N, size]), in the order of a frame's parameter vector.
PARTS = {"trans": 3, "neck": 3, "jaw": 3, "eyes": 6, "expr": N_EXPR}


def prior_weights(cfg: TrackingConfig, rigid: bool = False) -> dict[str, Tensor]:
    """Per-component weights w [size] of each part's prior sum_k w_k x_k^2 (one frame); the rigid
    stage keeps only the neck's."""
    w = {name: torch.zeros(n) for name, n in PARTS.items()}
    w["neck"][:] = cfg.neck_prior
    if not rigid:
        w["expr"][:] = cfg.expr_prior
        w["jaw"][1:] = cfg.jaw_prior  # sideways and twist; the jaw opens about x freely
        w["eyes"][:] = cfg.eye_prior
    return w


def smooth_weights(cfg: TrackingConfig, rigid: bool = False) -> dict[str, float]:
    """Weight of each part's squared change between consecutive frames; the rigid stage smooths
    only the translation and the neck."""
    return {"trans": cfg.smooth_trans, "neck": cfg.smooth_pose, "jaw": 0.0 if rigid else cfg.smooth_pose,
            "eyes": 0.0 if rigid else cfg.smooth_pose, "expr": 0.0 if rigid else cfg.smooth_expr}


def data_costs(uv: Tensor, observed: Tensor, weights: Tensor, size: float, sigma: float) -> Tensor:
    """uv, observed [N, P, 2] pixels, weights [P] -> robust reprojection cost per frame [N]
    (residuals in fractions of the image size)."""
    return (robust(((uv - observed) / size).pow(2).sum(-1), sigma) * weights).sum(1)


def frame_costs(cfg: TrackingConfig, p: dict[str, Tensor], data: Tensor, rigid: bool = False) -> Tensor:
    """Per-frame cost [N]: the data cost [N] plus the priors of the parameters p (PARTS, [N, size])."""
    out = data
    for name, w in prior_weights(cfg, rigid).items():
        if w.any():
            out = out + (w * p[name].pow(2)).sum(1)
    return out


def step_costs(cfg: TrackingConfig, p: dict[str, Tensor], rigid: bool = False) -> Tensor:
    """Cost [N - 1] of each step between consecutive frames: weighted squared parameter changes."""
    N = p["trans"].shape[0]
    out = p["trans"].new_zeros(max(N - 1, 0))
    for name, w in smooth_weights(cfg, rigid).items():
        if w:
            x = p[name]
            out = out + w * (x[1:] - x[:-1]).pow(2).sum(-1)
    return out


def objective(cfg: TrackingConfig, p: dict[str, Tensor], data: Tensor, shape: Tensor | None = None,
              rigid: bool = False) -> Tensor:
    """The tracker's loss: mean per-frame cost, mean step cost, the shape prior (not in the rigid stage)."""
    loss = frame_costs(cfg, p, data, rigid).mean()
    if p["trans"].shape[0] > 1:
        loss = loss + step_costs(cfg, p, rigid).mean()
    if shape is not None and not rigid:
        loss = loss + cfg.shape_prior * shape.pow(2).sum()
    return loss


def point_weights(cfg: TrackingConfig, count: int) -> Tensor:
    """Loss weights [count] of the 68 (+2) points, summing to 1."""
    w = torch.from_numpy(landmark_weights(count, cfg.jaw_weight, cfg.iris_weight))
    return w / w.sum()


def project_points(model: LandmarkModel, p: dict[str, Tensor], K: Tensor, n_pts: int, n_dense: int = 0,
                   shape: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """Frames' parameters p (PARTS, [N, size]) -> (uv [N, n_pts, 2] of the first n_pts landmarks,
    uv [N, n_dense, 2] of the dense points, pose [N, 15]); K [3, 3] pixels, world_mat = [I | t]."""
    N = p["trans"].shape[0]
    pose = assemble_pose(p["neck"], p["jaw"], p["eyes"])
    out = model(p["expr"], pose, shape if shape is not None and len(shape) else None)
    pts = torch.cat([out[:, :n_pts], out[:, model.count:model.count + n_dense]], 1)
    wm = torch.cat([torch.eye(3, dtype=pts.dtype).expand(N, 3, 3), p["trans"][:, :, None]], 2)
    uv = project(pts, wm, K.expand(N, 3, 3))
    return uv[:, :n_pts], uv[:, n_pts:], pose


def fit_landmarks(model: LandmarkModel, observed: np.ndarray, K: np.ndarray, size: int,
                  cfg: TrackingConfig | None = None, progress: bool = True,
                  dense: np.ndarray | None = None, dense_weights: np.ndarray | None = None) -> Track:
    """Fit per-frame parameters (and one shared shape) to observed landmarks.

    observed: [N, 68 or 70, 2] pixels of a size x size image, frames in time order;
    K: [3, 3] intrinsics in pixels (K00 < 0). Iris points are used when both the
    observation and the model have them; the shape when the model has a shape space
    and cfg.fit_shape. dense: [N, D, 2] pixels of the model's D dense points (None: not used),
    dense_weights: [D] their relative loss weights (None: equal).
    """
    cfg = cfg or TrackingConfig()
    obs = torch.as_tensor(np.asarray(observed), dtype=torch.float32)
    if obs.dim() != 3 or obs.shape[1] not in (68, 70) or obs.shape[2] != 2:
        raise ImavatarError(f"tracking: observed landmarks must be [N, 68 or 70, 2], got {list(obs.shape)}")
    if not torch.isfinite(obs).all():
        raise ImavatarError("tracking: observed landmarks contain NaN or inf")
    N = obs.shape[0]
    n_pts = min(obs.shape[1], model.count)
    obs = obs[:, :n_pts]
    Kt = torch.as_tensor(np.asarray(K), dtype=torch.float32)
    w = point_weights(cfg, n_pts)
    obs_d, w_d = _dense_inputs(model, dense, dense_weights, N, cfg.dense_weight)

    with torch.no_grad():
        rest = model(*[torch.zeros(1, n) for n in (N_EXPR, 15)])[0]
    p = dict(trans=nn.Parameter(initial_translation(rest[:68], obs[:, :68], Kt)),
             neck=nn.Parameter(torch.zeros(N, 3)), jaw=nn.Parameter(torch.zeros(N, 3)),
             eyes=nn.Parameter(torch.zeros(N, 6)), expr=nn.Parameter(torch.zeros(N, N_EXPR)),
             shape=nn.Parameter(torch.zeros(model.n_shape if cfg.fit_shape else 0)))

    def predict():
        return project_points(model, p, Kt, n_pts, len(w_d), p["shape"])

    def loss_fn(rigid: bool):
        uv, uv_d, _ = predict()
        data = data_costs(uv, obs, w, size, cfg.sigma)
        if len(w_d):
            data = data + data_costs(uv_d, obs_d, w_d, size, cfg.sigma)
        return objective(cfg, p, data, p["shape"], rigid)

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny tensors: extra threads only add synchronisation (10x slower when cores are busy)
    try:
        _optimise(cfg, loss_fn, p, progress)
    finally:
        torch.set_num_threads(threads)
    with torch.no_grad():
        uv, uv_d, pose = predict()
        err = ((uv - obs).pow(2).sum(-1).mean(1)).sqrt()
        err_d = ((uv_d - obs_d).pow(2).sum(-1).mean(1)).sqrt().numpy() if len(w_d) else None
    as_np = lambda t: t.detach().numpy().copy()  # noqa: E731
    return Track(expression=as_np(p["expr"]), pose=as_np(pose), translation=as_np(p["trans"]),
                 landmarks=uv.numpy(), error_px=err.numpy(), shape=as_np(p["shape"]), dense_error_px=err_d)


def _dense_inputs(model: LandmarkModel, dense, weights, N: int, total: float) -> tuple[Tensor, Tensor]:
    """Observed dense points [N, D, 2] and their loss weights [D], summing to `total` (the 68 (+2)
    points' weights sum to 1); empty when not used."""
    if dense is None or total <= 0:
        return torch.zeros(N, 0, 2), torch.zeros(0)
    obs = torch.as_tensor(np.asarray(dense), dtype=torch.float32)
    D = model.n_dense
    if obs.shape != (N, D, 2) or D == 0:
        raise ImavatarError(f"tracking: dense points must be [N={N}, D={D}, 2] for this model, got {list(obs.shape)}")
    if not torch.isfinite(obs).all():
        raise ImavatarError("tracking: dense points contain NaN or inf")
    w = torch.ones(D) if weights is None else torch.as_tensor(np.asarray(weights), dtype=torch.float32)
    if w.shape != (D,) or not torch.isfinite(w).all() or (w < 0).any() or w.sum() <= 0:
        raise ImavatarError(f"tracking: dense weights must be [{D}] finite, non-negative, not all zero")
    return obs, total * w / w.sum()


def _optimise(cfg: TrackingConfig, loss_fn, p: dict, progress: bool) -> None:
    """Adam on the rigid parameters first (translation, neck), then on everything."""
    from tqdm import tqdm

    bar = tqdm(total=cfg.iters_rigid + cfg.iters, desc="tracking", disable=not progress, leave=False)
    for rigid, steps in ((True, cfg.iters_rigid), (False, cfg.iters)):
        names = ("trans", "neck") if rigid else tuple(k for k in p if p[k].numel())
        # translation is in head units (~1) while rotations are radians: one lr suits both
        opt = torch.optim.Adam([{"params": [p[k]], "lr": cfg.shape_lr if k == "shape" else cfg.lr} for k in names])
        sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, max(steps, 1), eta_min=cfg.lr * 0.05)
        for _ in range(steps):
            opt.zero_grad()
            loss = loss_fn(rigid)
            loss.backward()
            opt.step()
            sched.step()
            bar.update(1)
        if steps:
            bar.set_postfix(loss=f"{float(loss.detach()):.4f}")
    bar.close()
