"""The paper's baselines, selected with `imavatar train --method ...`: C-Net, Fwd-Skin, B-Morph and
D-Net (Sec. 4.2), each an ImplicitAvatar with another deformation module, and NerFACE (the real-data
comparison), a volumetric radiance field with its own renderer (baselines/nerface.py)."""
from __future__ import annotations

from ..errors import ImavatarError
from .avatars import BMorphAvatar, CNetAvatar, DNetAvatar, FwdSkinAvatar
from .nerface import NerfaceAvatar

# the Sec. 4.2 baselines: sphere-traced surfaces that differ from IMAvatar only in the deformation
SURFACE_BUILDERS = {"cnet": CNetAvatar, "fwdskin": FwdSkinAvatar, "bmorph": BMorphAvatar, "dnet": DNetAvatar}
BASELINES = tuple(SURFACE_BUILDERS)
BUILDERS = {**SURFACE_BUILDERS, "nerface": NerfaceAvatar}
ALL_BASELINES = tuple(BUILDERS)


def build_baseline(method: str, head, config):
    """An untrained baseline avatar: method in ALL_BASELINES, head a MorphableHead, config a FieldsConfig."""
    if method not in BUILDERS:
        raise ImavatarError(f"--method: unknown baseline '{method}', expected one of {list(ALL_BASELINES)}")
    return BUILDERS[method](head, config)


__all__ = ["BASELINES", "ALL_BASELINES", "build_baseline", "CNetAvatar", "FwdSkinAvatar", "BMorphAvatar", "DNetAvatar",
           "NerfaceAvatar"]
