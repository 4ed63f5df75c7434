"""The viewer's orbit camera, in the data's camera convention (docs/conventions.md).

world_mat [3, 4] maps world to OpenGL-like camera coordinates (x right, y up, looking
down -z); intrinsics are [-fx/W, fy/H, cx/W, cy/H]. The default camera is the data's:
at (0, 0, 4) looking at the origin, with the focal the synthetic data would frame the
mesh with (fx = fy = f S, S the shorter image side: square pixels for any window shape).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from imavatar.data.camera import DEFAULT_DISTANCE, gl_projection
from imavatar.errors import ImavatarError

DEFAULT_FOCAL = 2.8  # fx / S; the viewer frames each mesh as the synthetic data does (framing_focal)
NEAR, FAR = 0.05, 100.0
PITCH_LIMIT = 89.0  # degrees; keeps the look-at basis well defined


@dataclass
class ViewCamera:
    """A camera for one viewport: extrinsic, normalised intrinsics and the pixel size."""

    world_mat: np.ndarray  # [3, 4] world -> camera
    intrinsics: np.ndarray  # [4] [-fx/W, fy/H, cx/W, cy/H]
    size: tuple[int, int]  # (W, H) pixels

    def K(self) -> np.ndarray:
        """[3, 3] pixel intrinsics for `size` (K00 < 0 as in the data format)."""
        W, H = self.size
        i = self.intrinsics
        return np.array([[i[0] * W, 0, i[2] * W], [0, i[1] * H, i[3] * H], [0, 0, 1]], np.float64)

    def resized(self, size: tuple[int, int]) -> "ViewCamera":
        """The same view at another resolution (normalised intrinsics are size-free)."""
        return ViewCamera(self.world_mat, self.intrinsics, (int(size[0]), int(size[1])))


def look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 1.0, 0.0)) -> np.ndarray:
    """[3, 4] world_mat of a camera at `eye` whose -z axis points at `target`."""
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    z = eye - target
    z /= np.linalg.norm(z)
    x = np.cross(up, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return np.concatenate([R, (-R @ eye)[:, None]], 1)


def view_matrix(world_mat: np.ndarray) -> np.ndarray:
    """[4, 4] GL view matrix; camera coordinates are already GL eye coordinates."""
    M = np.eye(4)
    M[:3] = world_mat
    return M


def projection_matrix(K: np.ndarray, size: tuple[int, int], near: float = NEAR, far: float = FAR) -> np.ndarray:
    """[4, 4] GL projection reproducing pixel = K X / Z with v downwards (the library's)."""
    W, H = size
    return gl_projection(K, H, W, near, far)


@dataclass
class OrbitCamera:
    """Orbits a target: yaw about +y, pitch about the camera's x axis (degrees)."""

    yaw: float = 0.0
    pitch: float = 0.0
    distance: float = DEFAULT_DISTANCE
    target: np.ndarray = field(default_factory=lambda: np.zeros(3))
    focal: float = DEFAULT_FOCAL

    def copy(self) -> "OrbitCamera":
        return OrbitCamera(self.yaw, self.pitch, self.distance, np.array(self.target, np.float64), self.focal)

    def key(self) -> tuple:
        return (self.yaw, self.pitch, self.distance, tuple(np.asarray(self.target, float)), self.focal)

    def eye(self) -> np.ndarray:
        y, p = math.radians(self.yaw), math.radians(self.pitch)
        offset = np.array([math.cos(p) * math.sin(y), math.sin(p), math.cos(p) * math.cos(y)])
        return np.asarray(self.target, np.float64) + self.distance * offset

    def world_mat(self) -> np.ndarray:
        return look_at(self.eye(), self.target)

    def intrinsics(self, size: tuple[int, int]) -> np.ndarray:
        W, H = size
        S = min(W, H)
        return np.array([-self.focal * S / W, self.focal * S / H, 0.5, 0.5], np.float64)

    def view(self, size: tuple[int, int]) -> ViewCamera:
        return ViewCamera(self.world_mat(), self.intrinsics(size), (int(size[0]), int(size[1])))

    # ---- interaction (pixel deltas of a mouse drag / wheel steps) ----
    def orbit(self, dx: float, dy: float, degrees_per_pixel: float = 0.3) -> None:
        self.yaw -= dx * degrees_per_pixel
        self.pitch = float(np.clip(self.pitch + dy * degrees_per_pixel, -PITCH_LIMIT, PITCH_LIMIT))

    def pan(self, dx: float, dy: float, viewport_height: int) -> None:
        """Move the target so the scene follows the mouse at the target's depth."""
        R = self.world_mat()[:, :3]
        per_pixel = self.distance / (self.focal * max(viewport_height, 1))
        self.target = np.asarray(self.target, np.float64) + per_pixel * (-dx * R[0] + dy * R[1])

    def zoom(self, steps: float) -> None:
        self.distance = float(np.clip(self.distance * 0.9 ** steps, 0.3, 50.0))


def framing_focal(vertices: np.ndarray) -> float:
    """fx / S with which the synthetic data frames this mesh from the default camera."""
    from imavatar.data.synth import SynthConfig, synthetic_intrinsics

    return float(synthetic_intrinsics(np.asarray(vertices), SynthConfig().fill)[1])


def parse_camera(text: str | None, focal: float = DEFAULT_FOCAL) -> OrbitCamera:
    """'yaw,pitch,dist' (degrees, degrees, scene units) -> OrbitCamera; None -> default."""
    if text is None:
        return OrbitCamera(focal=focal)
    parts = text.split(",")
    try:
        yaw, pitch, dist = (float(p) for p in parts)
    except ValueError:
        raise ImavatarError(f"--camera: expected yaw,pitch,dist (degrees, degrees, distance), got '{text}'") from None
    if not all(math.isfinite(v) for v in (yaw, pitch, dist)) or dist <= 0:
        raise ImavatarError(f"--camera: values must be finite with dist > 0, got '{text}'")
    if abs(pitch) > PITCH_LIMIT:
        raise ImavatarError(f"--camera: pitch must be within +-{PITCH_LIMIT:g} degrees, got {pitch:g}")
    return OrbitCamera(yaw=yaw, pitch=pitch, distance=dist, focal=focal)
