"""Layer 5: the avatar model (the three fields, the deformer and the morphable head in one module)
and the paper's training objectives on its per-ray outputs. The baselines build on these
(imavatar/baselines); imavatar/methods.py names every method."""
from .implicit import HeadDriven, ImplicitAvatar

__all__ = ["HeadDriven", "ImplicitAvatar"]
