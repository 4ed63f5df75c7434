"""Every method `imavatar train --method` knows, in one registry (nerfstudio's method_configs.py).

    METHODS["imavatar"].build(head, fields_config)  -> an untrained avatar
    build_avatar(spec, "cpu", method="nerface")      -> the same from a HeadSpec and a preset
    make_renderer(avatar, "fast", tracer_config)     -> per-ray outputs for render_image

IMAvatar and IMAvatar without FLAME supervision are ImplicitAvatar (imavatar/models); C-Net,
Fwd-Skin, B-Morph and D-Net (Sec. 4.2) are ImplicitAvatar with another deformation module, and
NerFACE is a volumetric radiance field with its own renderer (imavatar/baselines).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

from .baselines import BMorphAvatar, CNetAvatar, DNetAvatar, FwdSkinAvatar, NerfaceAvatar
from .errors import ImavatarError
from .fields.presets import FieldsConfig, preset
from .models import ImplicitAvatar
from .morphable.head import MorphableHead
from .morphable.spec import HeadSpec
from .render.config import TracerConfig
from .render.renderer import Renderer


@dataclass(frozen=True)
class Method:
    name: str
    build: Callable  # (MorphableHead, FieldsConfig) -> avatar
    summary: str
    flame_supervision: bool = True  # trains with the FLAME losses (Eq. 13, or the method's own flame_loss)
    baseline: bool = False  # one of the paper's baselines
    surface: bool = True  # a sphere-traced surface (False: a volumetric field with its own renderer)


METHODS = {m.name: m for m in (
    Method("imavatar", ImplicitAvatar, "IMAvatar (the paper's method)"),
    Method("imavatar-unsup", ImplicitAvatar, "IMAvatar without FLAME supervision", flame_supervision=False),
    Method("cnet", CNetAvatar, "C-Net: inverse rigid head transform, geometry and texture conditioned on expression and pose", baseline=True),
    Method("fwdskin", FwdSkinAvatar, "Fwd-Skin: forward skinning weights only, correctives by conditioning", baseline=True),
    Method("bmorph", BMorphAvatar, "B-Morph: backward morphing with E, P, W predicted at the deformed point", baseline=True),
    Method("dnet", DNetAvatar, "D-Net: x_c = x_d + D(x_d, theta, psi)", baseline=True),
    Method("nerface", NerfaceAvatar, "NerFACE: a volumetric radiance field", baseline=True, surface=False),
)}
BASELINES = tuple(name for name, m in METHODS.items() if m.baseline)
SURFACE_BASELINES = tuple(name for name in BASELINES if METHODS[name].surface)


def get_method(name: str, option: str = "--method") -> Method:
    if name not in METHODS:
        raise ImavatarError(f"{option}: unknown method '{name}', expected one of {list(METHODS)}")
    return METHODS[name]


def build_avatar(spec: HeadSpec, preset_name: str, latent_dim: int = 0, device="cpu", method: str = "imavatar",
                 fields: FieldsConfig | None = None):
    """An untrained avatar of the given method (IMAvatar, or one of the paper's baselines)."""
    build = get_method(method).build
    config = fields if fields is not None else preset(preset_name, latent_dim)
    return build(MorphableHead(spec), config).to(device)


def make_renderer(avatar, tracer: str = "fast", config: TracerConfig | None = None):
    """The renderer of an avatar: its own when it brings one (volumetric baselines: `make_renderer`),
    else the sphere tracer with the given tracer ('fast' or 'dense'). Both give RayOutputs per ray
    and work with render_image."""
    own = getattr(avatar, "make_renderer", None)
    return own(config) if own is not None else Renderer(avatar, tracer, config)
