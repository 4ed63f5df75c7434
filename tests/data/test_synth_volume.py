"""`imavatar synth --detail volume`: hair, beard and torso beyond the head, with their true classes."""
from __future__ import annotations

import json

import numpy as np
import pytest

from imavatar.data import semantics as sem
from imavatar.data.dataset import FrameDataset
from imavatar.data.format import read_sequence
from imavatar.data.synth import SynthConfig, generate
from imavatar.morphable.builtin import build_builtin_head

pytestmark = [pytest.mark.gl, pytest.mark.slow]


@pytest.fixture(scope="module")
def volume_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("volume")
    generate(out, build_builtin_head(7), SynthConfig(resolution=48, train_frames=2, test_frames=1, detail="volume"),
             progress=False)
    return out


def test_volume_frames_show_hair_and_clothing_with_their_classes(volume_dir):
    seq = read_sequence(volume_dir / "train", check_images="full")
    meta = json.loads((volume_dir / "train" / "flame_params.json").read_text())["synthetic"]["detail"]
    assert meta["level"] == "volume" and meta["hair_style"] in ("bob", "bun", "long")
    item = FrameDataset(seq, progress=False)[0]
    classes = item["semantic"].numpy()
    np.testing.assert_array_equal(classes != sem.BACKGROUND, item["mask"].numpy())  # labels cover the silhouette
    share = sem.class_fractions(classes)
    assert share["hair"] > 0.15 and share["cloth"] > 0.15 and share["skin"] > 0.05 and share["eyes"] > 0
    # the torso fills the bottom rows (shoulders in the frame), the hair lies above the skin
    assert (classes[-1] == sem.CLOTH).mean() > 0.5
    rows = np.nonzero(classes == sem.HAIR)[0].min(), np.nonzero(classes == sem.SKIN)[0].min()
    assert rows[0] < rows[1]
    # the GT mesh of the test split is the visible surface of every part
    assert (volume_dir / "test" / "mesh" / "1.ply").is_file()


def test_a_volume_split_names_its_subject_for_the_ceiling_only(volume_dir):
    import torch

    from imavatar.data.locate import open_split
    from imavatar.eval.detail_fit import detailed_subject
    from imavatar.morphable.volume import VolumeSubject

    split = open_split(volume_dir, "test")
    assert detailed_subject(split) is None  # the detail fit compares heights on a head: not a volume's
    subject = detailed_subject(split, ("full", "volume"))
    assert isinstance(subject, VolumeSubject)
    own = VolumeSubject(build_builtin_head(7)).float()  # the recorded seed rebuilds the rendered subject
    assert torch.equal(subject.faces, own.faces) and torch.equal(subject.hair_rest, own.hair_rest)
