"""Dense correspondences: the package's table of face-mesh points on the built-in topology, the
landmark model's dense points against the full head, and a fit to synthetic dense points that
recovers a known shape better than the 68 points alone."""
import numpy as np
import pytest
import torch

from imavatar.errors import ImavatarError
from imavatar.morphable.builtin import shape_space
from imavatar.morphable.head import MorphableHead
from imavatar.morphable.subject import resolve_subject
from imavatar.preprocess.dense import DenseTable, check_table, dense_table, fits_topology
from imavatar.preprocess.tracking import LandmarkModel, fit_landmarks
from test_preprocess_shape import S, observed_landmarks


def test_table_loads_and_is_on_the_builtin_topology():
    t = dense_table()
    assert t.index.shape == t.weight.shape and len(t.point) == t.index.shape[0] == 468
    np.testing.assert_allclose(t.weight.sum(1), 1, atol=1e-6)
    assert fits_topology(t, resolve_subject("builtin:0").num_vertices)
    assert not fits_topology(t, resolve_subject("builtin:1000").num_vertices)  # its own mesh
    r = t.reliability()
    assert r.shape == (468,) and np.isclose(r.mean(), 1) and (r > 0).all()
    assert t.observe(np.zeros((2, 478, 2))).shape == (2, 468, 2)
    with pytest.raises(ImavatarError, match="478"):
        t.observe(np.zeros((2, 68, 2)))


def test_bad_table_is_refused():
    t = dense_table()
    bad = DenseTable(t.point, t.index, t.weight * 2, t.rms_px, t.subject_rms_px, t.vertices)
    with pytest.raises(ImavatarError, match="sum"):
        check_table(bad, "bad.npz")


def test_dense_points_match_the_full_head():
    head = MorphableHead(resolve_subject("builtin:0")).float()
    t = dense_table()
    model = LandmarkModel(head, dense=(t.index[:20], t.weight[:20]))
    g = torch.Generator().manual_seed(0)
    e, p = 0.5 * torch.randn(2, 50, generator=g), 0.1 * torch.randn(2, 15, generator=g)
    with torch.no_grad():
        full = head(e, p).vertices
        out = model(e, p)
    ref = torch.einsum("bjnd,jn->bjd", full[:, torch.from_numpy(t.index[:20])], torch.from_numpy(t.weight[:20]).float())
    assert out.shape == (2, model.count + 20, 3)
    torch.testing.assert_close(out[:, model.count:], ref, atol=1e-5, rtol=0)
    with pytest.raises(ImavatarError, match="dense points"):
        LandmarkModel(head, dense=(t.index[:3] + 10 ** 6, t.weight[:3]))


def test_dense_points_recover_a_shape_better_than_68(small_identity_space):
    """Registered subject 4 in the small space, 16 frames of strong expressions, 0.3 px noise on
    every point. Measured: template 0.34 mm from the truth with the 68 (+2) points, 0.16 mm with the
    468 dense points too (mean head 1.93 mm). Tolerance: the dense fit at most 0.7x the 68-point one."""
    space = small_identity_space()
    truth_head = shape_space.registered_head(4)
    beta = space.fit(truth_head.v_template).astype(np.float32)
    head = MorphableHead(space.head).float()
    t = dense_table()
    model, m68 = LandmarkModel(head, space.shape_dirs, (t.index, t.weight)), LandmarkModel(head, space.shape_dirs)
    obs, K = observed_landmarks(head, model, beta)
    sparse, dense = obs[:, :model.count], obs[:, model.count:]
    err = lambda b: float(np.linalg.norm(space.shaped(b).v_template - truth_head.v_template, axis=1).mean())  # noqa: E731
    e68 = err(fit_landmarks(m68, sparse, K.numpy(), S, progress=False).shape)
    track = fit_landmarks(model, sparse, K.numpy(), S, progress=False, dense=dense)
    print(f"68 points {1e3 * e68:.2f} mm, dense {1e3 * err(track.shape):.2f} mm")
    assert err(track.shape) < 0.7 * e68
    assert track.dense_error_px.shape == (16,) and track.dense_error_px.mean() < 0.6
    with pytest.raises(ImavatarError, match="dense points must be"):
        fit_landmarks(model, sparse, K.numpy(), S, progress=False, dense=dense[:, :5])
