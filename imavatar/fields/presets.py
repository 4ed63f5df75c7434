"""Network sizes as configuration: the paper's sizes and a preset for a 2-core CPU.

Everything here is plain dataclasses so a checkpoint can store it as a dict.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

from ..errors import ImavatarError, check_choices, check_options, choice
from .template_prior import PRIOR_SAMPLINGS
from .template_sdf import SDF_GRADIENTS

ENCODINGS = ("frequency", "hashgrid")  # GeometryConfig.encoding


@dataclass
class GeometryConfig:
    n_layers: int = 8
    """hidden layers of the SDF MLP"""
    hidden: int = 512
    """width of each hidden layer"""
    feature_dim: int = 256
    """length of the feature vector handed to the texture field"""
    n_freqs: int = 6
    """positional-encoding frequencies of the canonical point"""
    sphere_radius: float = 0.6
    """geometric initialisation: the field starts as the sdf of this sphere (scaled units)"""
    latent_dim: int = 0
    """per-frame latent code length (0 = none)"""
    weight_norm: bool = True
    """weight normalisation on every layer (IDR)"""
    encoding: str = "frequency"
    """input of the MLP: 'frequency' = [x, PE(x)]; 'hashgrid' = [x, PE(x), hash features] (few n_freqs then)"""
    hash_levels: int = 16
    """hashgrid: number of resolution levels"""
    hash_features: int = 2
    """hashgrid: features stored per grid vertex and level"""
    hash_log2_size: int = 16
    """hashgrid: log2 of the rows per hashed level (coarse levels that fit are stored densely)"""
    hash_base_resolution: int = 16
    """hashgrid: cells per axis of the coarsest level"""
    hash_growth: float = 1.3
    """hashgrid: resolution factor between consecutive levels"""
    hash_bound: float = 1.2
    """hashgrid: the grids cover the cube [-bound, bound]^3 (scaled units; the tracer's bounding sphere)"""
    hash_coarse_levels: int = 4
    """hashgrid: levels open at training progress 0 (coarse-to-fine; the trainer calls set_progress)"""
    template_sdf: int = 0
    """grid resolution of the template's signed distance added to the learned sdf (0 = none: the
    network alone, as in the paper)"""
    template_sdf_parts: bool = False
    """the template's small closed parts (the eyeballs) on finer grids of their own, the sdf being
    the minimum when queried (fields/template_sdf.py); off: every part on the one grid"""
    template_sdf_smooth: int = 0
    """levels of Loop subdivision of the template before its sdf is baked (0: its flat facets, whose
    normals are a few degrees off the smooth shading normals a renderer and a real face show)"""
    template_sdf_gradient: str = choice("cell", SDF_GRADIENTS)
    """the template sdf's derivative (its normals): 'cell' the derivative of the trilinear blend (what
    checkpoints written before this choice used), 'node' the blend of the grid's node gradients
    (fields/template_sdf.py)"""
    template_sdf_face: float = 0.0
    """with template_sdf_parts: the inner face on a finer grid of its own, its cell this fraction of the
    main grid's (0 = none, what checkpoints written before it have)"""
    softplus_beta: float = 100.0
    """sharpness of the MLP's Softplus (IDR's 100: nearly a ReLU, whose gradient, the normal, changes
    abruptly across each unit's kink; a residual over the template sdf can be smoother)"""
    residual_scale: float = 1.0
    """with the template sdf: the network's sdf is scaled by this before the template's is added,
    so below 1 the surface moves slower than the features the texture reads"""
    residual_on_parts: bool = True
    """with the template sdf's part grids: False fades the network's sdf out over the small parts' boxes
    (the eyeballs and the lids round them), which keep the template's surface (True: the residual acts
    everywhere, what checkpoints written before this option have)"""

    def __post_init__(self):
        if self.encoding not in ENCODINGS:
            raise ImavatarError(f"geometry config: encoding must be one of {list(ENCODINGS)}, got '{self.encoding}'")
        if not self.softplus_beta > 0:
            raise ImavatarError(f"geometry config: softplus_beta must be positive, got {self.softplus_beta}")


@dataclass
class DeformationConfig:
    n_layers: int = 4
    """hidden layers of the deformation MLP"""
    hidden: int = 128
    """width of each hidden layer"""
    temperature: float = 20.0
    """skinning weights are softmax(temperature * logits)"""
    template_prior: int = 0
    """grid resolution of the template's E, P, W added to the learned ones (0 = none: the
    network alone, as in the paper)"""
    prior_sampling: str = choice("vertex", PRIOR_SAMPLINGS)
    """how the prior grid's nodes take the template's values: 'vertex' the nearest vertex (what
    checkpoints written before this choice used), 'surface' the nearest surface point
    (fields/template_prior.py)"""


@dataclass
class TextureConfig:
    n_layers: int = 4
    """hidden layers of the texture MLP"""
    hidden: int = 512
    """width of each hidden layer"""
    n_freqs: int = 6
    """positional-encoding frequencies of the canonical point"""
    bottleneck: int = 8
    """expression (50) + jaw pose (3) are squeezed to this many values"""
    weight_norm: bool = True
    """weight normalisation on every layer"""
    shading: str = choice("none", ("none", "sh"))
    """none: the MLP's output is the colour and it sees the deformed normal (Eq. 7); sh: it is an
    albedo, not given the normal, times a learned spherical-harmonics irradiance of the normal,
    so the images' shading can only be explained by the geometry"""
    encoding: str = choice("frequency", ("frequency", "hashgrid"))
    """input of the MLP for the canonical point: 'frequency' = PE(x) (Eq. 7); 'hashgrid' = [PE(x),
    multiresolution hash features of x], whose fine levels can hold pores, lashes and strands that
    a small MLP over PE(x) reaches only after many steps"""
    hash_levels: int = 16
    """hashgrid: number of resolution levels (all open from the start)"""
    hash_features: int = 2
    """hashgrid: features stored per grid vertex and level"""
    hash_log2_size: int = 17
    """hashgrid: log2 of the rows per hashed level (the surface is 2-D, so collisions stay rare)"""
    hash_base_resolution: int = 16
    """hashgrid: cells per axis of the coarsest level"""
    hash_growth: float = 1.35
    """hashgrid: resolution factor between levels (16 levels from 16: finest 1443 cells over 2.4 units,
    about one 256 px pixel of a head that fills the frame)"""
    hash_bound: float = 1.2
    """hashgrid: the grids cover the cube [-bound, bound]^3 (scaled units; the tracer's bounding sphere)"""


@dataclass
class FieldsConfig:
    name: str = "paper"
    geometry: GeometryConfig = field(default_factory=GeometryConfig)
    deformation: DeformationConfig = field(default_factory=DeformationConfig)
    texture: TextureConfig = field(default_factory=TextureConfig)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "config") -> "FieldsConfig":
        def build(kind, values):
            check_options(kind, values, source)
            built = kind(**values)
            check_choices(built)
            return built

        data = dict(data)
        out = cls(
            name=str(data.pop("name", "custom")),
            geometry=build(GeometryConfig, data.pop("geometry", {})),
            deformation=build(DeformationConfig, data.pop("deformation", {})),
            texture=build(TextureConfig, data.pop("texture", {})),
        )
        if data:
            raise ImavatarError(f"{source}: unknown fields section(s) {sorted(data)}")
        return out

def paper() -> FieldsConfig:
    """The paper's sizes: 8x512 geometry, 4x128 deformer, 4x512 texture."""
    return FieldsConfig(name="paper")


def cpu() -> FieldsConfig:
    """Small networks for a 2-core CPU (see benchmarks/bench_tracer.py for timings)."""
    return FieldsConfig(
        name="cpu",
        # 4 frequencies, not 6: within a CPU budget the canonical surface stays smoother
        # (test normal error 35 vs 42 degrees after 4 minutes, docs/design-notes.md)
        geometry=GeometryConfig(n_layers=4, hidden=128, feature_dim=32, n_freqs=4),
        deformation=DeformationConfig(n_layers=3, hidden=64),
        # 8 frequencies, not 6: pupils, brows and lip edges are a few pixels wide. With the sdf's template
        # start the geometry features are smooth and no longer carry that detail for the texture (pale
        # eyes); 1500 steps on the detailed demo subject: training frames 31.7 against 26.0 dB,
        # test split 27.1 against 24.6 dB
        # shaded (albedo x a learned spherical-harmonics light of the normal): 1500 steps on the detailed
        # demo subject, test split 27.5 against 26.7 dB and 6.4 against 6.6 deg, training frames 31.3
        # against 30.3 dB (docs/design-notes.md)
        texture=TextureConfig(n_layers=3, hidden=128, n_freqs=8, shading="sh"),
    )


def cpu_hash() -> FieldsConfig:
    """The cpu preset with a hash-grid geometry (2x64 MLP over a 16-level grid): fitted to the built-in
    head's canonical surface for 60 s it reaches 5 deg face normal error where the cpu preset's
    positional-encoding MLP reaches 17 (benchmarks/bench_hashgrid.py)."""
    base = cpu()
    base.name = "cpu-hash"
    base.geometry = GeometryConfig(n_layers=2, hidden=64, feature_dim=32, n_freqs=0, encoding="hashgrid")
    return base


def cpu_tex() -> FieldsConfig:
    """The cpu preset with a hash-grid texture: the albedo MLP also reads multiresolution hash features
    of the canonical point (TextureConfig.encoding)."""
    base = cpu()
    base.name = "cpu-tex"
    base.texture.encoding = "hashgrid"
    return base


PRESETS = {"paper": paper, "cpu": cpu, "cpu-hash": cpu_hash, "cpu-tex": cpu_tex}


def preset(name: str, latent_dim: int = 0) -> FieldsConfig:
    """A named preset, optionally with a per-frame latent code of `latent_dim` values."""
    if name not in PRESETS:
        raise ImavatarError(f"--preset: unknown preset '{name}', expected one of {sorted(PRESETS)}")
    cfg = PRESETS[name]()
    cfg.geometry.latent_dim = int(latent_dim)
    return cfg
