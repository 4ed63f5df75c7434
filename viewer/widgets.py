"""Helpers shared by the panel's sections (viewer/ui.py, viewer/drive_panel.py)."""
from __future__ import annotations

from imgui_bundle import ImVec2, imgui


def remember(app, name: str) -> None:
    """Record the last widget's screen rectangle under `name` (the window tests click by name)."""
    lo, hi = imgui.get_item_rect_min(), imgui.get_item_rect_max()
    app.rects[name] = [lo.x, lo.y, hi.x, hi.y]
    # what imgui itself sees under the pointer: a test presses only once its button is hovered
    if imgui.is_item_hovered():
        app.pointer["hovered"] = name
    if imgui.is_item_active():
        app.pointer["active"] = name


def steady_text(text: str, lines: int) -> None:
    """Wrapped text in a block at least `lines` lines tall: a status whose length changes from frame to frame
    (a render's progress) must not move the buttons below it, or a press lands on whatever moved under it."""
    start = imgui.get_cursor_pos_y()
    if text:
        imgui.text_wrapped(text)
    used = imgui.get_cursor_pos_y() - start
    missing = lines * imgui.get_text_line_height_with_spacing() - used - imgui.get_style().item_spacing.y
    if missing > 0:
        imgui.dummy(ImVec2(1.0, missing))
