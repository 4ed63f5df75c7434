import math

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from imavatar.errors import ImavatarError
from imavatar.morphable import MorphableHead, lbs as L, parse_expression, parse_pose


def test_rodrigues_matches_scipy():
    rv = torch.randn(20, 3, dtype=torch.float64)
    ref = torch.from_numpy(Rotation.from_rotvec(rv.numpy()).as_matrix())
    assert torch.allclose(L.batch_rodrigues(rv), ref, atol=1e-10)
    assert torch.allclose(L.batch_rodrigues(torch.zeros(1, 3)), torch.eye(3)[None])


def test_zero_pose_and_expression_give_template(toy_spec):
    head = MorphableHead(toy_spec)
    out = head(*head.zeros(2))
    assert torch.allclose(out.vertices, head.v_template.expand(2, -1, -1), atol=1e-6)
    assert torch.allclose(out.joints[0], head.j_regressor @ head.v_template, atol=1e-6)
    assert out.landmarks.shape == (2, 68, 3)


def test_rigid_chain_against_direct_formula(toy_spec):
    head = MorphableHead(toy_spec).double()
    expr, pose = head.zeros(1)
    pose[0, 3:6] = torch.tensor([0.1, 0.4, -0.2])  # neck only
    out = head(expr, pose)
    J = head.j_regressor @ head.v_template
    R = L.batch_rodrigues(pose[0, 3:6])
    # with the global joint at rest, neck-skinned points rotate about the neck joint
    expect = (head.v_template - J[1]) @ R.T + J[1]
    moved = L.skin_points(head.v_template[None], torch.eye(5, dtype=torch.float64)[[1]].expand(
        head.v_template.shape[0], -1), out.transforms)
    assert torch.allclose(moved[0], expect, atol=1e-10)


def test_gradcheck_through_lbs(toy_spec):
    head = MorphableHead(toy_spec).double()
    expr = (0.5 * torch.randn(1, 50, dtype=torch.float64)).requires_grad_()
    pose = (0.3 * torch.randn(1, 15, dtype=torch.float64)).requires_grad_()
    f = lambda e, p: head(e, p).vertices[:, :10]  # noqa: E731
    assert torch.autograd.gradcheck(f, (expr, pose), eps=1e-6, atol=1e-6)


def test_float32_and_float64_agree(toy_spec):
    head = MorphableHead(toy_spec)
    expr, pose = torch.randn(3, 50), 0.3 * torch.randn(3, 15)
    v32 = head(expr, pose).vertices
    v64 = head.double()(expr.double(), pose.double()).vertices
    assert torch.allclose(v32.double(), v64, atol=1e-5)


def test_morph_points_identity_at_canonical(toy_spec):
    head = MorphableHead(toy_spec)
    T, feat = head.deformation_transforms(*head.canonical_condition(1))
    assert torch.allclose(T, torch.eye(4).expand_as(T), atol=1e-5)
    assert feat.abs().max() < 1e-6
    xc = head.canonical_mesh()[None]
    V = xc.shape[1]
    xd = L.morph_points(xc, head.expr_dirs[None], head.pose_dirs[None], head.weights[None],
                        torch.zeros(1, 50), feat, T)
    assert torch.allclose(xd, xc, atol=1e-5)


def test_morph_points_one_hot_weights_match_flame(toy_spec):
    """With one-hot skinning weights, Eq. 5 from the canonical pose equals FLAME at the target pose."""
    toy_spec.weights = np.eye(5, dtype=np.float32)[np.arange(toy_spec.num_vertices) % 2 + 1]  # neck/jaw
    toy_spec.expr_dirs[:] = 0
    toy_spec.pose_dirs[:] = 0
    head = MorphableHead(toy_spec).double()
    expr, pose = head.zeros(1)
    pose[0, 3:6] = torch.tensor([0.2, -0.3, 0.1])
    pose[0, 6:9] = torch.tensor([0.45, 0.05, 0.0])
    T, feat = head.deformation_transforms(expr, pose)
    xd = L.morph_points(head.canonical_mesh()[None], head.expr_dirs[None], head.pose_dirs[None],
                        head.weights[None], expr, feat, T)
    assert torch.allclose(xd, head(expr, pose).vertices, atol=1e-9)


def test_inverse_bone_transforms_undo_rigid_motion(toy_spec):
    head = MorphableHead(toy_spec)
    expr, pose = head.zeros(1)
    pose[0, 3:6] = torch.tensor([0.0, 0.5, 0.0])
    T, _ = head.deformation_transforms(expr, pose)
    inv = head.inverse_bone_transforms(expr, pose)
    assert inv.shape == (1, 3, 4, 4)
    assert torch.allclose(inv[0, 1] @ T[0, 1], torch.eye(4), atol=1e-5)


def test_bad_parameters_raise_clear_errors(toy_spec):
    head = MorphableHead(toy_spec)
    bad = [(torch.zeros(1, 49), torch.zeros(1, 15), "expression"),
           (torch.zeros(1, 50), torch.zeros(1, 12), "pose"),
           (torch.full((1, 50), math.nan), torch.zeros(1, 15), "NaN"),
           (torch.zeros(1, 50), torch.full((1, 15), math.inf), "NaN or inf")]
    for e, p, msg in bad:
        with pytest.raises(ImavatarError, match=msg):
            head(e, p)


def test_parse_cli_parameters():
    assert parse_expression(["0=2.5", "3=-1"])[[0, 3]].tolist() == [2.5, -1]
    pose = parse_pose(["jaw=0.3,0,0", "neck=0,0.2,0"])
    assert pose[6] == pytest.approx(0.3) and pose[4] == pytest.approx(0.2)
    for bad in (["50=1"], ["x=1"], ["0=abc"], ["0=nan"]):
        with pytest.raises(ImavatarError, match="--expression"):
            parse_expression(bad)
    for bad in (["nose=0,0,0"], ["jaw=0,0"], ["jaw"]):
        with pytest.raises(ImavatarError, match="--pose"):
            parse_pose(bad)


def test_spec_validation_names_the_field(toy_spec):
    arrays = toy_spec.to_arrays()
    from imavatar.morphable import HeadSpec
    broken = dict(arrays, expr_dirs=arrays["expr_dirs"][:, :49])
    with pytest.raises(ImavatarError, match="expr_dirs"):
        HeadSpec.from_arrays(broken)
    w = arrays["weights"].copy()
    w[0] = 0.5
    with pytest.raises(ImavatarError, match="weights"):
        HeadSpec.from_arrays(dict(arrays, weights=w))


def test_the_skinning_math_loads_without_the_built_in_heads_mesh_tools():
    import subprocess
    import sys

    code = ("import sys, imavatar.morphable.lbs, imavatar.morphable.head; "
            "assert 'skimage' not in sys.modules, 'scikit-image was imported'; "
            "from imavatar.morphable import EXPRESSION_NAMES; assert len(EXPRESSION_NAMES) == 50")
    subprocess.run([sys.executable, "-c", code], check=True)
