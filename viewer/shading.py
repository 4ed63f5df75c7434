"""The mesh view's lighting, shared by the GLSL shader (as uniforms) and the CPU reference.

Lightings (a source's `lighting`):
  fixed  Lambert lighting of the colour by a key light from the upper left and a headlight,
         both fixed in the camera frame, plus ambient (ground-truth heads, untextured meshes)
  sh     the avatar's learned irradiance: albedo times 9 spherical-harmonics coefficients per
         channel of the world-frame normal, the implicit render's formula (imavatar/fields/shading.py)
  none   the colours hold their shading (a texture field without SH light gives its radiance)
Surfaces seen from behind (inside the mouth) are lit with their normal flipped towards the viewer.
"""
from __future__ import annotations

import numpy as np

from imavatar.errors import ImavatarError
from imavatar.fields.shading import C0, C1, C2, C3, C4

LIGHTINGS = ("fixed", "sh", "none")  # shaders/mesh.glsl `lighting` 0, 1, 2
LIGHTING_TEXT = {"fixed": "fixed lights", "sh": "the avatar's learned SH light",
                 "none": "unlit (its colours hold the light)"}

AMBIENT = 0.30
KEY = 0.55
HEAD = 0.25
KEY_DIR = np.array([-0.4, 0.5, 0.77]) / np.linalg.norm([-0.4, 0.5, 0.77])  # camera frame, towards the light
HEAD_DIR = np.array([0.0, 0.0, 1.0])
BACKGROUND = (0.10, 0.11, 0.13)  # mesh and normal views; the normal view's data files use 0


def shade(albedo: np.ndarray, normal_cam: np.ndarray) -> np.ndarray:
    """albedo [..., 3] in [0, 1], unit camera-frame normals [..., 3] -> rgb [..., 3] in [0, 1]."""
    key = np.clip(normal_cam @ KEY_DIR, 0, None)[..., None]
    head = np.clip(normal_cam @ HEAD_DIR, 0, None)[..., None]
    return np.clip(albedo * (AMBIENT + KEY * key + HEAD * head), 0, 1)


# Y_k(n) = SH_SCALE[k] * polynomial_k(n), in the order of imavatar.fields.shading.sh_basis
SH_SCALE = np.array([C0, C1, C1, C1, C2, C2, C3, C2, C4])


def sh_uniform(coeffs: np.ndarray, where: str = "SH light") -> np.ndarray:
    """Learned SH coefficients [9, 3] -> the shader's `sh` [9, 3] float32 (each times its basis constant)."""
    coeffs = np.asarray(coeffs, np.float64)
    if coeffs.shape != (SH_SCALE.size, 3) or not np.isfinite(coeffs).all():
        raise ImavatarError(f"{where}: expected [9, 3] finite SH coefficients, got shape {list(coeffs.shape)}")
    return (coeffs * SH_SCALE[:, None]).astype(np.float32)


def normal_colour(normal_cam: np.ndarray) -> np.ndarray:
    """Camera-frame normals [..., 3] -> the data's normal-map colours (n + 1) / 2."""
    return 0.5 * (normal_cam + 1)
