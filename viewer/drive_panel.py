"""The window's side of the live driver: each frame the avatar takes the driver's newest result, and the
"Drive" panel shows the camera image with its landmarks and the driver's controls and timings.

    link = DriveLink(session)        # viewer/drive_thread.py's DriveSession, started
    link.follow(app)                 # in the frame's update: the newest step -> app.state (never waits)
    link.drawn()                     # after the swap: capture-to-photon latency of the step just shown
    draw_drive_section(app)          # in the panel

Head rotation arrives as neck pose (retargeting keeps the global rotation at zero): the camera stays
where the user put it. Sliders moved while driving override the driver, as during sequence playback.
"""
from __future__ import annotations

import time
from collections import deque

import numpy as np

from imavatar.drive.retarget import MODES

from .params import AvatarState

PICTURE_WIDTH = 360  # px of the camera image in the panel (the panel is 380 wide)
MARK_RADIUS = 1  # landmark squares are 2r+1 px
MARK_COLOUR = (40, 255, 80)
LATENCY_SAMPLES = 120  # the panel and the status report the mean of the last so many
SCALE_RANGE = (0.0, 3.0)
CUTOFF_RANGE = (0.05, 10.0)  # Hz
BETA_RANGE = (0.0, 5.0)


def panel_picture(image: np.ndarray, keypoints: np.ndarray | None, width: int = PICTURE_WIDTH) -> np.ndarray:
    """The camera frame image [H, W, 3] uint8, scaled (nearest) to `width`, with keypoints [K, 2] (frame
    pixels; None: no face) marked as small squares -> [h, width, 3] uint8."""
    H, W = image.shape[:2]
    h = max(1, round(H * width / W))
    rows = np.minimum((np.arange(h) + 0.5) * H / h, H - 1).astype(np.int64)
    cols = np.minimum((np.arange(width) + 0.5) * W / width, W - 1).astype(np.int64)
    out = image[rows][:, cols].copy()
    if keypoints is None:
        return out
    xy = np.floor(np.asarray(keypoints, np.float64) * (width / W)).astype(np.int64)  # pixel centres -> cells
    for dy in range(-MARK_RADIUS, MARK_RADIUS + 1):
        for dx in range(-MARK_RADIUS, MARK_RADIUS + 1):
            x, y = xy[:, 0] + dx, xy[:, 1] + dy
            inside = (x >= 0) & (x < width) & (y >= 0) & (y < h)
            out[y[inside], x[inside]] = MARK_COLOUR
    return out


class DriveLink:
    """Between the session's thread and the window (module docstring)."""

    def __init__(self, session):
        self.session = session
        self.shown = None  # the DriveFrame on screen
        self._pending = None  # the DriveFrame taken this frame, until it is drawn
        self.latency_ms: deque[float] = deque(maxlen=LATENCY_SAMPLES)
        self.texture = None
        self._picture: np.ndarray | None = None  # waiting for upload
        self.message = ""
        cfg = session.driver.cfg
        # the panel's values (the driver's copies live in its thread)
        self.mode, self.expression_scale = cfg.retarget.mode, cfg.retarget.expression_scale
        self.min_cutoff, self.beta = cfg.filter.min_cutoff, cfg.filter.beta

    # ------------------------------------------------------------------ per frame
    def follow(self, app) -> bool:
        """Take the newest step, if any: the app's state follows it (with its overrides) -> whether it did."""
        got = self.session.newest()
        if got is None:
            return False
        self.shown = self._pending = got
        state = AvatarState(got.step.expression, got.step.pose)
        for name, value in app.overrides.items():
            state.set(name, value)
        app.state = state
        self._picture = panel_picture(got.image, got.step.keypoints)
        return True

    def drawn(self) -> bool:
        """After the swap: whether the frame drew a new step (its capture-to-photon latency is noted, but
        not a calibration step's: those waited for the identity's batch fit)."""
        if self._pending is None:
            return False
        if not self._pending.step.calibration:
            self.latency_ms.append((time.perf_counter() - self._pending.arrival) * 1000)
        self._pending = None
        return True

    def texture_ref(self, ctx):
        """The camera picture as a texture of `ctx` (uploaded when a new one came) -> (texture, (w, h)) or None."""
        if self._picture is not None:
            h, w = self._picture.shape[:2]
            if self.texture is None or self.texture.size != (w, h):
                if self.texture is not None:
                    self.texture.release()
                self.texture = ctx.texture((w, h), 3, alignment=1)
            self.texture.write(np.ascontiguousarray(self._picture).tobytes())
            self._picture = None
        return None if self.texture is None else (self.texture, self.texture.size)

    # ------------------------------------------------------------------ controls
    def set_mode(self, mode: str) -> None:
        self.mode = mode
        self.session.set_mode(mode)

    def set_expression_scale(self, scale: float) -> None:
        self.expression_scale = float(scale)
        self.session.set_expression_scale(scale)

    def set_filter(self, min_cutoff: float, beta: float) -> None:
        self.min_cutoff, self.beta = float(min_cutoff), float(beta)
        self.session.set_filter(min_cutoff, beta)

    def toggle_recording(self, out_dir) -> None:
        from imavatar.errors import ImavatarError

        from .output import next_free

        try:
            if self.session.record is None:
                folder = self.session.start_recording(next_free(out_dir, "drive", ""))
                self.message = f"recording the driver to {folder}"
            else:
                paths = self.session.stop_recording()
                replay = next((p for p in paths if p.name == "retargeted.json"), None)
                self.message = f"wrote {replay} (imavatar-view CKPT --sequence {replay})"
        except ImavatarError as err:
            self.message = str(err)

    # ------------------------------------------------------------------ what is shown
    def state_text(self) -> str:
        s = self.session
        if s.error:
            return f"stopped: {s.error}"
        if s.ended:
            return "the source ended"
        if s.paused:
            return "paused"
        if s.calibrating:
            return f"calibrating the driver's identity ({s.driver.cfg.identity_frames} frames with a face)"
        if self.shown is not None and not self.shown.step.found:
            return "no face: holding the last pose"
        return "driving"

    def mean_latency(self) -> float | None:
        return float(np.mean(self.latency_ms)) if self.latency_ms else None

    def timing_text(self) -> str:
        s = self.session
        stages = "  ".join(f"{k} {v:.1f}" for k, v in s.ms.items())
        latency = self.mean_latency()
        shown = "-" if latency is None else f"{latency:.0f} ms"
        return f"driver {s.fps:4.1f} fps, ms per frame:\n  {stages}\ncapture to photon {shown}"

    def status(self) -> dict:
        s, step = self.session, self.shown.step if self.shown is not None else None
        return {"source": s.frames.name, "state": self.state_text(), "steps": s.steps, "fps": s.fps, "ms": dict(s.ms),
                "latency_ms": self.mean_latency(), "latency_samples": len(self.latency_ms),
                "shown_index": None if step is None else step.index, "calibrating": s.calibrating,
                "paused": s.paused, "ended": s.ended, "error": s.error, "worker_pid": s.worker_pid,
                "mode": self.mode, "recording": s.record is not None, "message": self.message}

    def close(self) -> None:
        if self.texture is not None:
            self.texture.release()
            self.texture = None
        self.session.close()


def draw_drive_section(app) -> None:
    """The "Drive" panel section (only while driving)."""
    from imgui_bundle import ImVec2, imgui

    from .widgets import remember as _remember
    from .widgets import steady_text

    link = getattr(app, "drive", None)
    if link is None or not imgui.collapsing_header("Drive", imgui.TreeNodeFlags_.default_open):
        return
    steady_text(f"{link.session.frames.name}: {link.state_text()}", 2)
    tex = link.texture_ref(app.renderer.ctx)
    if tex is not None:
        texture, (w, h) = tex
        imgui.image(imgui.ImTextureRef(texture.glo), ImVec2(w, h))
    if imgui.button("resume" if link.session.paused else "pause"):
        link.session.set_paused(not link.session.paused)
    _remember(app, "drive_pause")
    imgui.same_line()
    if imgui.button("neutral now"):
        link.session.restart_neutral()
    if imgui.is_item_hovered():
        imgui.set_tooltip("take the driver's neutral face again over the next second")
    imgui.same_line()
    if imgui.button("stop recording" if link.session.record is not None else "record"):
        link.toggle_recording(app.out_dir)
    _remember(app, "drive_record")
    changed, i = imgui.combo("mode", MODES.index(link.mode), list(MODES))
    if changed:
        link.set_mode(MODES[i])
    changed, value = imgui.slider_float("expression x", link.expression_scale, *SCALE_RANGE, "%.2f")
    if changed:
        link.set_expression_scale(value)
    changed_c, cutoff = imgui.slider_float("min cutoff", link.min_cutoff, *CUTOFF_RANGE, "%.2f Hz",
                                           imgui.SliderFlags_.logarithmic)
    changed_b, beta = imgui.slider_float("beta", link.beta, *BETA_RANGE, "%.2f")
    if changed_c or changed_b:
        link.set_filter(cutoff, beta)
    if not link.session.driver.cfg.smooth:
        imgui.text_disabled("(smoothing is off: --no-smooth)")
    imgui.text(link.timing_text())
    if app.overrides and imgui.button("follow the driver"):
        app.overrides = {}
    steady_text(link.message, 2)

