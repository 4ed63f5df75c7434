"""Layer 2: the IMAvatar data format, datasets, ray sampling and the synthetic generator.

The renderer and generator (gt_render.py, synth.py, trajectory.py) are imported on use.
"""
from .dataset import FrameDataset
from .format import Frame, Sequence, read_sequence, write_sequence
from .ray_sampling import RayBatch, all_rays, sample_rays
from .splits import Split, load_split, subsample_positions

__all__ = [
    "FrameDataset", "Frame", "Sequence", "read_sequence", "write_sequence", "RayBatch", "all_rays",
    "sample_rays", "Split", "load_split", "subsample_positions",
]
