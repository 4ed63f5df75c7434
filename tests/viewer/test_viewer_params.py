import numpy as np
import pytest

from imavatar.errors import ImavatarError
from imavatar.morphable import JOINT_NAMES
from viewer.params import (AvatarState, PARAM_NAMES, apply_sets, parse_sets, slider_range, state_from_entry,
                           valid_names_text)


def test_names_map_to_the_pose_vector():
    s = AvatarState()
    s.set("jaw_pitch", 0.35)
    s.set("neck_yaw", -0.4)
    s.set("eyes_roll", 0.1)
    s.set("expr49", 2.0)
    jaw, neck = 3 * JOINT_NAMES.index("jaw"), 3 * JOINT_NAMES.index("neck")
    assert s.pose[jaw] == pytest.approx(0.35) and s.pose[neck + 1] == pytest.approx(-0.4)
    assert s.pose[3 * JOINT_NAMES.index("eye_l") + 2] == s.pose[3 * JOINT_NAMES.index("eye_r") + 2] == pytest.approx(0.1)
    assert s.expression[49] == 2.0
    assert s.get("jaw_pitch") == pytest.approx(0.35)
    assert np.count_nonzero(s.pose) == 4 and np.count_nonzero(s.expression) == 1


def test_parse_sets_and_keys():
    sets = parse_sets(["expr0=2.5", "jaw_pitch = 0.35"])
    assert sets == [("expr0", 2.5), ("jaw_pitch", 0.35)]
    a, b = apply_sets(AvatarState(), sets), apply_sets(AvatarState(), sets)
    assert a.key() == b.key() and a.key() != AvatarState().key()


@pytest.mark.parametrize("item, fragment", [
    ("expr50=1", "unknown parameter 'expr50'"),
    ("smile=1", "unknown parameter 'smile'"),
    ("jaw_pitch", "expected NAME=VALUE"),
    ("jaw_pitch=wide", "'wide' is not a number"),
    ("jaw_pitch=nan", "must be finite"),
])
def test_bad_sets_name_the_problem_and_list_valid_names(item, fragment):
    with pytest.raises(ImavatarError) as err:
        parse_sets([item])
    msg = str(err.value)
    assert fragment in msg and "\n" not in msg
    if "unknown" in fragment or "NAME=VALUE" in fragment:
        assert "expr0..expr49" in msg and "jaw_pitch" in msg and "neck_yaw" in msg


def test_valid_names_cover_every_parameter():
    text = valid_names_text()
    assert all(n in text for n in PARAM_NAMES if not n.startswith("expr"))


def test_script_entries():
    base = apply_sets(AvatarState(), [("expr1", 1.0)])
    s = state_from_entry({"expr0": 2, "jaw_pitch": 0.2, "camera": [0, 0, 4]}, base, "s.json: state 0")
    assert s.get("expr0") == 2 and s.get("expr1") == 1 and s.get("jaw_pitch") == pytest.approx(0.2)
    full = state_from_entry({"pose": [0.0] * 15, "expression": [0.5] * 50}, base, "w")
    assert np.all(full.expression == 0.5)
    for bad, frag in [({"expression": [1, 2]}, "'expression' must be a list of 50"),
                      ({"jaw_pitch": "x"}, "must be a finite number"),
                      ({"wink": 1}, "unknown parameter 'wink'")]:
        with pytest.raises(ImavatarError, match=frag):
            state_from_entry(bad, base, "s.json: state 3")


def test_slider_range_goes_well_beyond_training():
    lo, hi = slider_range("expr0", (-1.0, 1.0))
    assert lo <= -4 and hi >= 4  # default range wins when training is narrow
    lo, hi = slider_range("expr0", (-3.0, 5.0))
    assert lo == pytest.approx(1 - 8) and hi == pytest.approx(1 + 8)  # twice the training half-width
    lo, hi = slider_range("jaw_pitch", None)
    assert lo < 0 < 0.5 < hi


def test_builtin_heads_label_their_expression_sliders():
    from imavatar.morphable import EXPRESSION_NAMES
    from viewer.params import EXPR_NAMES, expression_labels
    from viewer.source import GroundTruthSource

    labels = expression_labels("builtin:3")
    assert len(labels) == 50 and labels[0] == f"expr0 {EXPRESSION_NAMES[0]}"
    assert expression_labels("flame:generic_model.pkl") == EXPR_NAMES  # FLAME's PCA has no names
    from imavatar.morphable.subject import resolve_subject
    assert GroundTruthSource(resolve_subject("builtin:0")).expression_labels == labels
