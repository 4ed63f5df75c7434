"""Ground-truth renderer of the synthetic benchmark: a vertex-coloured mesh, offscreen OpenGL (EGL).

One draw at `supersample` x the output size (odd) gives both
  - the image: Lambertian shading of the interpolated normal under fixed lights,
    box-filtered over the s x s samples of each pixel, composited on white;
  - the geometry at the pixel centres (the central sample of each s x s block):
    mask (silhouette), camera-frame normals and z-distance.
A second, full-screen pass resolves the s x s blocks on the GPU, so only output-size
images are read back (`resolve_reference` is the readable numpy version, the test oracle).
The camera follows docs/conventions.md (world_mat world -> OpenGL-like camera, K with K00 < 0).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import ImavatarError
from ..gl import egl_context, load_program
from ..mesh_utils import vertex_normals
from .camera import gl_projection

@dataclass
class Lights:
    """Directional lights fixed in the camera frame (x right, y up, z towards the viewer)."""

    directions: np.ndarray = field(default_factory=lambda: np.array(
        [[-0.45, 0.55, 1.0], [0.7, 0.1, 0.6], [0.0, -0.6, 0.8]], dtype=np.float64))  # [L, 3]
    powers: np.ndarray = field(default_factory=lambda: np.array([0.75, 0.3, 0.15]))  # [L]
    ambient: float = 0.2


@dataclass
class RenderOutput:
    rgb: np.ndarray  # [H, W, 3] float32 in [0, 1], anti-aliased, white background
    mask: np.ndarray  # [H, W] bool, silhouette at the pixel centres
    normal: np.ndarray  # [H, W, 3] float32 unit camera-frame normals facing the camera, 0 outside
    depth: np.ndarray  # [H, W] float32 z-distance (-Z_cam > 0), 0 outside


def resolve_reference(color: np.ndarray, geom: np.ndarray, s: int) -> RenderOutput:
    """The resolve in numpy: color, geom [s*H, s*W, 4] samples (top row first) -> RenderOutput."""
    H, W = color.shape[0] // s, color.shape[1] // s
    avg = color.reshape(H, s, W, s, 4).mean(axis=(1, 3))
    rgb = avg[..., :3] + (1.0 - avg[..., 3:4])  # composite on white
    centre = geom[s // 2::s, s // 2::s]
    coverage = color[s // 2::s, s // 2::s, 3]
    return _output(rgb, coverage, centre)


def _output(rgb: np.ndarray, coverage: np.ndarray, centre_geom: np.ndarray) -> RenderOutput:
    """Resolved [H, W] arrays -> RenderOutput (mask from the centre sample's coverage)."""
    mask = coverage > 0.5
    normal = np.where(mask[..., None], centre_geom[..., :3], 0.0)
    depth = np.where(mask, centre_geom[..., 3], 0.0)
    return RenderOutput(rgb=np.clip(rgb, 0, 1).astype(np.float32), mask=mask,
                        normal=normal.astype(np.float32), depth=depth.astype(np.float32))


class MeshRasterizer:
    """Renders meshes at (H, W); keeps one EGL context, program and framebuffer."""

    def __init__(self, size: int | tuple[int, int], supersample: int = 3, lights: Lights | None = None,
                 near: float = 0.1, far: float = 100.0):
        self.H, self.W = (size, size) if isinstance(size, int) else (int(size[0]), int(size[1]))
        if supersample < 1 or supersample % 2 == 0:
            raise ImavatarError(f"renderer: supersample must be an odd integer >= 1 (so a sample sits at each "
                                f"pixel centre), got {supersample}")
        self.s = supersample
        self.near, self.far = near, far
        self.ctx = egl_context("renderer")
        self.prog = load_program(self.ctx, "gt_mesh")
        self.lights = lights = lights or Lights()
        self._set_lights(lights)
        sH, sW = self.H * self.s, self.W * self.s
        self.color_tex = self.ctx.texture((sW, sH), 4, dtype="f4")
        self.geom_tex = self.ctx.texture((sW, sH), 4, dtype="f4")
        self.depth_rb = self.ctx.depth_renderbuffer((sW, sH))
        self.fbo = self.ctx.framebuffer(color_attachments=[self.color_tex, self.geom_tex],
                                        depth_attachment=self.depth_rb)
        self.resolve_prog = load_program(self.ctx, "gt_resolve")  # s x s block -> pixel
        self.resolve_prog["color_samples"].value = 0
        self.resolve_prog["geom_samples"].value = 1
        self.resolve_prog["s"].value = self.s
        self.out_color = self.ctx.texture((self.W, self.H), 4, dtype="f4")
        self.out_geom = self.ctx.texture((self.W, self.H), 4, dtype="f4")
        self.out_fbo = self.ctx.framebuffer(color_attachments=[self.out_color, self.out_geom])
        tri = np.array([[-1.0, -1.0], [3.0, -1.0], [-1.0, 3.0]], dtype=np.float32)  # covers the screen
        self._quad_vbo = self.ctx.buffer(tri.tobytes())
        self._quad = self.ctx.vertex_array(self.resolve_prog, [(self._quad_vbo, "2f", "in_xy")])
        self._vbo = self._ibo = self._vao = None
        self._shape = None
        self._flat_fbo = None  # output-size targets of render_flat, made on first use

    def _set_lights(self, lights: Lights) -> None:
        d = np.asarray(lights.directions, dtype=np.float64)
        p = np.asarray(lights.powers, dtype=np.float64)
        if d.ndim != 2 or d.shape[1] != 3 or len(d) > 4 or len(p) != len(d):
            raise ImavatarError("renderer: lights must be up to 4 directions [L, 3] with L powers")
        d = d / np.linalg.norm(d, axis=1, keepdims=True)
        dirs = np.zeros((4, 3), dtype=np.float32)
        powers = np.zeros(4, dtype=np.float32)
        dirs[:len(d)], powers[:len(p)] = d, p
        self.prog["light_dir"].write(dirs.tobytes())
        self.prog["light_power"].write(powers.tobytes())
        self.prog["ambient"].value = float(lights.ambient)

    def _buffers(self, n_verts: int, faces: np.ndarray) -> None:
        key = (n_verts, faces.shape[0], hash(faces.tobytes()))
        if self._shape == key:
            return
        for obj in (self._vao, self._vbo, self._ibo):
            if obj is not None:
                obj.release()
        self._vbo = self.ctx.buffer(reserve=n_verts * 9 * 4)
        self._ibo = self.ctx.buffer(np.ascontiguousarray(faces, dtype=np.int32).tobytes())
        self._vao = self.ctx.vertex_array(self.prog, [(self._vbo, "3f 3f 3f", "in_pos", "in_normal", "in_color")],
                                          index_buffer=self._ibo, index_element_size=4)
        self._shape = key

    def _upload(self, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, world_mat: np.ndarray,
                K: np.ndarray) -> None:
        vertices = np.asarray(vertices, dtype=np.float64)
        faces = np.asarray(faces, dtype=np.int64)
        R, t = np.asarray(world_mat, np.float64)[:3, :3], np.asarray(world_mat, np.float64)[:3, 3]
        cam = vertices @ R.T + t
        normals = vertex_normals(vertices, faces).astype(np.float32).astype(np.float64) @ R.T
        data = np.concatenate([cam, normals, np.asarray(colors, np.float64)], 1).astype(np.float32)
        self._buffers(len(vertices), faces)
        self._vbo.write(data.tobytes())
        P = gl_projection(np.asarray(K, np.float64), self.H, self.W, self.near, self.far)
        self.prog["proj"].write(P.T.astype(np.float32).tobytes())  # GL matrices are column-major

    def render(self, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, world_mat: np.ndarray,
               K: np.ndarray, resolve_on_gpu: bool = True) -> RenderOutput:
        """vertices [V, 3] world, faces [F, 3], colors [V, 3] in [0, 1], world_mat [3, 4],
        K [3, 3] in pixels of the output size. resolve_on_gpu=False reads every sample back
        and resolves with `resolve_reference` (slow; the oracle)."""
        self._upload(vertices, faces, colors, world_mat, K)
        self.fbo.use()
        self.fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self.ctx.enable(self.ctx.DEPTH_TEST)
        self.ctx.disable(self.ctx.CULL_FACE)
        self._vao.render()
        if not resolve_on_gpu:
            return resolve_reference(self._read(self.color_tex), self._read(self.geom_tex), self.s)
        self.out_fbo.use()
        self.ctx.disable(self.ctx.DEPTH_TEST)
        self.color_tex.use(location=0)
        self.geom_tex.use(location=1)
        self._quad.render()
        color = self._read(self.out_color)  # [H, W, 4]
        return _output(color[..., :3], color[..., 3], self._read(self.out_geom))

    def render_flat(self, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, world_mat: np.ndarray,
                    K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The colours themselves, unlit and one sample per pixel centre (labels, ids): -> colour [H, W, 3]
        float32 and coverage [H, W] bool. Arguments as for render()."""
        if self._flat_fbo is None:
            self._flat_color = self.ctx.texture((self.W, self.H), 4, dtype="f4")
            self._flat_geom = self.ctx.texture((self.W, self.H), 4, dtype="f4")
            self._flat_depth = self.ctx.depth_renderbuffer((self.W, self.H))
            self._flat_fbo = self.ctx.framebuffer(color_attachments=[self._flat_color, self._flat_geom],
                                                  depth_attachment=self._flat_depth)
        self._upload(vertices, faces, colors, world_mat, K)
        self._set_lights(Lights(directions=np.array([[0.0, 0.0, 1.0]]), powers=np.zeros(1), ambient=1.0))
        try:
            self._flat_fbo.use()
            self._flat_fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
            self.ctx.enable(self.ctx.DEPTH_TEST)
            self.ctx.disable(self.ctx.CULL_FACE)
            self._vao.render()
            color = self._read(self._flat_color)
        finally:
            self._set_lights(self.lights)
        return color[..., :3].copy(), color[..., 3] > 0.5

    def _read(self, tex) -> np.ndarray:
        sW, sH = tex.size
        arr = np.frombuffer(tex.read(), dtype=np.float32).reshape(sH, sW, 4)
        return arr[::-1]  # GL rows start at the bottom; images start at the top

    def close(self) -> None:
        if getattr(self, "ctx", None) is not None:
            self.ctx.release()
            self.ctx = None

    def __enter__(self) -> "MeshRasterizer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
