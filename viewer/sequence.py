"""Sequence playback: the per-frame expression and pose of a flame_params.json.

Reading goes through the library's format reader (imavatar.data.format), so a file the
viewer plays is exactly one the rest of the library accepts; images are not needed.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imavatar.data.format import read_parameters

from .params import AvatarState

DEFAULT_FPS = 25.0


@dataclass
class PoseSequence:
    name: str
    expression: np.ndarray  # [N, 50]
    pose: np.ndarray  # [N, 15]

    def __len__(self) -> int:
        return int(self.expression.shape[0])

    def state(self, i: int) -> AvatarState:
        return AvatarState(self.expression[i], self.pose[i])


def load_sequence(path) -> PoseSequence:
    """A flame_params.json file, or a sequence folder holding one -> PoseSequence."""
    expression, pose = read_parameters(path)
    return PoseSequence(str(path), expression, pose)


class Player:
    """Timeline of a sequence: frame index, play/pause, loop, frames per second."""

    def __init__(self, sequence: PoseSequence, fps: float = DEFAULT_FPS, loop: bool = True):
        self.sequence, self.fps, self.loop = sequence, float(fps), loop
        self.frame = 0
        self.playing = False
        self._start_time = 0.0
        self._start_frame = 0

    def play(self, now: float) -> None:
        if self.frame >= len(self.sequence) - 1 and not self.loop:
            self.frame = 0
        self.playing, self._start_time, self._start_frame = True, now, self.frame

    def pause(self) -> None:
        self.playing = False

    def seek(self, frame: int, now: float) -> None:
        self.frame = int(np.clip(frame, 0, len(self.sequence) - 1))
        self._start_time, self._start_frame = now, self.frame

    def tick(self, now: float) -> bool:
        """Advance by wall-clock time; True when the frame changed."""
        if not self.playing:
            return False
        n = len(self.sequence)
        f = self._start_frame + int((now - self._start_time) * self.fps)
        if f >= n:
            if self.loop:
                f %= n
            else:
                f, self.playing = n - 1, False
        changed = f != self.frame
        self.frame = f
        return changed

    def state(self) -> AvatarState:
        return self.sequence.state(self.frame)
