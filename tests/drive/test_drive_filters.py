"""The One Euro filter against its defining recurrence, written out here one scalar at a time."""
import math

import numpy as np
import pytest

from imavatar.drive.filters import OneEuroFilter, OneEuroParams, one_euro_step, smoothing_factor
from imavatar.errors import ImavatarError


def recurrence(xs, ts, min_cutoff, beta, d_cutoff):
    """Casiez et al. 2012 for one scalar signal, the slow way."""
    def alpha(T, f):
        tau = 1.0 / (2 * math.pi * f)
        return 1.0 / (1.0 + tau / T)

    y, dy, out = xs[0], 0.0, [xs[0]]
    for i in range(1, len(xs)):
        T = ts[i] - ts[i - 1]
        dx = (xs[i] - y) / T
        a_d = alpha(T, d_cutoff)
        dy = a_d * dx + (1 - a_d) * dy
        a = alpha(T, min_cutoff + beta * abs(dy))
        y = a * xs[i] + (1 - a) * y
        out.append(y)
    return np.array(out)


def test_filter_follows_the_recurrence_on_every_component():
    rng = np.random.default_rng(0)
    ts = np.cumsum(rng.uniform(0.02, 0.06, 80))  # uneven frame times
    xs = np.stack([np.sin(3 * ts) + rng.normal(0, 0.1, len(ts)), np.where(ts > 1.5, 2.0, 0.0)], 1)  # [T, 2]
    params = OneEuroParams(min_cutoff=1.2, beta=0.7, d_cutoff=1.5)
    f = OneEuroFilter(params)
    ours = np.stack([f(x, t) for x, t in zip(xs, ts)])
    for d in range(2):
        np.testing.assert_allclose(ours[:, d], recurrence(xs[:, d], ts, 1.2, 0.7, 1.5), rtol=1e-12, atol=1e-12)


def test_without_beta_it_is_exponential_smoothing_and_a_constant_passes():
    a = smoothing_factor(0.04, 2.0)
    assert a == pytest.approx(1 / (1 + 1 / (2 * math.pi * 2.0) / 0.04))
    y, state = one_euro_step(None, np.array([1.0]), 0.0, OneEuroParams(beta=0.0, min_cutoff=2.0))
    assert y[0] == 1.0  # the first sample passes unchanged
    y, state = one_euro_step(state, np.array([3.0]), 0.04, OneEuroParams(beta=0.0, min_cutoff=2.0))
    assert y[0] == pytest.approx(a * 3.0 + (1 - a) * 1.0)
    f = OneEuroFilter()
    assert all(f(np.full(3, 0.25), 0.04 * i)[0] == 0.25 for i in range(10))


def test_bad_times_and_parameters_are_refused():
    f = OneEuroFilter()
    f(np.zeros(2), 1.0)
    with pytest.raises(ImavatarError, match="times must increase"):
        f(np.zeros(2), 1.0)
    with pytest.raises(ImavatarError, match="min_cutoff"):
        OneEuroFilter(OneEuroParams(min_cutoff=0.0))
