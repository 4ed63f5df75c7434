"""Train/test splits: sequence folders under a root plus a subsample, as in the authors' configs.

subsample is an int step (every n-th frame), a [start, end] range of positions
(end exclusive, like Python's range) or an explicit list of positions of any other
length. As in the authors' loader it applies to the concatenation of the listed
sequences, in order; for one sequence that is simply its frame list.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..errors import ImavatarError
from .format import JSON_NAME, Sequence, read_sequence


@dataclass
class Split:
    """Frames chosen from one or more sequences."""

    sequences: list[Sequence]
    items: list[tuple[int, int]]  # (sequence index, frame position) per item, in order

    def __len__(self) -> int:
        return len(self.items)

    def frame(self, i: int):
        s, f = self.items[i]
        return self.sequences[s], f


def subsample_positions(n: int, subsample, where: str = "subsample") -> list[int]:
    """Positions 0..n-1 kept by `subsample` (int step | [start, end] | list of positions)."""
    if isinstance(subsample, bool):
        raise ImavatarError(f"{where}: expected an int step or a [start, end] list, got {subsample!r}")
    if isinstance(subsample, int):
        if subsample < 1:
            raise ImavatarError(f"{where}: step must be >= 1, got {subsample}")
        return list(range(0, n, subsample))
    if isinstance(subsample, (list, tuple)) and all(isinstance(s, int) and not isinstance(s, bool) for s in subsample):
        if len(subsample) == 2:
            start, end = subsample
            if not 0 <= start < end <= n:
                raise ImavatarError(f"{where}: range [{start}, {end}] must satisfy 0 <= start < end <= {n} "
                                    f"(the number of frames)")
            return list(range(start, end))
        if not subsample:
            raise ImavatarError(f"{where}: the list of positions is empty")
        bad = [s for s in subsample if not 0 <= s < n]
        if bad:
            raise ImavatarError(f"{where}: positions {bad[:5]} are outside [0, {n})")
        return list(subsample)
    raise ImavatarError(f"{where}: expected an int step, a [start, end] range or a list of positions, "
                        f"got {subsample!r}")


def load_split(root: str | Path, sequences: list[str], subsample=1, json_name: str = JSON_NAME,
               check_images: str = "header") -> Split:
    """Read root/<name> for every name and keep the frames picked by `subsample`."""
    if isinstance(sequences, str):
        sequences = [sequences]
    if not sequences:
        raise ImavatarError(f"{root}: a split needs at least one sequence folder")
    seqs = [read_sequence(Path(root) / str(name), json_name=json_name, check_images=check_images)
            for name in sequences]
    all_items = [(s, f) for s, seq in enumerate(seqs) for f in range(len(seq))]
    where = f"{root} {list(map(str, sequences))}: subsample"
    return Split(seqs, [all_items[p] for p in subsample_positions(len(all_items), subsample, where)])


def split_from_sequences(seqs: list[Sequence]) -> Split:
    """Every frame of already loaded sequences."""
    return Split(list(seqs), [(s, f) for s, seq in enumerate(seqs) for f in range(len(seq))])
