"""The mesh view's lighting, shared by the GLSL shader (as uniforms) and the CPU reference.

Lambert lighting of the vertex colour by a key light from the upper left and a
headlight, both fixed in the camera frame, plus ambient. Surfaces seen from behind
(inside the mouth) are lit with their normal flipped towards the viewer.
"""
from __future__ import annotations

import numpy as np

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


def normal_colour(normal_cam: np.ndarray) -> np.ndarray:
    """Camera-frame normals [..., 3] -> the data's normal-map colours (n + 1) / 2."""
    return 0.5 * (normal_cam + 1)
