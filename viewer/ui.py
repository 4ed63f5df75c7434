"""The imgui control panel of the window (widgets only; the app holds the state)."""
from __future__ import annotations

from imgui_bundle import ImVec2, ImVec4, imgui

from .drive_panel import draw_drive_section
from .params import EXPR_NAMES
from .gpu_renderer import IMPLICIT_CHANNELS, VIEWS
from .widgets import remember as _remember
from .widgets import steady_text

PANEL_WIDTH = 380  # the panel is a fixed column on the left; the view fills the rest of the window
SLIDER_WIDTH = 170.0
HIST_HEIGHT = 9.0
POSE_SLIDERS = [("jaw", ("pitch", "yaw", "roll")), ("neck", ("pitch", "yaw", "roll")),
                ("eyes", ("pitch", "yaw")), ("head", ("pitch", "yaw", "roll"))]
HIST_COLOUR = ImVec4(0.45, 0.65, 0.95, 0.85)
RANGE_COLOUR = ImVec4(0.95, 0.75, 0.3, 0.9)


def _u32(colour: ImVec4) -> int:
    return imgui.color_convert_float4_to_u32(colour)


def _histogram_strip(app, name: str, x0: float, width: float) -> None:
    """The training distribution under a slider, on the slider's value axis, training range marked."""
    hist = app.histograms.get(name)
    if hist is None:
        return
    counts, (t_lo, t_hi) = hist
    lo, hi = app.ranges[name]
    y0 = imgui.get_cursor_screen_pos().y
    imgui.dummy(ImVec2(width, HIST_HEIGHT))
    draw = imgui.get_window_draw_list()
    n = len(counts)
    bar_w = width / n
    col = _u32(HIST_COLOUR)
    for i, c in enumerate(counts):
        if c > 0:
            x = x0 + i * bar_w
            draw.add_rect_filled(ImVec2(x, y0 + HIST_HEIGHT * (1 - c)), ImVec2(x + max(bar_w - 1, 1), y0 + HIST_HEIGHT), col)
    for t in (t_lo, t_hi):
        x = x0 + (t - lo) / (hi - lo) * width
        draw.add_line(ImVec2(x, y0), ImVec2(x, y0 + HIST_HEIGHT), _u32(RANGE_COLOUR), 1.5)


def param_slider(app, name: str, label: str) -> None:
    lo, hi = app.ranges[name]
    imgui.push_id(name)
    x0 = imgui.get_cursor_screen_pos().x
    imgui.set_next_item_width(SLIDER_WIDTH)
    changed, value = imgui.slider_float(label, app.state.get(name), lo, hi, "%.3f")
    _remember(app, name)
    if changed:
        app.set_param(name, value)
    imgui.same_line()
    if imgui.small_button("0"):
        app.set_param(name, 0.0)
    if imgui.is_item_hovered():
        imgui.set_tooltip(f"reset {name}")
    _histogram_strip(app, name, x0, SLIDER_WIDTH)
    imgui.pop_id()


def _button(app, label: str, key: str) -> bool:
    pressed = imgui.button(label)
    _remember(app, key)
    return pressed


def _output_row(app) -> None:
    """Screenshot, recording and mesh export (written to --out-dir)."""
    if _button(app, "screenshot", "screenshot"):
        app.screenshot()
    imgui.same_line()
    if _button(app, "stop recording" if app.recorder else "record", "record"):
        app.toggle_recording()
    imgui.same_line()
    imgui.set_next_item_width(60)
    _, app.record_format = imgui.combo("##recfmt", app.record_format, ["mp4", "png"])
    if _button(app, "export mesh", "export"):
        app.export()
    imgui.same_line()
    imgui.set_next_item_width(60)
    _, app.mesh_format = imgui.combo("##meshfmt", app.mesh_format, ["ply", "obj", "glb"])
    steady_text(app.message, 2)


def draw_panel(app) -> None:
    """Build the panel for this frame; widgets call back into `app`."""
    imgui.set_next_window_pos(ImVec2(0, 0))
    imgui.set_next_window_size(ImVec2(PANEL_WIDTH, app.window_size[1]))
    flags = imgui.WindowFlags_.no_move | imgui.WindowFlags_.no_resize | imgui.WindowFlags_.no_collapse
    imgui.begin("imavatar-view", None, flags)
    _remember_window(app)
    _view_section(app)
    draw_drive_section(app)
    _expression_section(app)
    _pose_section(app)
    _camera_section(app)
    _sequence_section(app)
    imgui.end()


def _view_section(app) -> None:
    """What is shown: the source, timings, the view and the implicit channel, output buttons."""
    imgui.text(app.source.name)
    imgui.text(f"{app.fps:5.1f} fps  ({app.frame_ms:4.1f} ms/frame)  view {app.view_size[0]}x{app.view_size[1]}")
    if app.view != "implicit":
        imgui.text_wrapped(f"mesh: {app.mesh_text()}")
    changed, i = imgui.combo("view", VIEWS.index(app.view), list(VIEWS))
    _remember(app, "view")
    if changed:
        app.view = VIEWS[i]
    if app.view in ("implicit", "side"):
        changed, i = imgui.combo("implicit shows", IMPLICIT_CHANNELS.index(app.implicit_channel), list(IMPLICIT_CHANNELS))
        if changed:
            app.implicit_channel = IMPLICIT_CHANNELS[i]
        steady_text(f"implicit: {app.implicit_text()}", 4)
    if app.view != "implicit" and app.source.mesh_label:
        imgui.text_wrapped(f"mesh: {app.source.mesh_label}")
    _output_row(app)


def _expression_section(app) -> None:
    if imgui.collapsing_header("Expression", imgui.TreeNodeFlags_.default_open):
        _, app.show_all_expr = imgui.checkbox("all 50", app.show_all_expr)
        imgui.same_line()
        if _button(app, "reset all", "reset_all"):
            app.reset_all()
        imgui.same_line()
        if _button(app, "random", "random"):
            app.random_expression()
        shown = 50 if app.show_all_expr else 10
        for name, label in list(zip(EXPR_NAMES, app.source.expression_labels))[:shown]:
            param_slider(app, name, label)


def _pose_section(app) -> None:
    if imgui.collapsing_header("Pose", imgui.TreeNodeFlags_.default_open):
        for joint, axes in POSE_SLIDERS:
            for axis in axes:
                param_slider(app, f"{joint}_{axis}", f"{joint} {axis}")


def _camera_section(app) -> None:
    if imgui.collapsing_header("Camera"):
        cam = app.camera
        imgui.text(f"yaw {cam.yaw:.1f}  pitch {cam.pitch:.1f}  dist {cam.distance:.2f}")
        if _button(app, "reset camera", "reset_camera"):
            app.reset_camera()
        imgui.text_wrapped("left drag: orbit   right/middle drag: pan   wheel: zoom")


def _sequence_section(app) -> None:
    if app.player is not None and imgui.collapsing_header("Sequence", imgui.TreeNodeFlags_.default_open):
        player = app.player
        if _button(app, "pause" if player.playing else "play", "play"):
            app.toggle_play()
        imgui.same_line()
        _, player.loop = imgui.checkbox("loop", player.loop)
        imgui.set_next_item_width(SLIDER_WIDTH + 60)
        changed, frame = imgui.slider_int("frame", player.frame, 0, len(player.sequence) - 1)
        _remember(app, "timeline")
        if changed:
            app.seek(frame)
        if app.overrides:
            imgui.text_wrapped("overriding: " + ", ".join(sorted(app.overrides)))
            if _button(app, "follow the sequence", "clear_overrides"):
                app.clear_overrides()


def _remember_window(app) -> None:
    io = imgui.get_io()
    app.pointer = {"pos": [io.mouse_pos.x, io.mouse_pos.y], "down": imgui.is_mouse_down(0), "hovered": None, "active": None}
    pos, size = imgui.get_window_pos(), imgui.get_window_size()
    app.rects["panel"] = [pos.x, pos.y, pos.x + size.x, pos.y + size.y]
