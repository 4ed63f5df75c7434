"""The subject-surface ceiling: an avatar whose canonical sdf is a synthetic subject's own surface."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from imavatar.errors import ImavatarError
from imavatar.eval.ceiling import with_subject_surface
from imavatar.fields.presets import preset
from imavatar.methods import build_avatar
from imavatar.morphable.detail import DetailedHead
from imavatar.morphable.subject import resolve_subject
from imavatar.render.config import TracerConfig
from imavatar.train.model_io import TrainedAvatar


def _trained(spec, template_sdf: int) -> TrainedAvatar:
    fields = preset("cpu")
    fields.geometry.template_sdf = template_sdf
    fields.geometry.template_sdf_parts = template_sdf > 0
    fields.geometry.template_sdf_gradient = "node"
    fields.geometry.template_sdf_face = 0.5
    torch.manual_seed(0)
    avatar = build_avatar(spec, "cpu", fields=fields)
    with torch.no_grad():  # a residual that is not zero, as after training
        avatar.geometry.layers[-1].bias[0] = 0.01
    return TrainedAvatar(avatar=avatar, method="imavatar", tracer=TracerConfig(), step=0,
                         train_expression=np.zeros((1, 50)), train_pose=np.zeros((1, 15)), coarse_mesh=object(),
                         path=Path("ckpt.pt"), config={}, intrinsics=None)


def test_the_detailed_subjects_canonical_mesh_carries_its_offsets_on_the_canonical_pose():
    spec = resolve_subject("builtin:0")
    subject = DetailedHead(spec).float()
    with torch.no_grad():
        detailed, base = subject.canonical_mesh(), subject.base.canonical_mesh()
    moved = (detailed - base).norm(dim=-1)
    assert torch.allclose(moved, subject.offsets.norm(dim=-1), atol=1e-5)  # rotated, not stretched
    still = subject.base.weights[:, 2] == 0  # off the jaw, the canonical pose rotates nothing
    assert torch.allclose(detailed[still], base[still] + subject.offsets[still], atol=1e-6)
    assert float(moved.max()) > 0.01  # the hair cap: millimetres, in scaled units


def test_the_ceiling_avatar_has_the_subjects_surface_and_no_residual():
    spec = resolve_subject("builtin:0")
    subject = DetailedHead(spec).float()
    trained = _trained(spec, 48)
    ceiling = with_subject_surface(trained, subject)
    with torch.no_grad():
        v = subject.canonical_mesh()
        x = v[subject.offsets.norm(dim=-1) > 0.004]  # detail over 1 mm (scaled units): identity and hair
        own, template = ceiling.avatar.geometry.sdf(x), trained.avatar.geometry.prior(x)
        assert torch.equal(own, ceiling.avatar.geometry.prior(x))  # the residual is off
        assert torch.equal(trained.avatar.geometry.sdf(x), template + 0.01)  # the original is untouched
    # the subject's vertices lie on the ceiling's surface, not on the template's (measured medians
    # 0.00054 against 0.032 scaled units, 2,402 vertices)
    assert len(x) > 1000 and float(own.abs().median()) < 0.2 * float(template.abs().median())
    assert ceiling.coarse_mesh is None and trained.coarse_mesh is not None  # the fast path's seeds are rebuilt
    assert ceiling.avatar.geometry.prior.face_resolution > 0


def test_an_avatar_without_a_template_sdf_has_no_ceiling():
    spec = resolve_subject("builtin:0")
    with pytest.raises(ImavatarError, match="needs an avatar with a template sdf start"):
        with_subject_surface(_trained(spec, 0), DetailedHead(spec).float())
