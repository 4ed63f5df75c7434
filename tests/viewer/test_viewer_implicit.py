"""The progressive implicit-render state machine (coarse while moving, full when idle, stale renders interrupted)."""
import threading
import time

import numpy as np
import pytest

from viewer.camera import OrbitCamera
from viewer.implicit import ProgressiveImplicit
from viewer.params import AvatarState
from viewer.source import AvatarSource, ImplicitImage

LEVELS = (8, 16, 32)


class TimedSource(AvatarSource):
    """Renders a constant image encoding expr0, taking `seconds_per_kpx` per 1000 pixels,
    checking the cancel event every millisecond of work; logs every call."""

    implicit_label = "timed test render"

    def __init__(self, base: AvatarSource, seconds_per_kpx: float):
        self.base, self.seconds_per_kpx = base, seconds_per_kpx
        self.calls: list[tuple[float, tuple[int, int]]] = []
        self.lock = threading.Lock()

    def mesh(self):
        return self.base.mesh()

    def deformation_transforms(self, expression, pose):
        return self.base.deformation_transforms(expression, pose)

    def render_implicit(self, expression, pose, camera, cancel=None):
        with self.lock:
            self.calls.append((float(expression[0]), camera.size))
        w, h = camera.size
        end = time.perf_counter() + self.seconds_per_kpx * w * h / 1000
        while time.perf_counter() < end:
            if cancel is not None and cancel.is_set():
                return None
            time.sleep(0.001)
        rgb = np.full((h, w, 3), float(expression[0]) / 10, np.float32)
        return ImplicitImage(rgb, np.zeros((h, w, 3), np.float32), np.ones((h, w), bool))


def _state(e0: float) -> AvatarState:
    s = AvatarState()
    s.set("expr0", e0)
    return s


def _run_until(prog, state, view, moving, done, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        prog.update(state, view, moving)
        if done():
            return True
        time.sleep(0.002)
    return False


@pytest.fixture
def view():
    return OrbitCamera().view((64, 64))


def test_moving_renders_coarse_only_then_refines_when_idle(test_source, view):
    src = TimedSource(test_source, seconds_per_kpx=0.01)
    prog = ProgressiveImplicit(src, levels=LEVELS, idle_delay=0.05)
    try:
        for k in range(5):  # a drag: a new state every frame, still moving
            prog.update(_state(k * 0.1), view, moving=True)
            time.sleep(0.01)
        assert prog.wait_idle()
        assert {size for _, size in src.calls} == {(8, 8)}  # coarse only while moving
        assert prog.is_current(prog.latest())
        assert prog.latest().image.rgb[0, 0, 0] == pytest.approx(0.04)  # the last state of the drag
        # the input stops: after idle_delay, every finer level in turn
        assert _run_until(prog, _state(0.4), view, False, lambda: prog.latest().level == 2)
        sizes = [size for e0, size in src.calls if e0 == pytest.approx(0.4)]
        assert sizes == [(8, 8), (16, 16), (32, 32)]
        assert prog.status() == f"ready 32x32 px in {prog.latest().seconds:.1f} s" and prog.cancelled == 0
    finally:
        prog.close()


def test_new_input_interrupts_a_stale_full_render(test_source, view):
    src = TimedSource(test_source, seconds_per_kpx=1.0)  # a full 32x32 render would take ~1 s
    prog = ProgressiveImplicit(src, levels=LEVELS, idle_delay=0.0)
    try:
        assert _run_until(prog, _state(1.0), view, False, lambda: any(s == (32, 32) for _, s in src.calls))
        start = time.monotonic()
        assert _run_until(prog, _state(2.0), view, True,
                          lambda: prog.latest() is not None and prog.latest().image.rgb[0, 0, 0] == pytest.approx(0.2))
        assert time.monotonic() - start < 0.6  # the new coarse image did not wait for the stale full one
        assert prog.cancelled >= 1
        assert prog.latest().level == 0 and prog.is_current(prog.latest())
    finally:
        prog.close()


def test_the_full_image_is_the_direct_render(test_source, view):
    """What the window ends up showing equals a direct (headless) render of the same request."""
    prog = ProgressiveImplicit(test_source, levels=(16, 48), idle_delay=0.0)
    try:
        s = _state(2.0)
        assert _run_until(prog, s, view, False, lambda: prog.latest() is not None and prog.latest().level == 1)
        res = prog.latest()
        direct = test_source.render_implicit(s.expression, s.pose, view.resized((48, 48)))
        np.testing.assert_array_equal(res.image.rgb, direct.rgb)
        np.testing.assert_array_equal(res.image.mask, direct.mask)
        assert res.image.mask.any()
    finally:
        prog.close()


def test_a_source_without_implicit_view(test_source, view):
    class MeshOnly(TimedSource):
        implicit_label = None

    prog = ProgressiveImplicit(MeshOnly(test_source, 0.0))
    prog.update(_state(1.0), view, False)
    assert prog.status() == "unavailable" and prog.latest() is None and not prog.busy()
    prog.close()


def test_refinement_levels_go_past_128_to_the_view_size():
    from viewer.implicit import refinement_levels

    assert refinement_levels((900, 720)) == (32, 64, 128, 256, 512, 900)
    assert refinement_levels((1024, 600)) == (32, 64, 128, 256, 512, 1024)  # a power of two is not repeated
    assert refinement_levels((900, 720), cap=300) == (32, 64, 128, 256, 300)
    assert refinement_levels((100, 80)) == (32, 64, 100)  # never finer than the view
    assert refinement_levels((640, 480), full=64) == (16, 32, 64, 128, 256, 512, 640)


def test_still_input_refines_up_to_the_view_size_and_says_so(test_source):
    from viewer.implicit import refinement_levels

    src = TimedSource(test_source, seconds_per_kpx=0.0)
    view = OrbitCamera().view((300, 200))
    prog = ProgressiveImplicit(src, levels=lambda size: refinement_levels(size, full=64), idle_delay=0.0)
    try:
        assert prog.levels == ()  # known once a view is on screen
        assert _run_until(prog, _state(1.0), view, False, lambda: prog.latest() is not None and prog.latest().final)
        assert prog.levels == (16, 32, 64, 128, 256, 300)
        assert [size for _, size in src.calls] == [(16, 11), (32, 21), (64, 43), (128, 85), (256, 171), (300, 200)]
        res = prog.latest()
        assert res.resolution == (300, 200) and prog.status() == f"ready 300x200 px in {res.seconds:.1f} s"
        # a larger view: the same state refines on to the new size
        big = OrbitCamera().view((600, 400))
        assert _run_until(prog, _state(1.0), big, False, lambda: prog.latest().resolution == (600, 400))
        assert prog.levels[-1] == 600
    finally:
        prog.close()


def test_the_status_shows_the_level_in_progress_and_the_image_shown(test_source):
    src = TimedSource(test_source, seconds_per_kpx=0.5)
    view = OrbitCamera().view((64, 64))
    prog = ProgressiveImplicit(src, levels=(8, 64), idle_delay=0.0)
    try:
        assert _run_until(prog, _state(1.0), view, False, lambda: prog.latest() is not None
                          and "rendering 64x64 px (level 2/2" in prog.status())
        assert prog.status().endswith(f"; showing 8x8 px in {prog.latest().seconds:.1f} s")
    finally:
        prog.close()
