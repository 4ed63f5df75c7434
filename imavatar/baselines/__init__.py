"""The paper's baselines, selected with `imavatar train --method ...` (registered in imavatar/methods.py):
C-Net, Fwd-Skin, B-Morph and D-Net (Sec. 4.2), each an ImplicitAvatar with another deformation module,
and NerFACE (the real-data comparison), a volumetric radiance field with its own renderer
(baselines/nerface.py)."""
from .avatars import BMorphAvatar, CNetAvatar, DNetAvatar, FwdSkinAvatar
from .nerface import NerfaceAvatar

__all__ = ["CNetAvatar", "FwdSkinAvatar", "BMorphAvatar", "DNetAvatar", "NerfaceAvatar"]
