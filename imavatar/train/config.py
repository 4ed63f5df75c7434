"""Training settings. Field docstrings double as the CLI help of `imavatar train`."""
from __future__ import annotations

from dataclasses import asdict, dataclass

from ..errors import ImavatarError, check_options


@dataclass
class TrainConfig:
    method: str = "imavatar"
    """imavatar, imavatar-unsup (no FLAME loss, the paper's 'Ours-'), a deformation baseline (cnet, fwdskin,
    bmorph, dnet) or nerface (a volume-rendered radiance field)"""
    preset: str = "cpu"
    """network sizes: 'cpu' (small, for a laptop CPU) or 'paper' (the paper's sizes)"""
    resolution: int = 64
    """training images are resized to this many pixels"""
    rays: int = 2048
    """rays per training step (the authors' batch)"""
    lr: float = 5e-4
    """Adam learning rate (the paper uses 1e-4 over days; short CPU runs need more)"""
    lr_half_life: int = 3000
    """steps after which the learning rate has halved (exponential decay)"""
    mask_weight: float = 2.0
    """lambda_M of Eq. 14"""
    mask_alpha: float = 50.0
    """occupancy = sigmoid(-alpha * sdf) in the mask loss"""
    flame_weight: float = 1.0
    """lambda_FL of Eq. 14; 0 disables the FLAME loss (the paper's 'Ours-')"""
    flame_e: float = 1000.0
    """lambda_e of Eq. 13"""
    flame_p: float = 1000.0
    """lambda_p of Eq. 13"""
    flame_w: float = 0.1
    """lambda_w of Eq. 13"""
    flame_max_distance: float = 0.1
    """points farther than this (scaled units) from the template get no FLAME pseudo-GT"""
    volume_w_weight: float = 1.0
    """skinning weights at the random volume points follow the nearest template vertex's
    (keeps W sane off the surface, where wrong weights create ghost correspondences)"""
    eikonal_weight: float = 0.1
    """IDR's eikonal regulariser on random canonical points"""
    eikonal_points: int = 512
    """random canonical points per step for the eikonal term"""
    tracer: str = "fast"
    """'fast' (mesh-seeded correspondences) or 'dense' (the reference ray marcher); nerface volume-renders"""
    mesh_refresh_every: int = 100
    """steps between coarse-mesh refreshes of the fast path"""
    mesh_resolution: int = 64
    """marching-cubes grid of the fast path's coarse mesh"""
    latent_dim: int = 0
    """per-frame latent code length for the geometry (0 = none; nerface always has one, 32 values by default)"""
    refine_pose: bool = False
    """learn per-frame corrections of the tracked pose and camera translation"""
    val_every: int = 250
    """steps between validation renders (RGB | normals | GT PNG)"""
    ckpt_every: int = 250
    """steps between checkpoints"""
    keep_checkpoints: int = 3
    """periodic checkpoint copies kept beside ckpt.pt"""
    seed: int = 0
    """random seed (ray sampling and initialisation)"""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict) -> "TrainConfig":
        check_options(cls, data, "training config")
        return cls(**data)

    def validate(self) -> None:
        if self.tracer not in ("fast", "dense"):
            raise ImavatarError(f"--tracer must be 'fast' or 'dense', got '{self.tracer}'")
        from .model_io import method_names
        if self.method not in method_names():
            raise ImavatarError(f"--method must be one of {list(method_names())}, got '{self.method}'")
        if self.preset not in ("cpu", "paper"):
            raise ImavatarError(f"--preset must be 'cpu' or 'paper', got '{self.preset}'")
        for name in ("resolution", "rays", "val_every", "ckpt_every", "mesh_refresh_every"):
            if getattr(self, name) < 1:
                raise ImavatarError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(self, name)}")
        if not self.lr > 0:
            raise ImavatarError(f"--lr must be positive, got {self.lr}")
