"""Training distribution of every slider parameter (the paper's Fig. 5 histograms)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imavatar.errors import ImavatarError
from imavatar.morphable import N_EXPR, N_POSE

from .params import AvatarState


@dataclass
class ParameterDistribution:
    """Per-frame parameters of the training frames."""

    expression: np.ndarray  # [N, 50]
    pose: np.ndarray  # [N, 15]

    def __post_init__(self) -> None:
        self.expression = np.asarray(self.expression, np.float32)
        self.pose = np.asarray(self.pose, np.float32)
        if (self.expression.ndim != 2 or self.expression.shape[1] != N_EXPR or self.pose.ndim != 2
                or self.pose.shape[1] != N_POSE or len(self.expression) != len(self.pose) or not len(self.pose)):
            raise ImavatarError(f"training distribution: expected expression [N, {N_EXPR}] and pose [N, {N_POSE}] "
                                f"with N > 0, got {list(self.expression.shape)} and {list(self.pose.shape)}")

    def samples(self, name: str) -> np.ndarray:
        """Values [N] of one named parameter over the training frames."""
        return np.array([AvatarState(e, p).get(name) for e, p in zip(self.expression, self.pose)], np.float32)

    def value_range(self, name: str) -> tuple[float, float]:
        s = self.samples(name)
        return float(s.min()), float(s.max())

    def histogram(self, name: str, lo: float, hi: float, bins: int = 32) -> np.ndarray:
        """Counts [bins] over [lo, hi], normalised to a maximum of 1 (zeros if none fall inside)."""
        counts, _ = np.histogram(self.samples(name), bins=bins, range=(lo, hi))
        top = counts.max()
        return (counts / top).astype(np.float32) if top > 0 else counts.astype(np.float32)


def distribution_from_sequence(path) -> ParameterDistribution:
    """The frames of a flame_params.json (or its sequence folder) as a distribution."""
    from .sequence import load_sequence

    seq = load_sequence(path)
    return ParameterDistribution(seq.expression, seq.pose)
