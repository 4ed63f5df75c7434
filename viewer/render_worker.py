"""Implicit renders of a trained avatar in a child process.

Why a process: the tracer's fast path rasterises its coarse mesh on a headless EGL
context, and an EGL context beside the window's GLX context (DISPLAY set) in one
process fails (X BadAccess); the child drops DISPLAY. It also keeps the tracer's
Python work off the UI's interpreter lock.

Protocol over a Pipe: the parent sends (expression [50], pose [15], world_mat [3, 4],
K [3, 3] for the band, rows, width) and receives (rgb, normal, mask) of that band, or
("error", message). An image is rendered band by band (a band is the full image with
the principal point shifted up by its first row), so a stale render stops at the next
band boundary.
"""
from __future__ import annotations

import multiprocessing as mp
import os
import threading

import numpy as np

from imavatar.errors import ImavatarError

BAND_ROWS = 16  # rows per request: the cancel granularity


def _serve(conn, path: str, device: str, trust: bool = False) -> None:  # runs in the child
    os.environ.pop("DISPLAY", None)
    os.environ.pop("WAYLAND_DISPLAY", None)
    try:
        import torch

        from imavatar.render.renderer import Renderer, render_image
        from imavatar.methods import make_renderer
        from imavatar.train.model_io import load_trained_avatar

        torch.set_num_threads(max(1, (os.cpu_count() or 2) - 1))  # leave a core to the window
        trained = load_trained_avatar(path, device, trust=trust)
        avatar = trained.avatar
        renderers: dict = {}
        coarse = {"mesh": trained.coarse_mesh}

        def renderer_for(size):
            # one tracer per band size, all sharing one coarse mesh: the library's GL rasteriser
            # currently fails when one instance changes its image size
            if size not in renderers:
                r = make_renderer(avatar, "fast", trained.tracer)
                if isinstance(r, Renderer):  # the sphere tracer's fast path (volume renderers have no mesh)
                    if coarse["mesh"] is None:
                        coarse["mesh"] = r.refresh_mesh()
                    r.mesh = coarse["mesh"]
                renderers[size] = r
            return renderers[size]

        conn.send(("ready", None))
    except Exception as err:  # the parent turns this into one clear line
        conn.send(("error", f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"))
        return
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            return
        if msg is None:
            return
        expression, pose, world_mat, K, rows, width = msg
        try:
            t = lambda a: torch.as_tensor(np.asarray(a, np.float32), device=avatar.device)  # noqa: E731
            cond = avatar.condition(t(expression)[None], t(pose)[None])
            out = render_image(avatar, cond, t(world_mat), t(K), rows, width, renderer=renderer_for((rows, width)),
                               background=(0.0, 0.0, 0.0))
            conn.send(("ok", (out["rgb"].cpu().numpy(), out["normal"].cpu().numpy(), out["mask"].cpu().numpy())))
        except Exception as err:
            conn.send(("error", f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}"))


class RenderProcess:
    """A child process that renders bands of implicit images of one checkpoint."""

    def __init__(self, path, device: str = "cpu", start_timeout: float = 300.0, trust: bool = False):
        self.path, self.device, self.start_timeout, self.trust = str(path), device, start_timeout, trust
        self._lock = threading.Lock()  # one request at a time (the progressive worker is single-threaded anyway)
        self._proc = None
        self._conn = None

    def _ensure(self) -> None:
        if self._proc is not None and self._proc.is_alive():
            return
        ctx = mp.get_context("spawn")  # a fresh interpreter: no inherited GL state
        parent, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(child, self.path, self.device, self.trust), daemon=True,
                                 name="imavatar-implicit")
        self._proc.start()
        child.close()
        self._conn = parent
        if not parent.poll(self.start_timeout):
            self.close()
            raise ImavatarError(f"{self.path}: the implicit renderer did not start within {self.start_timeout:.0f} s")
        kind, value = parent.recv()
        if kind != "ready":
            self.close()
            raise ImavatarError(f"{self.path}: the implicit renderer failed to load the checkpoint ({value})")

    def render(self, expression, pose, world_mat: np.ndarray, K: np.ndarray, size: tuple[int, int],
               cancel: threading.Event | None = None):
        """-> (rgb [H, W, 3], normal [H, W, 3] camera frame, mask [H, W]) or None when cancelled."""
        W, H = size
        with self._lock:
            self._ensure()
            bands = []
            for r0 in range(0, H, BAND_ROWS):
                if cancel is not None and cancel.is_set():
                    return None
                K_band = np.array(K, np.float64)
                K_band[1, 2] -= r0  # the band's first row becomes row 0
                # every band has BAND_ROWS rows (the last one is cropped): few distinct sizes
                self._conn.send((np.asarray(expression), np.asarray(pose), np.asarray(world_mat), K_band, BAND_ROWS, W))
                kind, value = self._conn.recv()
                if kind != "ok":
                    raise ImavatarError(f"{self.path}: implicit render failed ({value})")
                bands.append(value)
        return tuple(np.concatenate([b[i] for b in bands])[:H] for i in range(3))

    def close(self) -> None:
        if self._conn is not None:
            try:
                self._conn.send(None)
            except (BrokenPipeError, OSError):
                pass
            self._conn.close()
            self._conn = None
        if self._proc is not None:
            self._proc.join(timeout=5)
            if self._proc.is_alive():
                self._proc.terminate()
            self._proc = None
