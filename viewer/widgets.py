"""Helpers shared by the panel's sections (viewer/ui.py, viewer/drive_panel.py)."""
from __future__ import annotations

from imgui_bundle import imgui


def remember(app, name: str) -> None:
    """Record the last widget's screen rectangle under `name` (the window tests click by name)."""
    lo, hi = imgui.get_item_rect_min(), imgui.get_item_rect_max()
    app.rects[name] = [lo.x, lo.y, hi.x, hi.y]
