"""The window's application state without a window: sequence playback and overrides,
reset, random expression, output buttons, training histograms and slider ranges."""
from argparse import Namespace

import numpy as np
import pytest
import trimesh
from PIL import Image

from viewer.camera import OrbitCamera
from viewer.distribution import ParameterDistribution, distribution_from_sequence
from viewer.params import AvatarState
from viewer.gpu_renderer import Renderer
from viewer.sequence import Player
from viewer.window import ViewerApp


def _args(tmp_path, sequence=None):
    return Namespace(view="mesh", implicit_channel="rgb", implicit_res=32, implicit_max=0, out_dir=str(tmp_path), size=(96, 64),
                     sequence=sequence, fps=10.0)


@pytest.fixture
def seq_path(tmp_path, make_sequence):
    expr = np.zeros((4, 50))
    expr[:, 0] = [0.0, 1.0, 2.0, 3.0]
    pose = np.zeros((4, 15))
    pose[:, 6] = [0.0, 0.1, 0.2, 0.3]
    return make_sequence(tmp_path / "seq", expr, pose)


def test_player_timeline():
    from viewer.sequence import PoseSequence

    p = Player(PoseSequence("s", np.zeros((5, 50)), np.zeros((5, 15))), fps=10, loop=True)
    p.play(now=0.0)
    assert p.tick(0.25) and p.frame == 2
    assert p.tick(0.61) and p.frame == 1  # 6 frames later, looped
    p.loop = False
    p.seek(3, now=1.0)
    p.play(now=1.0)
    p.tick(2.0)
    assert p.frame == 4 and not p.playing  # stops at the end
    p.play(now=3.0)
    assert p.frame == 0  # play at the end restarts


@pytest.mark.gl
def test_sequence_is_followed_and_sliders_override_it(tmp_path, gl_ctx, test_source, seq_path):
    app = ViewerApp(test_source, Renderer(gl_ctx, test_source), AvatarState(), OrbitCamera(), None,
                    _args(tmp_path, str(seq_path)))
    app.seek(2)
    assert app.state.get("expr0") == 2.0 and app.state.get("jaw_pitch") == pytest.approx(0.2)
    app.set_param("jaw_pitch", 0.5)  # the user drags a slider during playback
    app.seek(3)
    assert app.state.get("expr0") == 3.0 and app.state.get("jaw_pitch") == 0.5
    assert app.overrides == {"jaw_pitch": 0.5}
    app.clear_overrides()
    assert app.state.get("jaw_pitch") == pytest.approx(0.3)
    app.toggle_play()
    assert app.player.playing and app.busy()
    app.tick(app.player._start_time + 0.15)  # 10 fps: one frame later, looping from 3 to 0
    assert app.player.frame == 0 and app.state.get("expr0") == 0.0


@pytest.mark.gl
def test_buttons_reset_random_screenshot_export_record(tmp_path, gl_ctx, test_source):
    r = Renderer(gl_ctx, test_source)
    app = ViewerApp(test_source, r, AvatarState(), OrbitCamera(), None, _args(tmp_path))
    app.random_expression()
    assert np.count_nonzero(app.state.expression[:10]) == 10 and not app.state.expression[10:].any()
    app.show_all_expr = True
    app.random_expression()
    assert np.count_nonzero(app.state.expression) == 50
    app.camera.orbit(50, 20)
    app.reset_camera()
    assert app.camera.key() == OrbitCamera().key()
    r.render("mesh", app.state, app.camera, (96, 64))
    app.screenshot()
    shot = np.asarray(Image.open(app.last_screenshot).convert("RGB"))
    np.testing.assert_array_equal(shot, r.read_pixels())
    app.export()
    mesh = trimesh.load(app.last_export, process=False)
    np.testing.assert_allclose(mesh.vertices, test_source.posed_vertices(app.state.expression, app.state.pose), atol=1e-5)
    app.record_format = 1  # PNG folder
    app.toggle_recording()
    for _ in range(3):
        app.recorder.add(r.read_pixels())
    app.toggle_recording()
    assert app.recorder is None and "recorded 3 frames" in app.message
    app.reset_all()
    assert not app.state.expression.any() and not app.state.pose.any()


@pytest.mark.gl
def test_training_distribution_gives_histograms_and_wider_ranges(tmp_path, gl_ctx, test_source, seq_path):
    dist = distribution_from_sequence(seq_path.parent)
    assert isinstance(dist, ParameterDistribution) and dist.value_range("expr0") == (0.0, 3.0)
    app = ViewerApp(test_source, Renderer(gl_ctx, test_source), AvatarState(), OrbitCamera(), dist, _args(tmp_path))
    counts, training = app.histograms["expr0"]
    assert training == (0.0, 3.0) and counts.max() == 1.0 and len(counts) == 32
    lo, hi = app.ranges["expr0"]
    assert lo <= 1.5 - 3.0 and hi >= 1.5 + 3.0  # twice the training half-width around its middle
    assert dist.histogram("expr0", lo, hi, bins=8).sum() > 0


@pytest.mark.gl
def test_the_view_switch_and_what_the_panel_says(tmp_path, gl_ctx, textured_sphere, test_source):
    """The panel's view combo sets app.view (VIEWS has 'albedo'); the mesh line names texture and light."""
    from viewer.gpu_renderer import VIEWS

    assert "albedo" in VIEWS
    app = ViewerApp(textured_sphere, Renderer(gl_ctx, textured_sphere), AvatarState(), OrbitCamera(), None,
                    _args(tmp_path))
    assert app.mesh_text().endswith("256 px texture, the avatar's learned SH light")
    frames = {}
    for view in ("mesh", "albedo", "normals"):
        app.view = view
        app.renderer.render(app.view, app.state, app.camera, (64, 48))
        frames[view] = app.renderer.read_pixels()
    assert len({f.tobytes() for f in frames.values()}) == 3
    plain = ViewerApp(test_source, Renderer(gl_ctx, test_source), AvatarState(), OrbitCamera(), None, _args(tmp_path))
    assert plain.mesh_text().endswith("vertex colours, fixed lights")
