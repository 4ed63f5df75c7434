"""The One Euro filter (Casiez, Roussel and Vogel, CHI 2012): a first-order low-pass filter whose
cutoff rises with the speed of the signal, so a still face does not jitter and a fast one does not lag.

For samples x_i at times t_i (T_i = t_i - t_{i-1}), on every component separately:
    alpha(T, f)  = r / (r + 1),  r = 2 pi f T           (exponential smoothing factor of cutoff f)
    dx_i         = (x_i - y_{i-1}) / T_i                 (speed, from the previous output)
    dy_i         = alpha(T_i, d_cutoff) dx_i + (1 - alpha) dy_{i-1}
    f_i          = min_cutoff + beta |dy_i|
    y_i          = alpha(T_i, f_i) x_i + (1 - alpha) y_{i-1}
with y_0 = x_0 and dy_0 = 0.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import ImavatarError


@dataclass(frozen=True)
class OneEuroParams:
    min_cutoff: float = 1.5
    """smoothing: cutoff frequency (Hz) of a still face; lower is steadier and lags more"""
    beta: float = 0.3
    """smoothing: how fast the cutoff rises with the speed of a parameter (Hz per unit per second)"""
    d_cutoff: float = 1.0  # Hz: the cutoff of the speed estimate

    def check(self) -> "OneEuroParams":
        if not (self.min_cutoff > 0 and self.d_cutoff > 0 and self.beta >= 0):
            raise ImavatarError(f"One Euro filter: min_cutoff and d_cutoff must be > 0 and beta >= 0, got {self}")
        return self


@dataclass(frozen=True)
class OneEuroState:
    y: np.ndarray  # [D] the last output
    dy: np.ndarray  # [D] the last filtered speed
    t: float  # time of the last sample, seconds


def smoothing_factor(dt: float, cutoff: np.ndarray | float) -> np.ndarray:
    """alpha of exponential smoothing y = alpha x + (1 - alpha) y_prev for a cutoff frequency (Hz)."""
    r = 2 * math.pi * np.asarray(cutoff, dtype=np.float64) * dt
    return r / (r + 1)


def one_euro_step(state: OneEuroState | None, x: np.ndarray, t: float,
                  params: OneEuroParams) -> tuple[np.ndarray, OneEuroState]:
    """One sample x [D] at time t (seconds) -> (filtered [D], the new state). state None: the first sample."""
    x = np.asarray(x, dtype=np.float64)
    if state is None:
        return x.copy(), OneEuroState(x.copy(), np.zeros_like(x), float(t))
    dt = float(t) - state.t
    if not dt > 0:
        raise ImavatarError(f"One Euro filter: sample times must increase, got {state.t} then {t}")
    dx = (x - state.y) / dt
    a_d = smoothing_factor(dt, params.d_cutoff)
    dy = a_d * dx + (1 - a_d) * state.dy
    a = smoothing_factor(dt, params.min_cutoff + params.beta * np.abs(dy))
    y = a * x + (1 - a) * state.y
    return y, OneEuroState(y, dy, float(t))


class OneEuroFilter:
    """one_euro_step with its state kept: filter(x, t) -> y."""

    def __init__(self, params: OneEuroParams | None = None):
        self.params = (params or OneEuroParams()).check()
        self.state: OneEuroState | None = None

    def __call__(self, x: np.ndarray, t: float) -> np.ndarray:
        y, self.state = one_euro_step(self.state, x, t, self.params)
        return y

    def reset(self) -> None:
        self.state = None
