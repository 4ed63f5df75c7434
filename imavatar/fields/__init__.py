"""Layer 3a: the implicit fields (geometry, deformation, texture) and their configuration."""
from .analytic import BlobSDF, SphereSDF
from .deformation import DeformationField, DeformationOutputs
from .encoding import PositionalEncoding
from .geometry import GeometryField
from .hashgrid import HashGridEncoding
from .presets import PRESETS, DeformationConfig, FieldsConfig, GeometryConfig, TextureConfig, preset
from .texture import TextureField

__all__ = [
    "BlobSDF", "SphereSDF", "DeformationField", "DeformationOutputs", "PositionalEncoding", "GeometryField",
    "HashGridEncoding",
    "PRESETS", "DeformationConfig", "FieldsConfig", "GeometryConfig", "TextureConfig", "preset", "TextureField",
]
