"""Layer 3b: forward morphing and correspondence search behind one Deformer interface."""
from .base import Deformer, frames_of
from .broyden import BroydenResult, broyden
from .condition import SEARCH_BONES, Condition
from .morphing import MorphingDeformer
from .search import SearchConfig, blended_rotation_inverse, seeds_from_bones, select_min_sdf, solve_correspondences

__all__ = [
    "Deformer", "frames_of", "BroydenResult", "broyden", "SEARCH_BONES", "Condition", "MorphingDeformer",
    "SearchConfig", "blended_rotation_inverse", "seeds_from_bones", "select_min_sdf", "solve_correspondences",
]
