"""Triangle-id images of a mesh seen by a camera.

`GLRasterizer` rasterises with moderngl, on a headless EGL context (one per process,
made on first use) or on a context the caller already has (a viewer window's: one
process must not mix EGL and GLX contexts); `CPURasterizer` casts one ray per pixel centre against every
triangle, the slow reference it is tested against (and a fallback for tiny meshes).
Both follow the camera conventions of docs/conventions.md; pixel centres sit at
integer + 0.5, as in OpenGL.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from ..data.camera import gl_projection, pixel_grid, pixel_rays, world_to_camera
from ..errors import ImavatarError
from ..gl import egl_context, load_program
from .raycast import raycast_bruteforce

def _check(verts: Tensor, faces: Tensor, world_mat: Tensor, K: Tensor) -> None:
    if verts.dim() != 2 or verts.shape[1] != 3:
        raise ImavatarError(f"rasterizer: vertices must be [V, 3], got {list(verts.shape)}")
    if faces.dim() != 2 or faces.shape[1] != 3:
        raise ImavatarError(f"rasterizer: faces must be [F, 3], got {list(faces.shape)}")
    if tuple(world_mat.shape) != (3, 4) or tuple(K.shape) != (3, 3):
        raise ImavatarError(f"rasterizer: world_mat must be [3, 4] and K [3, 3], got "
                            f"{list(world_mat.shape)} and {list(K.shape)}")


class GLRasterizer:
    _ctx = None  # the process's headless context

    @classmethod
    def headless_context(cls):
        if cls._ctx is None:
            cls._ctx = egl_context("rasterizer", hint="use rasterizer='cpu'")
        return cls._ctx

    def __init__(self, ctx=None):
        """ctx: a moderngl context to draw with (default: the headless EGL one). Drawing
        binds its own framebuffer, then re-binds the one bound before; it leaves depth
        testing on and face culling off."""
        import moderngl
        self._mgl = moderngl
        self.ctx = ctx if ctx is not None else self.headless_context()
        self.prog = load_program(self.ctx, "triangle_ids")
        self._fbo_size = None
        self.fbo = None

    def _framebuffer(self, H: int, W: int):
        if self._fbo_size != (H, W):
            ctx = self.ctx
            if self.fbo is not None:
                for obj in (self.fbo, self.tex, self.depth):
                    obj.release()
            self.tex = ctx.texture((W, H), 1, dtype="i4")
            self.depth = ctx.depth_renderbuffer((W, H))
            self.fbo = ctx.framebuffer([self.tex], self.depth)
            self._fbo_size = (H, W)
        return self.fbo

    @torch.no_grad()
    def triangle_ids(self, verts: Tensor, faces: Tensor, world_mat: Tensor, K: Tensor, H: int, W: int) -> Tensor:
        """verts: [V, 3] world, faces: [F, 3], world_mat: [3, 4], K: [3, 3]
        -> [H, W] long triangle index per pixel (-1 = none), on verts' device"""
        _check(verts, faces, world_mat, K)
        if faces.shape[0] == 0:
            return torch.full((H, W), -1, dtype=torch.long, device=verts.device)
        ctx, mgl = self.ctx, self._mgl
        previous, ours = ctx.fbo, self.fbo  # re-bind the caller's framebuffer afterwards, not ours
        cam = world_to_camera(verts[None].double(), world_mat[None].double())[0]
        depth = -cam[:, 2]
        near = max(float(depth.min()) * 0.5, 1e-4)
        far = max(float(depth.max()) * 1.5, near * 2)
        view = np.eye(4)
        view[:3] = world_mat.double().cpu().numpy()
        mvp = gl_projection(K.double().cpu().numpy(), H, W, near, far) @ view
        vbo = ctx.buffer(verts.detach().float().cpu().numpy().astype("f4").tobytes())
        ibo = ctx.buffer(faces.cpu().numpy().astype("i4").tobytes())
        vao = ctx.vertex_array(self.prog, [(vbo, "3f", "in_pos")], index_buffer=ibo)
        fbo = self._framebuffer(H, W)
        fbo.use()
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        ctx.enable(mgl.DEPTH_TEST)
        ctx.disable(mgl.CULL_FACE)
        # GL wants column-major matrices
        self.prog["mvp"].write(mvp.T.astype("f4").tobytes())
        vao.render(mgl.TRIANGLES)
        ids = np.frombuffer(self.tex.read(), dtype=np.int32).reshape(H, W)[::-1]  # GL rows start at the bottom
        vao.release()
        vbo.release()
        ibo.release()
        if previous is not None and previous is not ours and previous is not fbo:
            previous.use()
        return torch.from_numpy(ids.astype(np.int64) - 1).to(verts.device)


class CPURasterizer:
    """One ray per pixel centre against every triangle (O(pixels x faces))."""

    @torch.no_grad()
    def triangle_ids(self, verts: Tensor, faces: Tensor, world_mat: Tensor, K: Tensor, H: int, W: int) -> Tensor:
        _check(verts, faces, world_mat, K)
        uv = pixel_grid(H, W, dtype=verts.dtype, device=verts.device)[None]
        o, d = pixel_rays(uv, world_mat[None].to(verts.dtype), K[None].to(verts.dtype))
        tri, _ = raycast_bruteforce(o[0], d[0], verts, faces)
        return tri.reshape(H, W)


def make_rasterizer(kind: str):
    if kind == "gl":
        return GLRasterizer()
    if kind == "cpu":
        return CPURasterizer()
    raise ImavatarError(f"tracer: unknown rasterizer '{kind}', expected 'gl' or 'cpu'")
