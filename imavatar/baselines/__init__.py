"""The paper's baselines (Sec. 4.2): C-Net, Fwd-Skin, B-Morph and D-Net, selected with
`imavatar train --method ...`; each is an ImplicitAvatar with another deformation module."""
from __future__ import annotations

from ..errors import ImavatarError
from .avatars import BMorphAvatar, CNetAvatar, DNetAvatar, FwdSkinAvatar

BUILDERS = {"cnet": CNetAvatar, "fwdskin": FwdSkinAvatar, "bmorph": BMorphAvatar, "dnet": DNetAvatar}
BASELINES = tuple(BUILDERS)


def build_baseline(method: str, head, config):
    """An untrained baseline avatar: method in BASELINES, head a MorphableHead, config a FieldsConfig."""
    if method not in BUILDERS:
        raise ImavatarError(f"--method: unknown baseline '{method}', expected one of {list(BASELINES)}")
    return BUILDERS[method](head, config)


__all__ = ["BASELINES", "build_baseline", "CNetAvatar", "FwdSkinAvatar", "BMorphAvatar", "DNetAvatar"]
