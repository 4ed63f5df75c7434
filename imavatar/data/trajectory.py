"""Expression and pose trajectories of the synthetic benchmark.

Training: a speech-like sequence - smooth, low-dimensional expressions of small norm
concentrated in the first components, a small jaw opening that moves at syllable
rate, slow small neck motion, eyes mostly forward.
Test: expressions of 2-4x the training norm (spread over more components), jaw
openings and neck rotations beyond the training range - so extrapolation is measurable.

All ranges are explicit in MotionConfig and hold exactly (max/min are attained for
sequences longer than a frame). Pure numpy, deterministic for a given Generator.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

from ..morphable.spec import JOINT_NAMES, N_EXPR, N_POSE

NECK, JAW, EYE_L, EYE_R = (JOINT_NAMES.index(n) for n in ("neck", "jaw", "eye_l", "eye_r"))


@dataclass
class MotionConfig:
    train_expr_components: int = 10
    """active expression components in training"""
    train_expr_norm: float = 1.0
    """largest expression norm ||psi|| in training (test: test_expr_scale x this)"""
    test_expr_components: int = 20
    """active expression components in the test sequence"""
    test_expr_scale: tuple[float, float] = (2.0, 4.0)
    """test ||psi|| in this range x train_expr_norm"""
    train_jaw_max: float = 0.12
    """training jaw opening in [0, this] (rad)"""
    test_jaw: tuple[float, float] = (0.2, 0.45)
    """test jaw opening range (rad)"""
    train_neck_max: float = 0.1
    """training neck rotation magnitude in [0, this] (rad)"""
    test_neck: tuple[float, float] = (0.16, 0.3)
    """test neck rotation magnitude range (rad)"""
    eye_max: float = 0.05
    """gaze magnitude, train and test (rad)"""
    syllable_frames: float = 2.0
    """smoothing (Gaussian sigma, frames) of mouth motion"""
    head_frames: float = 12.0
    """smoothing of neck and gaze motion"""

    def to_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def smooth_noise(rng: np.random.Generator, n: int, dims: int, sigma: float) -> np.ndarray:
    """[n, dims] Gaussian-filtered white noise of unit variance (per sample, in expectation).

    Normalised by the filter's own gain rather than the sample std, so a sequence that is
    short against `sigma` stays nearly constant instead of being stretched.
    """
    x = rng.standard_normal((n, dims))
    if sigma <= 0:
        return x
    impulse = np.zeros(int(8 * sigma) + 1)
    impulse[len(impulse) // 2] = 1.0
    gain = np.sqrt((gaussian_filter1d(impulse, sigma, mode="constant") ** 2).sum())
    return gaussian_filter1d(x, sigma, axis=0, mode="reflect") / gain


def to_range(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Affinely map a 1-D series onto exactly [lo, hi] (a constant series -> the midpoint)."""
    span = x.max() - x.min()
    if span < 1e-12:
        return np.full_like(x, 0.5 * (lo + hi))
    return lo + (hi - lo) * (x - x.min()) / span


def _rotations_with_magnitude(rng, n: int, magnitude: np.ndarray, sigma: float) -> np.ndarray:
    """[n, 3] axis-angle with the given magnitudes [n] about smoothly drifting axes.

    A random mean axis keeps the axis from swinging round when the noise passes near zero.
    """
    mean = rng.standard_normal(3)
    axes = smooth_noise(rng, n, 3, sigma) * 0.5 + 1.5 * mean / np.linalg.norm(mean)
    axes /= np.maximum(np.linalg.norm(axes, axis=1, keepdims=True), 1e-12)
    return axes * magnitude[:, None]


def _gaze(rng, n: int, cfg: MotionConfig) -> np.ndarray:
    """[n, 3] both eyes' rotation: small pitch/yaw, mostly forward."""
    g = smooth_noise(rng, n, 2, cfg.head_frames) * (0.4 * cfg.eye_max)
    g = np.concatenate([g, np.zeros((n, 1))], 1)
    norm = np.linalg.norm(g, axis=1, keepdims=True)
    return g * np.minimum(1.0, cfg.eye_max / np.maximum(norm, 1e-12))


def _expression_weights(k: int) -> np.ndarray:
    """Amplitude profile over the active components: strongest first."""
    return 1.0 / (1.0 + 0.5 * np.arange(k))


def train_trajectory(n: int, rng: np.random.Generator, cfg: MotionConfig) -> tuple[np.ndarray, np.ndarray]:
    """-> expression [n, 50], pose [n, 15] of a speech-like training sequence."""
    k = cfg.train_expr_components
    expr = np.zeros((n, N_EXPR))
    expr[:, :k] = smooth_noise(rng, n, k, cfg.syllable_frames) * _expression_weights(k)
    norms = np.linalg.norm(expr, axis=1)
    expr *= cfg.train_expr_norm / max(norms.max(), 1e-12)

    pose = np.zeros((n, N_POSE))
    # the jaw opens with the first (mouth) component, plus its own syllable noise
    mouth = 0.6 * expr[:, 0] / max(np.abs(expr[:, 0]).max(), 1e-12) + smooth_noise(rng, n, 1, cfg.syllable_frames)[:, 0]
    pose[:, 3 * JAW] = to_range(mouth, 0.0, cfg.train_jaw_max)
    # nodding, turning and a little tilting, swinging smoothly through the rest pose
    neck = smooth_noise(rng, n, 3, cfg.head_frames) * np.array([1.0, 1.0, 0.4])
    pose[:, 3 * NECK:3 * NECK + 3] = neck * (cfg.train_neck_max / max(np.linalg.norm(neck, axis=1).max(), 1e-12))
    gaze = _gaze(rng, n, cfg)
    pose[:, 3 * EYE_L:3 * EYE_L + 3] = gaze
    pose[:, 3 * EYE_R:3 * EYE_R + 3] = gaze
    return expr.astype(np.float32), pose.astype(np.float32)


def extrapolation_trajectory(n: int, rng: np.random.Generator, cfg: MotionConfig) -> tuple[np.ndarray, np.ndarray]:
    """-> expression [n, 50], pose [n, 15] of the extrapolation test sequence."""
    k = cfg.test_expr_components
    direction = np.zeros((n, N_EXPR))
    direction[:, :k] = smooth_noise(rng, n, k, cfg.head_frames / 2) * np.sqrt(_expression_weights(k))
    direction /= np.maximum(np.linalg.norm(direction, axis=1, keepdims=True), 1e-12)
    lo, hi = (s * cfg.train_expr_norm for s in cfg.test_expr_scale)
    expr = direction * to_range(smooth_noise(rng, n, 1, cfg.head_frames / 2)[:, 0], lo, hi)[:, None]

    pose = np.zeros((n, N_POSE))
    pose[:, 3 * JAW] = to_range(smooth_noise(rng, n, 1, cfg.syllable_frames * 2)[:, 0], *cfg.test_jaw)
    neck_mag = to_range(smooth_noise(rng, n, 1, cfg.head_frames / 2)[:, 0], *cfg.test_neck)
    pose[:, 3 * NECK:3 * NECK + 3] = _rotations_with_magnitude(rng, n, neck_mag, cfg.head_frames / 2)
    gaze = _gaze(rng, n, cfg)
    pose[:, 3 * EYE_L:3 * EYE_L + 3] = gaze
    pose[:, 3 * EYE_R:3 * EYE_R + 3] = gaze
    return expr.astype(np.float32), pose.astype(np.float32)


def magnitudes(expression: np.ndarray, pose: np.ndarray) -> dict[str, np.ndarray]:
    """Per-frame expression_norm, jaw_magnitude and neck_magnitude ([n] each)."""
    return {
        "expression_norm": np.linalg.norm(expression.astype(np.float64), axis=1),
        "jaw_magnitude": np.linalg.norm(pose[:, 3 * JAW:3 * JAW + 3].astype(np.float64), axis=1),
        "neck_magnitude": np.linalg.norm(pose[:, 3 * NECK:3 * NECK + 3].astype(np.float64), axis=1),
    }
