"""The one render path of the viewer: a Renderer drawing into an offscreen framebuffer.

The window blits that framebuffer to the screen (and draws the widgets over it), the
headless mode reads it back; so both show the same pixels for the same state.

Per state change, two GPU passes run over the drawn vertices (shaders/skin.glsl: Eq. 5;
shaders/normals.glsl: vertex normals), writing float textures that are copied into vertex
buffers on the GPU; then shaders/mesh.glsl draws the mesh. A textured mesh draws its UV
charts' vertices, several of which copy one mesh vertex at a seam: each copy carries that
vertex's fields and gets its normal from the faces around it, so the copies move and shade
as one. Camera changes only redraw. The implicit view shows a CPU image (shaders/image.glsl).

Mesh views: "mesh" lit as the source says (shading.LIGHTINGS: the learned SH light of a
textured checkpoint, fixed lights otherwise), "normals" the camera-frame shading normals,
"albedo" the colours unlit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from imavatar.errors import ImavatarError
from imavatar.gl import load_program
from imavatar.morphable import N_EXPR, N_POSE_FEATURES

from . import shading
from .camera import OrbitCamera, ViewCamera, projection_matrix, view_matrix
from .geometry import closed_orientation, copied_corner_pairs, first_copies, pack_texels
from .params import AvatarState
from .source import AvatarSource, ImplicitImage

VIEWS = ("mesh", "implicit", "normals", "albedo", "side")
MESH_MODES = {"mesh": 0, "normals": 1, "albedo": 2}  # shaders/mesh.glsl MODE of each mesh view
IMPLICIT_CHANNELS = ("rgb", "normal")
# texture maps: bilinear in the nearest mip level. In software GL (llvmpipe) trilinear filtering costs
# a third more per frame, anisotropic filtering more than halves the frame rate
MAP_FILTER = "LINEAR_MIPMAP_NEAREST"
TEXTURE_WIDTH_LOG2 = 10
TEXTURE_WIDTH = 1 << TEXTURE_WIDTH_LOG2  # texels per row of every per-vertex texture (shaders/normals.glsl)


def view_layout(view: str, size: tuple[int, int]) -> list[tuple[str, tuple[int, int, int, int]]]:
    """[(what, (x, y, w, h))] viewports of a view, in GL window coordinates (origin bottom left).

    'side' puts the implicit render on the left half and the (lit) mesh on the right.
    """
    if view not in VIEWS:
        raise ImavatarError(f"--view: unknown view '{view}', expected one of {list(VIEWS)}")
    W, H = size
    if view == "side":
        half = W // 2
        return [("implicit", (0, 0, half, H)), ("mesh", (half, 0, W - half, H))]
    return [(view, (0, 0, W, H))]


def implicit_size(viewport: tuple[int, int], resolution: int) -> tuple[int, int]:
    """Pixel size of an implicit render for a viewport: the longer side gets `resolution`."""
    w, h = viewport
    s = resolution / max(w, h)
    return max(1, round(w * s)), max(1, round(h * s))


def implicit_display(image: ImplicitImage, channel: str) -> np.ndarray:
    """An implicit render as the 8-bit picture the view shows: [h, w, 3] uint8."""
    if channel not in IMPLICIT_CHANNELS:
        raise ImavatarError(f"implicit channel must be one of {list(IMPLICIT_CHANNELS)}, got '{channel}'")
    colour = image.rgb if channel == "rgb" else shading.normal_colour(image.normal)
    out = np.where(image.mask[..., None], colour, np.asarray(shading.BACKGROUND))
    return np.round(np.clip(out, 0, 1) * 255).astype(np.uint8)


@dataclass
class _Targets:
    size: tuple[int, int]
    output: object  # framebuffer with a texture colour attachment (what is shown / read)
    draw: object  # framebuffer drawn into (multisampled, or the output itself)


class Renderer:
    """Draws an avatar source's mesh (and implicit images) into an offscreen framebuffer."""

    def __init__(self, ctx, source: AvatarSource, samples: int = 0, shader_folder=None, cull: bool | None = None):
        """cull: skip triangles facing away; None = exactly when the mesh is closed and consistently
        oriented (then no back face can be seen from outside and the image is the same, drawn faster)."""
        import moderngl

        self.ctx, self.source, self.samples = ctx, source, int(samples)
        self._mgl = moderngl
        mesh = source.mesh()
        self.num_vertices, self.num_faces = mesh.num_vertices, len(mesh.faces)
        orientation = closed_orientation(mesh.vertices, mesh.faces)
        self.cull_face = None if cull is False or (cull is None and orientation == 0) else (
            "front" if orientation < 0 else "back")
        defines = {"WIDTH_LOG2": TEXTURE_WIDTH_LOG2}
        self.programs = {name: load_program(ctx, name, shader_folder, defines) for name in ("skin", "normals", "image")}
        if source.lighting not in shading.LIGHTINGS:
            raise ImavatarError(f"{source.name}: unknown lighting '{source.lighting}'")
        self.lighting = source.lighting
        self._upload_mesh(mesh)
        self._mesh_programs(source, shader_folder)
        self._state_key: bytes | None = None
        self._targets: _Targets | None = None
        self._image_tex = None
        self._image_id = None
        self._rest_normals()

    # ------------------------------------------------------------------ set-up
    def _texture(self, data: np.ndarray, size, components: int, dtype: str = "f4", layers: int | None = None):
        if layers is None:
            tex = self.ctx.texture(size, components, np.ascontiguousarray(data).tobytes(), dtype=dtype)
        else:
            tex = self.ctx.texture_array((*size, layers), components, np.ascontiguousarray(data).tobytes(), dtype=dtype)
        tex.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
        return tex

    def _mesh_programs(self, source: AvatarSource, shader_folder) -> None:
        """One mesh program (and vertex array) per mesh view, specialised to this source's lighting and
        texture; each keeps the uniforms it uses (shaders/mesh.glsl)."""
        uniforms = {"ambient": shading.AMBIENT, "key": shading.KEY, "head": shading.HEAD,
                    "key_dir": tuple(shading.KEY_DIR), "head_dir": tuple(shading.HEAD_DIR)}
        sh = shading.sh_uniform(source.sh_light, source.name) if self.lighting == "sh" else None
        self.mesh_programs, self.mesh_vaos = {}, {}
        for view, mode in MESH_MODES.items():
            p = load_program(self.ctx, "mesh", shader_folder, {
                "WIDTH_LOG2": TEXTURE_WIDTH_LOG2, "MODE": mode, "TEXTURED": int(self.textured),
                "LIGHTING": shading.LIGHTINGS.index(self.lighting)})
            for name, value in uniforms.items():
                if name in p:
                    p[name].value = value
            if sh is not None and "sh" in p:
                p["sh"].write(sh.tobytes())
            self.mesh_programs[view] = p
            # attributes a variant does not read are left out of its vertex array
            self.mesh_vaos[view] = self.ctx.vertex_array(p, self._mesh_buffers, self._index_buf, index_element_size=4,
                                                         skip_errors=True)

    def _map(self, image: np.ndarray | None):
        """A texture map [S, S, 3] uint8 with mipmaps (a 1-texel stand-in without one)."""
        if image is None:
            image = np.zeros((1, 1, 3), np.uint8)
        h, w = image.shape[:2]
        tex = self.ctx.texture((w, h), 3, np.ascontiguousarray(image, np.uint8).tobytes())
        tex.build_mipmaps()
        tex.filter = (getattr(self._mgl, MAP_FILTER), self._mgl.LINEAR)
        return tex

    def _upload_mesh(self, mesh) -> None:
        ctx, V = self.ctx, mesh.num_vertices
        # what is drawn: the mesh's vertices, or its UV charts' (each copying a mesh vertex); the
        # skinning and normal passes run over the drawn vertices, so they can be drawn as they are
        tex = mesh.texture
        self.textured = tex is not None
        self.texture_size = 0 if tex is None else tex.size
        copies = np.arange(V) if tex is None else np.asarray(tex.vertex, np.int64)
        self._first_copy = first_copies(copies, V)
        canonical, size = pack_texels(mesh.vertices[copies], TEXTURE_WIDTH)
        self.texel_size = size
        layered = lambda a: np.stack([pack_texels(a[copies, k], TEXTURE_WIDTH)[0] for k in range(a.shape[1])])  # noqa: E731
        weights = pack_texels(mesh.W[copies], TEXTURE_WIDTH)[0]
        ranges, pairs = copied_corner_pairs(mesh.faces, V, copies)
        pairs_packed, pairs_size = pack_texels(pairs, TEXTURE_WIDTH)
        self.tex = {
            "canonical_tex": self._texture(canonical, size, 3),
            "expr_tex": self._texture(layered(mesh.E), size, 3, layers=N_EXPR),
            "posedir_tex": self._texture(layered(mesh.P), size, 3, layers=N_POSE_FEATURES),
            "weights_tex": self._texture(weights[:, :4], size, 4),
            "weight4_tex": self._texture(weights[:, 4:], size, 1),
            "ranges_tex": self._texture(pack_texels(ranges, TEXTURE_WIDTH)[0], size, 2, "i4"),
            "pairs_tex": self._texture(pairs_packed, pairs_size, 2, "i4"),
        }
        self.skinned_tex = self._texture(np.zeros((size[1] * size[0], 4), np.float32), size, 4)
        self.normal_tex = self._texture(np.zeros((size[1] * size[0], 4), np.float32), size, 4)
        self.skin_fbo = ctx.framebuffer([self.skinned_tex])
        self.normal_fbo = ctx.framebuffer([self.normal_tex])
        n_texels = size[0] * size[1]
        self.position_buf = ctx.buffer(reserve=n_texels * 16)
        self.normal_buf = ctx.buffer(reserve=n_texels * 16)
        self.rest_normal_buf = ctx.buffer(reserve=n_texels * 16)
        uv = np.zeros((len(copies), 2)) if tex is None else tex.uv
        self.maps = {"albedo_map": self._map(None if tex is None else tex.albedo),
                     "normal_map": self._map(None if tex is None else tex.normal)}
        self._index_buf = ctx.buffer(np.asarray(mesh.faces if tex is None else tex.faces, "i4").tobytes())
        self._mesh_buffers = [
            (self.position_buf, "3f 4x", "in_position"),
            (self.normal_buf, "3f 4x", "in_normal"),
            (self.rest_normal_buf, "3f 4x", "in_rest_normal"),
            (ctx.buffer(np.asarray(uv, "f4").tobytes()), "2f", "in_uv"),
            (ctx.buffer(mesh.colors[copies].astype("f4").tobytes()), "3f", "in_color"),
        ]
        self.skin_vao = ctx.vertex_array(self.programs["skin"], [])
        self.normals_vao = ctx.vertex_array(self.programs["normals"], [])
        self.image_vao = ctx.vertex_array(self.programs["image"], [])

    def _bind(self, program, names_units) -> None:
        for unit, (name, tex) in enumerate(names_units):
            tex.use(unit)
            program[name].value = unit

    # ---------------------------------------------------------------- skinning
    def set_state(self, state: AvatarState) -> None:
        """Pose the mesh (skinning + normal passes), unless this exact state is already posed."""
        key = state.key()
        if key == self._state_key:
            return
        T, feat = self.source.deformation_transforms(state.expression, state.pose)
        self._pose(state.expression, feat, T)
        # GPU-side copies into the vertex buffers the mesh is drawn from
        self.skin_fbo.read_into(self.position_buf, components=4, dtype="f4")
        self.normal_fbo.read_into(self.normal_buf, components=4, dtype="f4")
        self._state_key = key

    def _rest_normals(self) -> None:
        """The canonical mesh's vertex normals (identity bones, no blendshape): what the normal map's
        canonical normals are turned from (shaders/mesh.glsl)."""
        self._pose(np.zeros(N_EXPR), np.zeros(N_POSE_FEATURES), np.tile(np.eye(4), (5, 1, 1)))
        self.normal_fbo.read_into(self.rest_normal_buf, components=4, dtype="f4")
        self._state_key = None

    def _pose(self, expression: np.ndarray, feat: np.ndarray, T: np.ndarray) -> None:
        """Skinning pass into skinned_tex, then the vertex normals into normal_tex."""
        p = self.programs["skin"]
        for name, values, count in (("expr", expression, N_EXPR), ("posef", feat, N_POSE_FEATURES)):
            active = np.nonzero(values)[0]
            index = np.zeros(count, np.int32)
            value = np.zeros(count, np.float32)
            index[:len(active)], value[:len(active)] = active, np.asarray(values, np.float32)[active]
            p[f"n_{name}"].value = len(active)
            p[f"{name}_index"].write(index.tobytes())
            p[f"{name}_value"].write(value.tobytes())
        p["bones"].write(np.ascontiguousarray(np.asarray(T, np.float32).transpose(0, 2, 1)).tobytes())  # column-major
        ctx = self.ctx
        ctx.disable(self._mgl.DEPTH_TEST | self._mgl.BLEND)
        self.skin_fbo.use()
        self._bind(p, [(n, self.tex[n]) for n in ("canonical_tex", "expr_tex", "posedir_tex", "weights_tex", "weight4_tex")])
        self.skin_vao.render(self._mgl.TRIANGLES, vertices=3)
        self.normal_fbo.use()
        self._bind(self.programs["normals"], [("skinned_tex", self.skinned_tex), ("ranges_tex", self.tex["ranges_tex"]),
                                              ("pairs_tex", self.tex["pairs_tex"])])
        self.normals_vao.render(self._mgl.TRIANGLES, vertices=3)

    def _read_vertices(self, buffer) -> np.ndarray:
        """A per-drawn-vertex buffer -> [V, 3] of the mesh's vertices (their first copies)."""
        return np.frombuffer(buffer.read(), np.float32).reshape(-1, 4)[self._first_copy, :3].copy()

    def posed_vertices(self) -> np.ndarray:
        """The skinned positions of the current state, read back. -> [V, 3]"""
        return self._read_vertices(self.position_buf)

    def posed_normals(self) -> np.ndarray:
        """The skinned vertex normals of the current state. -> [V, 3]"""
        return self._read_vertices(self.normal_buf)

    # ----------------------------------------------------------------- drawing
    def _ensure_targets(self, size: tuple[int, int]) -> _Targets:
        if self._targets is not None and self._targets.size == size:
            return self._targets
        if self._targets is not None:
            for fbo in {self._targets.output, self._targets.draw}:
                fbo.release()
        ctx = self.ctx
        W, H = size
        max_size = ctx.info["GL_MAX_RENDERBUFFER_SIZE"]
        if not (0 < W <= max_size and 0 < H <= max_size):
            raise ImavatarError(f"--size: {W}x{H} is outside what this OpenGL supports (1..{max_size})")
        colour = ctx.texture(size, 4)
        colour.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
        output = ctx.framebuffer([colour], ctx.depth_renderbuffer(size))
        if self.samples > 1:
            draw = ctx.framebuffer([ctx.renderbuffer(size, 4, samples=self.samples)],
                                   ctx.depth_renderbuffer(size, samples=self.samples))
        else:
            draw = output
        self._targets = _Targets(size, output, draw)
        return self._targets

    def _draw_mesh(self, camera: ViewCamera, view: str) -> None:
        p = self.mesh_programs[view]
        matrices = {"view": view_matrix(camera.world_mat), "proj": projection_matrix(camera.K(), camera.size)}
        for name, matrix in matrices.items():
            if name in p:
                p[name].write(matrix.T.astype("f4").tobytes())
        self._bind(p, [(name, tex) for name, tex in self.maps.items() if name in p])
        flags = self._mgl.DEPTH_TEST | (self._mgl.CULL_FACE if self.cull_face else 0)
        self.ctx.enable(flags)
        if self.cull_face:
            self.ctx.cull_face = self.cull_face
        self.mesh_vaos[view].render(self._mgl.TRIANGLES)
        self.ctx.disable(flags)

    def _draw_image(self, picture: np.ndarray) -> None:
        if self._image_id is not picture:
            if self._image_tex is not None:
                self._image_tex.release()
            h, w = picture.shape[:2]
            self._image_tex = self.ctx.texture((w, h), 3, np.ascontiguousarray(picture).tobytes())
            self._image_tex.filter = (self._mgl.NEAREST, self._mgl.NEAREST)
            self._image_id = picture
        self._blit(self._image_tex, flip=1)

    def _blit(self, texture, flip: int) -> None:
        texture.use(0)
        self.programs["image"]["image"].value = 0
        self.programs["image"]["flip"].value = flip
        self.image_vao.render(self._mgl.TRIANGLES, vertices=3)

    def present(self, framebuffer, viewport: tuple[int, int, int, int]) -> None:
        """Copy the last frame 1:1 into `viewport` of another framebuffer (the window)."""
        if self._targets is None:
            return
        framebuffer.use()
        self.ctx.viewport = viewport
        self.ctx.disable(self._mgl.DEPTH_TEST | self._mgl.BLEND)
        self._blit(self._targets.output.color_attachments[0], flip=0)

    def render(self, view: str, state: AvatarState, camera: OrbitCamera, size: tuple[int, int],
               implicit: np.ndarray | None = None):
        """Draw one frame into the output framebuffer and return it.

        implicit: the implicit viewport's picture ([h, w, 3] uint8 from implicit_display),
        or None to leave that viewport empty.
        """
        targets = self._ensure_targets((int(size[0]), int(size[1])))
        self.set_state(state)
        ctx = self.ctx
        targets.draw.use()
        ctx.viewport = (0, 0, *targets.size)
        targets.draw.clear(*shading.BACKGROUND, 1.0, depth=1.0)
        for what, viewport in view_layout(view, targets.size):
            ctx.viewport = viewport
            if what == "implicit":
                if implicit is not None:
                    self._draw_image(implicit)
            else:
                self._draw_mesh(camera.view(viewport[2:]), what)
        if targets.draw is not targets.output:
            ctx.copy_framebuffer(targets.output, targets.draw)
        return targets.output

    def read_pixels(self) -> np.ndarray:
        """The last rendered frame: [H, W, 3] uint8, row 0 at the top."""
        if self._targets is None:
            raise ImavatarError("renderer: nothing rendered yet")
        W, H = self._targets.size
        data = np.frombuffer(self._targets.output.read(components=3, alignment=1), np.uint8).reshape(H, W, 3)
        return data[::-1].copy()
