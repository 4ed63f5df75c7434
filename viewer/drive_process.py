"""The window's driver in a process of its own, so the render loop and the driver never wait for each other's
hold on the interpreter: a drive thread in the window's process shares its lock with the render loop, whose
OpenGL calls keep it while llvmpipe draws. Measured on the 2-core machine while the window drove: detection
20 ms and the fit 18 ms a frame in the window's process, against 8 and 6 ms in a process beside it.

    session = DriveProcess(options, avatar)    # the child opens the source, the face mesh and the driver:
                                               # their one-line errors are raised here, before any window
    session.on_result = wake; session.start()
    ...  got = session.newest()                # each window frame, never blocks: a DriveFrame or None
    session.close()                            # the child, its recording and its face-mesh process end

The same interface as drive_thread.DriveSession, what drive_panel.DriveLink uses. The child runs a
DriveSession and sends each step (its DriveFrame and the session's rates) through a pipe; a receiver thread
here keeps only the newest (LatestSlot) and wakes the window. Controls go the other way as (name, value)
messages, applied by the child's session between frames; recording runs in the child, whose answer (the
folder, the files, or an error line) comes back as a reply. The child ignores SIGINT (Ctrl-C reaches the
whole process group; the window decides when to stop): it ends when told to close or when its pipe closes,
the window's process gone even by SIGKILL, and closes the face mesh with it.
"""
from __future__ import annotations

import multiprocessing
import queue
import signal
import threading
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

from imavatar.errors import ImavatarError

from .drive_thread import JOIN_TIMEOUT_S, STAGES

REPLY_TIMEOUT_S = 30.0  # a recording's start or stop (writing its files) answers within this
OPEN_POLL_S = 0.5  # while the child opens (the identity space may be built first: minutes), how often to look


def _stats(session) -> dict:
    """What the panel shows of the child's session: plain values."""
    return {"steps": session.steps, "fps": session.fps, "ms": dict(session.ms), "error": session.error,
            "ended": session.ended, "calibrating": session.calibrating}


def _command(session, name: str, value):
    """A control from the window, applied to the child's session -> a reply value (recording) or None."""
    if name == "start":
        session.start()
    elif name == "pause":
        session.set_paused(bool(value))
    elif name == "neutral":
        session.restart_neutral()
    elif name == "mode":
        session.set_mode(value)
    elif name == "scale":
        session.set_expression_scale(value)
    elif name == "filter":
        session.set_filter(*value)
    elif name == "record_start":
        return str(session.start_recording(Path(value)))
    elif name == "record_stop":
        return [str(p) for p in session.stop_recording()]
    else:
        raise ImavatarError(f"driver process: unknown command '{name}'")
    return None


def _child(options, avatar: str, conn) -> None:
    """The child's main: open, then answer commands until told to close or the pipe closes."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    import torch

    from .drive_thread import open_drive

    torch.set_num_threads(1)  # the per-frame fit is small: a thread pool adds latency (viewer.app's setting)
    lock = threading.Lock()

    def send(message) -> bool:
        try:
            with lock:
                conn.send(message)
            return True
        except (OSError, EOFError, BrokenPipeError):
            return False

    try:
        session = open_drive(options, avatar)
    except ImavatarError as err:
        send(("error", str(err)))
        return
    except Exception as err:  # noqa: BLE001 - the window's process shows it as one line
        send(("error", f"{type(err).__name__}: {err}"))
        return

    def on_result() -> None:
        got = session.newest()
        send(("step", got, _stats(session)))

    session.on_result = on_result
    cfg = session.driver.cfg
    send(("opened", {"name": session.frames.name, "size": tuple(session.frames.size), "fps": session.frames.fps,
                     "config": cfg, "worker_pid": session.worker_pid, "calibrating": session.calibrating}))
    try:
        while True:
            try:
                name, value = conn.recv()
            except (EOFError, OSError):
                break  # the window's process is gone
            if name == "close":
                break
            try:
                answer = ("reply", True, _command(session, name, value))
            except ImavatarError as err:
                answer = ("reply", False, str(err))
            if name.startswith("record"):
                send(answer)
            elif not answer[1]:
                session.error = answer[2]
    finally:
        session.on_result = None
        session.close()  # a recording in progress is written; the thread and the face mesh end
        send(("closed", _stats(session)))
        conn.close()


class DriveProcess:
    """See the module docstring."""

    def __init__(self, options, avatar: str):
        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no copy of the window's GL state
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_child, args=(options, avatar, child), name="imavatar-drive", daemon=True)
        self._proc.start()
        child.close()
        self._send_lock = threading.Lock()
        self._replies: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = False
        try:
            info = self._opened()
        except BaseException:  # Ctrl-C while the child opens included: it must not outlive this
            if self._proc.is_alive():
                self._proc.terminate()
                self._proc.join(JOIN_TIMEOUT_S)
            raise
        self.frames = SimpleNamespace(name=info["name"], size=info["size"], fps=info["fps"])
        self.driver = SimpleNamespace(cfg=info["config"])  # the panel's copy: updated as controls are sent
        self.worker_pid: int | None = info["worker_pid"]
        self.on_result = None  # called by the receiver thread after each new step (the window: wake its loop)
        self.record: Path | None = None  # the folder while recording
        self.steps, self.fps, self.ms = 0, 0.0, {s: 0.0 for s in STAGES}
        self.error: str | None = None
        self.ended, self.paused, self.calibrating = False, False, bool(info["calibrating"])
        from imavatar.drive.sources import LatestSlot

        self.slot = LatestSlot()
        self._receiver = threading.Thread(target=self._receive, name="drive-receiver", daemon=True)

    def _opened(self) -> dict:
        """Wait for the child's first message -> its description; its error (or its death) raises."""
        while not self._conn.poll(OPEN_POLL_S) and self._proc.is_alive():
            pass
        try:
            kind, info = self._conn.recv()
        except (EOFError, OSError):  # it died without a word
            kind, info = "ended", None
        if kind == "opened":
            return info
        self._proc.join(JOIN_TIMEOUT_S)
        self._conn.close()
        self._closed = True
        raise ImavatarError(info if kind == "error" else
                            f"--drive: the driver process ended while opening (exit code {self._proc.exitcode})")

    # ------------------------------------------------------------------ the receiver thread
    def start(self) -> "DriveProcess":
        self._receiver.start()
        self._send("start")
        return self

    def _receive(self) -> None:
        while True:
            try:
                message = self._conn.recv()
            except (EOFError, OSError):
                if not self._closed and self.error is None:
                    self.error = f"the driver process ended (exit code {self._proc.exitcode})"
                break
            kind = message[0]
            if kind == "reply":
                self._replies.put(message[1:])
                continue
            self._update(message[-1])
            if kind == "closed":
                break
            if message[1] is not None:
                self.slot.put(message[1])
            self._wake()
        self.ended = True
        self.slot.close()
        self._wake()

    def _wake(self) -> None:
        wake = self.on_result
        if wake is not None:
            wake()

    def _update(self, stats: dict) -> None:
        self.steps, self.fps, self.ms = stats["steps"], stats["fps"], stats["ms"]
        self.error, self.ended, self.calibrating = stats["error"] or self.error, stats["ended"], stats["calibrating"]

    # ------------------------------------------------------------------ the window's side
    def newest(self):
        """The newest step not taken yet (None: nothing new); never waits."""
        return self.slot.take(0)

    def _send(self, name: str, value=None) -> None:
        if self._closed:
            return
        try:
            with self._send_lock:
                self._conn.send((name, value))
        except (OSError, EOFError, BrokenPipeError):
            self.error = self.error or "the driver process is gone"

    def _request(self, name: str, value=None):
        self._send(name, value)
        try:
            ok, answer = self._replies.get(timeout=REPLY_TIMEOUT_S)
        except queue.Empty:
            raise ImavatarError(f"the driver process did not answer '{name}' within {REPLY_TIMEOUT_S:.0f} s") from None
        if not ok:
            raise ImavatarError(answer)
        return answer

    def set_paused(self, paused: bool) -> None:
        self.paused = bool(paused)
        self._send("pause", self.paused)

    def restart_neutral(self) -> None:
        self._send("neutral")

    def set_mode(self, mode: str) -> None:
        self.driver.cfg.retarget.mode = mode
        self._send("mode", mode)

    def set_expression_scale(self, scale: float) -> None:
        self.driver.cfg.retarget.expression_scale = float(scale)
        self._send("scale", float(scale))

    def set_filter(self, min_cutoff: float, beta: float) -> None:
        self.driver.cfg.filter = replace(self.driver.cfg.filter, min_cutoff=float(min_cutoff), beta=float(beta)).check()
        self._send("filter", (float(min_cutoff), float(beta)))

    def start_recording(self, folder: Path) -> Path:
        """Record every step from now on into `folder` (a new drive folder, written by the child) -> the folder."""
        self.record = Path(self._request("record_start", str(folder)))
        return self.record

    def stop_recording(self) -> list[Path]:
        """Write what was recorded -> the files (retargeted.json is what `imavatar-view --sequence` replays)."""
        if self.record is None:
            return []
        self.record = None
        return [Path(p) for p in self._request("record_stop")]

    def close(self) -> None:
        """End the child (idempotent): it writes a recording in progress, then closes its face mesh."""
        self.on_result = None  # the window may be gone by the time a late step arrives
        if self._closed:
            return
        self._send("close")
        self._closed = True
        self._proc.join(JOIN_TIMEOUT_S + REPLY_TIMEOUT_S)
        if self._proc.is_alive():
            self._proc.terminate()
            self._proc.join(JOIN_TIMEOUT_S)
        if self._receiver.is_alive():
            self._receiver.join(JOIN_TIMEOUT_S)
        self._conn.close()
