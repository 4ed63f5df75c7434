import numpy as np
import pytest

from imavatar.morphable import HeadSpec


def make_toy_spec(V: int = 120, seed: int = 0) -> HeadSpec:
    """A small random head: points on a sphere, smooth-ish random fields, FLAME's structure."""
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(V, 3))
    v = 0.08 * v / np.linalg.norm(v, axis=1, keepdims=True)
    logits = rng.normal(size=(V, 5)) * 2
    w = np.exp(logits) / np.exp(logits).sum(1, keepdims=True)
    jr = rng.random((5, V))
    jr /= jr.sum(1, keepdims=True)
    F = 2 * V
    return HeadSpec(
        v_template=v.astype(np.float32), faces=rng.integers(0, V, (F, 3)),
        expr_dirs=(rng.normal(size=(V, 50, 3)) * 2e-3).astype(np.float32),
        pose_dirs=(rng.normal(size=(V, 36, 3)) * 2e-3).astype(np.float32),
        weights=w.astype(np.float32), j_regressor=jr.astype(np.float32),
        lmk_faces=rng.integers(0, F, 68), lmk_bary=np.full((68, 3), 1 / 3, dtype=np.float32), name="toy")


@pytest.fixture
def toy_spec() -> HeadSpec:
    return make_toy_spec()
