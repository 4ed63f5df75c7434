"""Window surface: GLFW + moderngl + imgui-bundle (native backends).

Render loop: poll (or wait, when nothing moves), build the panel, move the camera,
let the implicit renderer know what is on screen, draw the Renderer's frame and copy it
1:1 into the view area (the window right of the panel), draw the widgets, swap. The
view area shows exactly the pixels the headless mode writes for the same state and
view size (the status shows that size; screenshots are those pixels).
"""
from __future__ import annotations

import json
import os
import signal
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from imavatar.errors import ImavatarError

from . import shading
from .camera import OrbitCamera
from .distribution import ParameterDistribution
from .implicit import ProgressiveImplicit, refinement_levels
from .params import EXPR_NAMES, PARAM_NAMES, AvatarState, random_expression, slider_range
from .gpu_renderer import Renderer, implicit_display, view_layout
from .source import AvatarSource

STATUS_EVERY = 5  # frames between status-file writes
HIST_BINS = 32


def check_display() -> None:
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        raise ImavatarError("no display found (DISPLAY is not set); render to files instead with --headless, e.g. "
                            "imavatar-view builtin:0 --headless --set expr0=2 --out shot.png")


class ViewerApp:
    """Everything the window shows and the panel edits."""

    def __init__(self, source: AvatarSource, renderer: Renderer, state: AvatarState, camera: OrbitCamera,
                 distribution: ParameterDistribution | None, args, on_result=None):
        self.source, self.renderer = source, renderer
        self.state, self.default_camera = state.copy(), camera.copy()
        self.camera = camera.copy()
        self.view = args.view
        self.implicit_channel = args.implicit_channel
        self.implicit_res = args.implicit_res
        self.out_dir = Path(args.out_dir)
        self.window_size = tuple(args.size)
        self.view_size = tuple(args.size)
        self.frame_ms = 0.0
        self.show_all_expr = False
        self.rects: dict[str, list[float]] = {}
        self.pointer: dict = {}  # this frame's pointer as imgui saw it: pos, down, hovered/active widget
        self.fps = 0.0
        self.message = ""
        self.recorder = None
        self.record_format, self.mesh_format = 0, 0
        self.rng = np.random.default_rng()
        # still input refines past --implicit-res up to the implicit viewport's own size (or --implicit-max)
        self.implicit_max = args.implicit_max
        self.progressive = ProgressiveImplicit(
            source, levels=lambda view: refinement_levels(view, self.implicit_res, self.implicit_max),
            on_result=on_result)
        self._picture_for = None
        self._picture = None
        self.last_screenshot: str | None = None
        self.last_export: str | None = None
        # training distribution: histograms and slider ranges
        self.distribution = distribution
        self.histograms: dict[str, tuple[np.ndarray, tuple[float, float]]] = {}
        self.ranges = {}
        for name in PARAM_NAMES:
            training = distribution.value_range(name) if distribution is not None else None
            self.ranges[name] = slider_range(name, training)
            if training is not None:
                self.histograms[name] = (distribution.histogram(name, *self.ranges[name], bins=HIST_BINS), training)
        self.expr_std = distribution.expression.std(0) if distribution is not None else None
        self.drive = None  # viewer/drive_panel.DriveLink while a face drives the avatar (--drive)
        # sequence playback
        self.player = None
        self.overrides: dict[str, float] = {}
        if args.sequence:
            from .sequence import Player, load_sequence

            self.player = Player(load_sequence(args.sequence), fps=args.fps)
            self.overrides = {name: value for name, value in state.values().items() if value != 0}
            self._follow_sequence()

    # ------------------------------------------------------------- parameters
    def set_param(self, name: str, value: float) -> None:
        self.state.set(name, float(value))
        if self.player is not None or self.drive is not None:
            self.overrides[name] = float(value)

    def reset_all(self) -> None:
        self.state = AvatarState()
        self.overrides = {}
        if self.player is not None:
            self._follow_sequence()

    def random_expression(self) -> None:
        n = 50 if self.show_all_expr else 10
        values = random_expression(self.rng, n, self.expr_std)
        for k in range(n):
            self.set_param(EXPR_NAMES[k], values[k])

    def reset_camera(self) -> None:
        self.camera = self.default_camera.copy()

    # --------------------------------------------------------------- sequence
    def _follow_sequence(self) -> None:
        state = self.player.state()
        for name, value in self.overrides.items():
            state.set(name, value)
        self.state = state

    def toggle_play(self) -> None:
        if self.player.playing:
            self.player.pause()
        else:
            self.player.play(time.monotonic())

    def seek(self, frame: int) -> None:
        self.player.seek(frame, time.monotonic())
        self._follow_sequence()

    def clear_overrides(self) -> None:
        self.overrides = {}
        self._follow_sequence()

    def tick(self, now: float) -> None:
        if self.player is not None and self.player.tick(now):
            self._follow_sequence()
        if self.drive is not None:
            self.drive.follow(self)

    # ----------------------------------------------------------------- output
    def screenshot(self) -> None:
        from .output import next_free, save_png

        path = save_png(next_free(self.out_dir, "screenshot", ".png"), self.renderer.read_pixels())
        self.last_screenshot = str(path)
        self.message = f"saved {path}"

    def toggle_recording(self) -> None:
        from .output import Recorder, next_free

        if self.recorder is not None:
            path = self.recorder.close()
            self.message = f"recorded {self.recorder.count} frames to {path}"
            self.recorder = None
            return
        suffix = ".mp4" if self.record_format == 0 else ""
        try:
            self.recorder = Recorder(next_free(self.out_dir, "recording", suffix), fps=25.0)
            self.message = f"recording to {self.recorder.path}"
        except ImavatarError as err:
            self.message = str(err)

    def export(self) -> None:
        from .output import export_mesh, next_free

        mesh = self.source.mesh()
        suffix = [".ply", ".obj", ".glb"][self.mesh_format]
        path = export_mesh(next_free(self.out_dir, "mesh", suffix), self.renderer.posed_vertices(), mesh.faces, mesh.colors)
        self.last_export = str(path)
        self.message = f"exported {path}"

    # --------------------------------------------------------------- the views
    def mesh_text(self) -> str:
        r = self.renderer
        colours = f"{r.texture_size} px texture" if r.textured else "vertex colours"
        return f"{r.num_vertices} vertices, {colours}, {shading.LIGHTING_TEXT[r.lighting]}"

    def implicit_text(self) -> str:
        if self.source.implicit_label is None:
            return "implicit view needs a trained checkpoint"
        return f"{self.progressive.status()} - {self.source.implicit_label}"

    def implicit_picture(self, size: tuple[int, int], moving: bool) -> np.ndarray | None:
        cells = [vp for what, vp in view_layout(self.view, size) if what == "implicit"]
        if not cells or not self.progressive.available:
            return None
        vp = cells[0][2:]
        self.progressive.update(self.state, self.camera.view(vp), moving)
        result = self.progressive.latest()
        if result is None:
            return None
        if (result, self.implicit_channel) != self._picture_for:
            self._picture = implicit_display(result.image, self.implicit_channel)
            self._picture_for = (result, self.implicit_channel)
        return self._picture

    def busy(self) -> bool:
        return ((self.player is not None and self.player.playing) or self.recorder is not None
                or (self.view in ("implicit", "side") and self.progressive.busy()))

    # ----------------------------------------------------------------- status
    def status(self, frame: int) -> dict:
        pixels = self.renderer.read_pixels()
        return {
            "frame": frame, "fps": self.fps, "frame_ms": self.frame_ms, "view": self.view,
            "window_size": list(self.window_size), "view_size": list(self.view_size),
            "values": self.state.values(), "rects": self.rects, "pointer": self.pointer, "view_crc32": zlib.crc32(pixels.tobytes()),
            "camera": [self.camera.yaw, self.camera.pitch, self.camera.distance],
            "implicit": self.implicit_text(), "mesh": self.mesh_text(), "last_screenshot": self.last_screenshot,
            "last_export": self.last_export, "playing": bool(self.player and self.player.playing),
            "sequence_frame": self.player.frame if self.player else None,
            "drive": self.drive.status() if self.drive else None,
        }


def _write_json(path: Path, data: dict) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, path)


def _camera_input(app: ViewerApp, imgui) -> bool:
    """Orbit / pan / zoom from the mouse when the widgets do not want it; True while it moves."""
    io = imgui.get_io()
    if io.want_capture_mouse:
        return False
    dx, dy = io.mouse_delta.x, io.mouse_delta.y
    moved = False
    if imgui.is_mouse_down(0) and (dx or dy):
        app.camera.orbit(dx, dy)
        moved = True
    elif (imgui.is_mouse_down(1) or imgui.is_mouse_down(2)) and (dx or dy):
        app.camera.pan(dx, dy, app.window_size[1])
        moved = True
    if io.mouse_wheel:
        app.camera.zoom(io.mouse_wheel)
        moved = True
    return moved


def run_window(args, source: AvatarSource, state: AvatarState, camera: OrbitCamera,
               distribution: ParameterDistribution | None, drive=None) -> int:
    """Open the window, then poll, update, draw and swap until it closes (or SIGTERM).
    drive: a viewer/drive_process.DriveProcess (opened, not started) the avatar follows."""
    check_display()
    from imgui_bundle import imgui  # before glfw: both ship a libglfw, imgui_bundle picks the right one

    import glfw
    import moderngl

    from . import ui

    if not glfw.init():
        raise ImavatarError("could not open a window (GLFW failed to initialise; is the display reachable?); "
                            "use --headless to render to files")
    window = None
    try:
        window = _open_window(glfw, args.size, f"imavatar-view - {source.name}")
        ctx = moderngl.create_context()
        _start_imgui(imgui, window)
        renderer = Renderer(ctx, source, samples=args.samples)
        app = ViewerApp(source, renderer, state, camera, distribution, args, on_result=glfw.post_empty_event)
        if drive is not None:
            from .drive_panel import DriveLink

            drive.on_result = glfw.post_empty_event  # each driver step wakes the loop: no polling
            app.drive = DriveLink(drive.start())
        status_path = Path(args.status_file) if args.status_file else None
        stop = {"now": False}

        def _terminate(*_):
            stop["now"] = True
            glfw.post_empty_event()

        previous = signal.signal(signal.SIGTERM, _terminate)
        frame, last, moving = 0, time.perf_counter(), False
        try:
            while not glfw.window_should_close(window) and not stop["now"]:
                if moving or app.busy() or frame < 3:
                    glfw.poll_events()
                else:
                    glfw.wait_events_timeout(0.1)
                now = time.perf_counter()
                dt, last = now - last, now
                fb, panel, moving = _update(app, glfw, window, imgui, ui, dt)
                _draw(app, renderer, ctx, imgui, fb, panel, moving)
                app.frame_ms = 0.9 * app.frame_ms + 100 * (time.perf_counter() - now)
                glfw.swap_buffers(window)
                shown = app.drive is not None and app.drive.drawn()  # a new driver step is on screen
                frame += 1
                if status_path is not None and (frame % STATUS_EVERY == 0 or shown):
                    _write_json(status_path, app.status(frame))
        finally:
            signal.signal(signal.SIGTERM, previous)
            if app.recorder is not None:
                app.recorder.close()
            app.progressive.close()
            if app.drive is not None:
                app.drive.close()
            if status_path is not None:
                _write_json(status_path, {**app.status(frame), "closed": True})
            _stop_imgui(imgui)
    finally:
        if window:
            glfw.destroy_window(window)
        glfw.terminate()
    return 0


def _open_window(glfw, size: tuple[int, int], title: str):
    """A GLFW window with a current OpenGL 3.3 core context, vsync on."""
    glfw.window_hint(glfw.CONTEXT_VERSION_MAJOR, 3)
    glfw.window_hint(glfw.CONTEXT_VERSION_MINOR, 3)
    glfw.window_hint(glfw.OPENGL_PROFILE, glfw.OPENGL_CORE_PROFILE)
    glfw.window_hint(glfw.OPENGL_FORWARD_COMPAT, True)
    W, H = size
    window = glfw.create_window(W, H, title, None, None)
    if not window:
        raise ImavatarError("could not create an OpenGL 3.3 window; use --headless to render to files")
    glfw.make_context_current(window)
    glfw.swap_interval(1)
    return window


def _start_imgui(imgui, window) -> None:
    import ctypes

    imgui.create_context()
    imgui.get_io().set_ini_filename("")
    imgui.style_colors_dark()
    imgui.backends.glfw_init_for_opengl(ctypes.cast(window, ctypes.c_void_p).value, True)
    imgui.backends.opengl3_init("#version 330")


def _stop_imgui(imgui) -> None:
    imgui.backends.opengl3_shutdown()
    imgui.backends.glfw_shutdown()
    imgui.destroy_context()


def _update(app, glfw, window, imgui, ui, dt: float) -> tuple[tuple[int, int], int, bool]:
    """Timings, sizes and the app's clock, then the panel's widgets
    -> framebuffer size, panel width (framebuffer pixels), whether anything is moving."""
    app.fps = 0.9 * app.fps + 0.1 / max(dt, 1e-6) if app.fps else 1 / max(dt, 1e-6)
    app.window_size = glfw.get_window_size(window)
    fb = glfw.get_framebuffer_size(window)
    panel = round(ui.PANEL_WIDTH * fb[0] / max(app.window_size[0], 1))  # HiDPI: framebuffer pixels
    app.view_size = (fb[0] - panel, fb[1])
    app.tick(time.monotonic())
    imgui.backends.opengl3_new_frame()
    imgui.backends.glfw_new_frame()
    imgui.new_frame()
    ui.draw_panel(app)
    moving = imgui.is_any_item_active() or _camera_input(app, imgui) or imgui.is_mouse_down(0)
    return fb, panel, moving or bool(app.player and app.player.playing)


def _draw(app, renderer, ctx, imgui, fb: tuple[int, int], panel: int, moving: bool) -> None:
    """The view right of the panel (recorded when recording), then the panel on top."""
    ctx.screen.use()
    ctx.viewport = (0, 0, *fb)
    ctx.clear(0.0, 0.0, 0.0, 1.0)
    if app.view_size[0] > 0 and app.view_size[1] > 0:
        picture = app.implicit_picture(app.view_size, moving)
        renderer.render(app.view, app.state, app.camera, app.view_size, picture)
        renderer.present(ctx.screen, (panel, 0, *app.view_size))
        if app.recorder is not None:
            app.recorder.add(renderer.read_pixels())
    imgui.render()
    ctx.screen.use()
    imgui.backends.opengl3_render_draw_data(imgui.get_draw_data())
