"""The subject-surface ceiling (an avatar whose canonical sdf is a synthetic subject's own surface) and
the detail fit (how much of that surface an avatar's canonical sdf learned)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from imavatar.cli import main
from imavatar.data.locate import open_split
from imavatar.data.synth import SynthConfig, generate
from imavatar.errors import ImavatarError
from imavatar.eval.ceiling import LAYER_SETS, layer_ceilings, with_subject_surface
from imavatar.eval.detail_fit import detail_fit, detailed_subject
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


def _tiny_run(tmp_path: Path, subject: str, detail: str) -> tuple[Path, Path]:
    """A 24 px synthetic dataset of the subject at that detail and a checkpoint trained on it for two steps
    (template sdf start with parts) -> (data folder, checkpoint)."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "train"))
    from test_trainer import tiny_config

    from imavatar.train.trainer import Trainer

    data = tmp_path / "data"
    generate(data, resolve_subject(subject), SynthConfig(resolution=24, train_frames=2, test_frames=1, detail=detail),
             progress=False)
    cfg = tiny_config(init="template", resolution=24, rays=64, template_sdf_resolution=24, template_sdf_parts=True,
                      init_deformation_steps=0, lr_warmup=0)
    Trainer(data, tmp_path / "run", cfg, progress=False).run(iters=2)
    return data, tmp_path / "run" / "ckpt.pt"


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


@pytest.mark.slow  # the subject meshes its parts in ~10 s
def test_a_volume_subjects_ceiling_has_its_hair_and_torso():
    from imavatar.morphable.volume import VolumeSubject

    spec = resolve_subject("builtin:7")
    subject = VolumeSubject(spec).float()  # a bob, a beard, the torso
    trained = _trained(spec, 48)
    ceiling = with_subject_surface(trained, subject).avatar.geometry
    with torch.no_grad():
        v = subject.canonical_mesh()
        used = np.unique(subject.faces.numpy())
        parts = v[used[used >= subject.n_head]]  # the hair's and torso's surface
        eps = 1e-3
        offsets = torch.eye(3) * eps  # the solids' gradient by central differences: their outward normal
        grad = torch.stack([(subject.solids_sdf(parts + o) - subject.solids_sdf(parts - o)) / (2 * eps)
                            for o in offsets], -1)
        normals = grad / grad.norm(dim=-1, keepdim=True).clamp_min(1e-9)
        cell = float(((ceiling.prior.hi - ceiling.prior.lo) / (ceiling.prior.resolution - 1)).max())
        on = ceiling.sdf(parts)
        out, inside = ceiling.sdf(parts + 2 * cell * normals), ceiling.sdf(parts - 2 * cell * normals)
        template = trained.avatar.geometry.sdf(parts)
    # the hair and torso lie on the ceiling's surface (a cell at 48^3 is ~2.7 cm, scaled units ~0.05), with
    # outside beyond them and inside beneath; the template start has no hair or torso there
    assert float(on.abs().median()) < 0.15 * cell and float(on.abs().median()) < 0.1 * float(template.abs().median())
    assert float((out > 0).float().mean()) > 0.97 and float((inside < 0).float().mean()) > 0.97
    lo, hi = ceiling.prior.lo, ceiling.prior.hi  # the main grid's box holds the whole subject
    assert bool(((v >= lo) & (v <= hi)).all())


def test_a_subject_with_some_layers_carries_just_those_and_with_none_is_its_base_head():
    subject = DetailedHead(resolve_subject("builtin:0")).float()
    parts = {name: subject.with_layers(LAYER_SETS[name]).offsets for name in ("identity", "relief+hair", "none")}
    assert torch.equal(subject.with_layers(LAYER_SETS["all"]).offsets, subject.offsets)
    assert torch.allclose(parts["identity"] + parts["relief+hair"], subject.offsets, atol=1e-7)
    assert float(parts["identity"].abs().max()) > 0 and float(parts["relief+hair"].abs().max()) > 0
    assert not torch.equal(parts["identity"], subject.offsets)  # the layers are not all the identity
    with torch.no_grad():
        assert torch.equal(subject.with_layers(()).canonical_mesh(), subject.base.canonical_mesh())
    assert float(subject.offsets.abs().max()) > 0  # the copy leaves the subject alone
    with pytest.raises(ImavatarError, match=r"detail layers: unknown \['wrinkles'\]"):
        subject.with_layers(("wrinkles",))


def test_the_ceiling_by_layer_bakes_just_those_layers():
    spec = resolve_subject("builtin:0")
    subject = DetailedHead(spec).float()
    trained = _trained(spec, 48)
    partial = layer_ceilings(trained, subject, ("identity", "none"))
    assert list(partial) == ["identity", "none"]
    with torch.no_grad():
        v = subject.with_layers(LAYER_SETS["identity"]).canonical_mesh()
        x = v[subject.with_layers(LAYER_SETS["identity"]).offsets.norm(dim=-1) > 0.004]  # identity over 1 mm
        own, base = partial["identity"].avatar.geometry.sdf(x), partial["none"].avatar.geometry.sdf(x)
    # the identity's vertices lie on its own ceiling's surface, not on the base head's
    assert len(x) > 100 and float(own.abs().median()) < 0.2 * float(base.abs().median())


def test_an_avatar_without_a_template_sdf_has_no_ceiling():
    spec = resolve_subject("builtin:0")
    with pytest.raises(ImavatarError, match="needs an avatar with a template sdf start"):
        with_subject_surface(_trained(spec, 0), DetailedHead(spec).float())


def test_the_detail_fit_scores_the_template_start_at_the_truth_and_the_subjects_surface_near_it():
    spec = resolve_subject("builtin:0")
    subject = DetailedHead(spec).float()
    trained = _trained(spec, 64)
    fit = detail_fit(trained.avatar, subject)
    start = fit["template_start"]["identity"]
    assert fit["vertices"] > 1000 and 0.3 < fit["truth_rms_mm"] < 3.0
    # the template knows nothing of the subject: its error is the truth's size, uncorrelated
    assert start["rms_error_mm"] == pytest.approx(fit["truth_rms_mm"], rel=0.1) and abs(start["correlation"]) < 0.2
    # a residual of +0.01 (scaled units) moves the surface 2.5 mm inwards, everywhere alike
    assert fit["identity"]["rms_error_mm"] > 2.0 and fit["identity"]["correlation"] == pytest.approx(
        start["correlation"], abs=1e-3)
    own = detail_fit(with_subject_surface(trained, subject).avatar, subject)
    # the subject's own surface on the grids: the heights, outwards (measured correlation 0.97-0.98, slope 0.91,
    # rms error 0.17-0.20 mm against the truth's 0.81)
    for layers in ("identity", "all_detail"):
        assert own[layers]["correlation"] > 0.9 and own[layers]["slope"] == pytest.approx(1.0, abs=0.2)
        assert own[layers]["rms_error_mm"] < 0.35 * fit["truth_rms_mm"]
    # and its slopes: the subject's own normals, where the template's miss the detail (measured 2.1 against 7.9 deg at 64^3)
    assert own["normal_error_deg"] < 0.4 * fit["template_start"]["normal_error_deg"]


def test_the_detail_fit_needs_an_sdf_of_the_subjects_own_head():
    subject = DetailedHead(resolve_subject("builtin:0")).float()
    assert detail_fit(_trained(resolve_subject("builtin:1"), 24).avatar, subject) is None


def test_a_synthetic_split_names_its_detailed_subject(tmp_path, tiny_dataset):
    spec = resolve_subject("builtin:0")
    generate(tmp_path, spec, SynthConfig(resolution=24, train_frames=1, test_frames=1, detail="full"), progress=False)
    subject = detailed_subject(open_split(tmp_path, "test"))
    assert torch.equal(subject.offsets, DetailedHead(spec).float().offsets)  # the recorded seed is the subject's
    assert detailed_subject(open_split(tiny_dataset, "test")) is None  # --detail none


def test_a_ceiling_asked_of_a_head_is_one_line(tiny_dataset, tmp_path, capsys):
    assert main(["eval", "builtin:0", "--data", str(tiny_dataset), "--out", str(tmp_path / "m.json"),
                 "--ceiling", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--ceiling: builtin:0 is a head" in err and len(err.splitlines()) == 1


@pytest.mark.gl
@pytest.mark.slow
def test_eval_of_a_checkpoint_on_detailed_data_reports_the_detail_fit_and_the_ceiling(tmp_path, capsys):
    import json

    data, ckpt = _tiny_run(tmp_path, "builtin:0", "full")
    out = tmp_path / "m.json"
    assert main(["eval", str(ckpt), "--data", str(data), "--out", str(out), "--ceiling",
                 "--ceiling-layers", "--mesh-res", "24", "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "identity offsets" in printed and "ceiling" in printed and "its base head" in printed
    metrics = json.loads(out.read_text())
    assert metrics["detail_fit"]["identity"]["rms_error_mm"] > 0 and "template_start" in metrics["detail_fit"]
    assert metrics["ceiling"]["normal_error_deg"] is not None
    assert set(metrics["ceiling_layers"]) == {"identity", "relief+hair", "none"}
    assert all(row["normal_error_deg"] is not None for row in metrics["ceiling_layers"].values())
    text = out.with_suffix(".md").read_text()
    assert "the subject's own detail" in text and "ceiling by layer" in text


def test_ceiling_layers_without_the_ceiling_is_one_line(tiny_dataset, tmp_path, capsys):
    assert main(["eval", "builtin:0", "--data", str(tiny_dataset), "--out", str(tmp_path / "m.json"),
                 "--ceiling-layers", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--ceiling-layers: add --ceiling" in err and len(err.splitlines()) == 1


@pytest.mark.gl
@pytest.mark.slow
def test_eval_of_a_checkpoint_on_volume_data_reports_the_silhouettes_ceiling(tmp_path, capsys):
    import json

    data, ckpt = _tiny_run(tmp_path, "builtin:7", "volume")
    args = ["eval", str(ckpt), "--data", str(data), "--mesh-res", "24", "--quiet"]
    assert main([*args, "--out", str(tmp_path / "layers.json"), "--ceiling", "--ceiling-layers"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--ceiling-layers needs --detail full data" in err and len(err.splitlines()) == 1
    out = tmp_path / "m.json"
    assert main([*args, "--out", str(out), "--ceiling"]) == 0
    assert "silhouette IoU" in capsys.readouterr().out
    metrics = json.loads(out.read_text())
    assert "detail_fit" not in metrics  # heights on a head: not a volume subject's
    c = metrics["ceiling"]
    # the subject's own hair and torso on two training steps' deformation: the silhouette far above the barely
    # trained avatar's (measured 0.954 against 0.329 at 24 px)
    assert c["silhouette_iou"] > 0.9 and c["silhouette_iou"] > metrics["silhouette_iou"] + 0.1

