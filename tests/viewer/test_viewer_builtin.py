"""The mesh view of the built-in head's ground-truth avatar: a slider changes the image
where the face should move (located with the head's own 68 landmarks) and nowhere else."""
import numpy as np
import pytest
import torch

from imavatar.data.camera import project
from imavatar.morphable import MorphableHead
from viewer.camera import OrbitCamera, framing_focal
from viewer.headless import HeadlessViewer
from viewer.params import AvatarState, apply_sets
from viewer.source import GroundTruthSource

pytestmark = pytest.mark.gl

S = 160
MOUTH = slice(48, 68)  # the 68-point convention: 48..67 outline the lips
NOSE_TIP, BROWS = 30, slice(17, 27)


@pytest.fixture(scope="module")
def builtin():
    from imavatar.morphable.subject import resolve_subject

    spec = resolve_subject("builtin:0")
    return spec, GroundTruthSource(spec, name="builtin:0")


def _landmarks_px(spec, source, state, camera) -> np.ndarray:
    head = MorphableHead(spec)
    verts = torch.as_tensor(source.posed_vertices(state.expression, state.pose))[None]
    lmk = head.landmarks(verts)
    view = camera.view((S, S))
    return project(lmk.double(), torch.as_tensor(view.world_mat)[None], torch.as_tensor(view.K())[None])[0].numpy()


@pytest.mark.parametrize("change", [{"expr0": 2.5}, {"jaw_pitch": 0.35}])
def test_sliders_move_the_mouth_and_chin_only(gl_ctx, builtin, change):
    spec, source = builtin
    camera = OrbitCamera(focal=framing_focal(source.mesh().vertices))
    hv = HeadlessViewer(source, (S, S), ctx=gl_ctx)
    neutral, moved = AvatarState(), apply_sets(AvatarState(), list(change.items()))
    a, b = hv.render(neutral, camera), hv.render(moved, camera)
    diff = np.any(np.abs(a.astype(int) - b.astype(int)) > 2, -1)
    assert diff.sum() > 40
    rows, cols = np.nonzero(diff)
    lmk = np.concatenate([_landmarks_px(spec, source, s, camera) for s in (neutral, moved)])
    mouth = np.concatenate([lmk[:68][MOUTH], lmk[68:][MOUTH]])
    brow_row = lmk[:68][BROWS, 1].max()
    assert rows.min() > brow_row  # brows, eyes' tops and forehead untouched
    if "expr0" in change:  # a smile: the lips and the cheeks beside them (half a mouth width)
        (u0, v0), (u1, v1) = mouth.min(0), mouth.max(0)
        m = 0.5 * (u1 - u0)
        inside = (cols >= u0 - m) & (cols <= u1 + m) & (rows >= v0 - m) & (rows <= v1 + m)
        assert inside.mean() > 0.9
    else:  # the jaw opens: below the nose tip
        assert np.mean(rows > lmk[NOSE_TIP, 1]) > 0.95
