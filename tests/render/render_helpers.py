"""Helpers shared by the render tests (a module of its own: conftest names collide across folders)."""
import torch

from imavatar.models import ImplicitAvatar


def tiny_float64_avatar(toy_head, seed: int, skin_std: float, blend_std: float) -> ImplicitAvatar:
    """A 2-layer float64 avatar with random (non-trivial) skinning and blendshapes,
    small enough for central finite differences."""
    from imavatar.fields import DeformationConfig, FieldsConfig, GeometryConfig, TextureConfig

    torch.manual_seed(seed)
    cfg = FieldsConfig("tiny", GeometryConfig(n_layers=2, hidden=16, feature_dim=4, n_freqs=2),
                       DeformationConfig(n_layers=2, hidden=16), TextureConfig(n_layers=2, hidden=16, n_freqs=2))
    av = ImplicitAvatar(toy_head.double(), cfg).double()
    with torch.no_grad():
        av.deformer.field.skinning.weight.normal_(0, skin_std)
        av.deformer.field.blendshapes.weight.normal_(0, blend_std)
    return av
