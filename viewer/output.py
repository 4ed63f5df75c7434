"""Screenshots, recordings (mp4 via imageio-ffmpeg, or a PNG folder) and posed-mesh export."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from imavatar.errors import ImavatarError
from imavatar.video_writer import VideoWriter

MESH_FORMATS = (".ply", ".obj", ".glb")


def save_png(path, pixels: np.ndarray) -> Path:
    """pixels [H, W, 3] uint8 -> PNG (folders are created)."""
    from PIL import Image

    path = Path(path)
    if path.suffix.lower() != ".png":
        raise ImavatarError(f"{path}: screenshots are PNG files; use a .png name")
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(np.ascontiguousarray(pixels)).save(path)
    return path


def next_free(folder, stem: str, suffix: str) -> Path:
    """folder/<stem>_0001<suffix>, the first number not taken."""
    folder = Path(folder)
    k = 1
    while (folder / f"{stem}_{k:04d}{suffix}").exists():
        k += 1
    return folder / f"{stem}_{k:04d}{suffix}"


class Recorder:
    """Frames to an .mp4 (H.264 through imageio-ffmpeg) or to numbered PNGs in a folder."""

    def __init__(self, path, fps: float = 25.0):
        self.path = Path(path)
        self.fps = float(fps)
        self.count = 0
        self._writer = None
        self.is_video = self.path.suffix.lower() == ".mp4"
        if self.path.suffix and not self.is_video:
            raise ImavatarError(f"{self.path}: record to an .mp4 file or to a folder of PNGs (a name without suffix)")
        if self.is_video:
            self._writer = VideoWriter(self.path, self.fps, block=2, fit="crop")  # H.264 needs even sides
        else:
            self.path.mkdir(parents=True, exist_ok=True)

    def add(self, pixels: np.ndarray) -> None:
        """pixels [H, W, 3] uint8; an mp4 crops odd sizes to even (H.264 needs even sides)."""
        if self.is_video:
            self._writer.add(pixels)
        else:
            save_png(self.path / f"{self.count + 1:05d}.png", pixels)
        self.count += 1

    def close(self) -> Path:
        if self._writer is not None:
            self._writer.close()
        return self.path


def export_mesh(path, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None) -> Path:
    """A posed mesh to .ply / .obj / .glb (by suffix) through trimesh."""
    import trimesh

    path = Path(path)
    if path.suffix.lower() not in MESH_FORMATS:
        raise ImavatarError(f"{path}: mesh export writes {list(MESH_FORMATS)}; got '{path.suffix or 'no suffix'}'")
    path.parent.mkdir(parents=True, exist_ok=True)
    kwargs = {}
    if colors is not None:
        rgba = np.concatenate([np.round(np.clip(colors, 0, 1) * 255), np.full((len(colors), 1), 255)], 1)
        kwargs["vertex_colors"] = rgba.astype(np.uint8)
    mesh = trimesh.Trimesh(vertices=np.asarray(vertices, np.float64), faces=np.asarray(faces), process=False, **kwargs)
    mesh.export(path)
    return path
