"""The head behind a dataset: old `builtin:K` datasets load as before, and a dataset that records
builtin:space with its fitted shape_params rebuilds exactly that head."""
import json
import shutil

import numpy as np
import pytest

from imavatar.data.locate import open_split
from imavatar.morphable.builtin import build_builtin_head
from imavatar.morphable.subject import SPACE_SUBJECT
from imavatar.train.trainer import training_subject

pytestmark = pytest.mark.gl


def _recorded_as(tmp_path, tiny_dataset, subject: str, shape_params: np.ndarray):
    root = tmp_path / "data"
    shutil.copytree(tiny_dataset, root)
    path = root / "train" / "flame_params.json"
    meta = json.loads(path.read_text())
    meta["synthetic"]["subject"] = subject
    meta["shape_params"] = shape_params.tolist()
    path.write_text(json.dumps(meta))
    return open_split(root, "train")


def test_an_old_builtin_dataset_loads_its_subject_unchanged(tiny_dataset):
    split = open_split(tiny_dataset, "train")
    assert np.abs(split.sequences[0].shape_params).max() == 0
    spec, name = training_subject(split, None, None)
    assert name == "builtin:0"
    ref = build_builtin_head(0)
    for key in ("v_template", "faces", "expr_dirs", "weights", "j_regressor", "lmk_faces"):
        np.testing.assert_array_equal(getattr(spec, key), getattr(ref, key))


def test_builtin_k_ignores_shape_params(tmp_path, tiny_dataset):
    """builtin:K is a fixed person; shape_params (such as FLAME's in the authors' data) leave it alone."""
    split = _recorded_as(tmp_path, tiny_dataset, "builtin:3", np.full(100, 0.5, np.float32))
    spec, name = training_subject(split, None, None)
    assert name == "builtin:3"
    np.testing.assert_array_equal(spec.v_template, build_builtin_head(3).v_template)


def test_a_builtin_space_dataset_rebuilds_its_fitted_head(tmp_path, tiny_dataset, small_identity_space):
    space = small_identity_space()
    beta = np.zeros(100, np.float32)
    beta[:5] = (1.2, -0.8, 0.5, 0.3, -1.1)
    split = _recorded_as(tmp_path, tiny_dataset, SPACE_SUBJECT, beta)
    spec, name = training_subject(split, None, None)
    assert name == SPACE_SUBJECT
    fitted = space.head.v_template + np.einsum("vsd,s->vd", space.shape_dirs, beta[:space.n_shape])
    np.testing.assert_allclose(spec.v_template, fitted, atol=1e-5)
    assert not np.allclose(spec.v_template, space.head.v_template, atol=1e-3)
