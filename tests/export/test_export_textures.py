"""The baked textures of a decimated export against the full-resolution surface they come from,
decoded as three.js decodes them; the tangent frames on an analytic plane; the light probe
that gives three.js the avatar's learned light."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from test_export_numeric import UNIT, export

from imavatar.export.tangents import vertex_tangents
from imavatar.export.web import three_light_probe
from imavatar.mesh_utils import closest_on_triangles, vertex_normals
from imavatar.morphable.head import MorphableHead


def unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def nearest_texel(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    S = image.shape[0]
    return image[np.clip((uv[:, 1] * S).astype(int), 0, S - 1), np.clip((uv[:, 0] * S).astype(int), 0, S - 1)]


def threejs_normal(texel: np.ndarray, n: np.ndarray, t: np.ndarray, face: np.ndarray, bary: np.ndarray,
                   faces: np.ndarray) -> np.ndarray:
    """three.js r170 with TANGENT attributes: vNormal, vTangent per vertex, vBitangent = w (n x t), each
    interpolated and normalised; normal = normalize(mat3(T, B, N) * (2 rgb - 1))."""
    corner = faces[face]
    lerp = lambda a: unit(np.einsum("nk,nkd->nd", bary, a[corner]))  # noqa: E731
    T, N = lerp(t[:, :3]), lerp(n)
    B = lerp(t[:, 3:] * np.cross(n, t[:, :3]))
    m = 2 * texel - 1
    return unit(T * m[:, :1] + B * m[:, 1:2] + N * m[:, 2:])


def test_decimated_textures_hold_the_full_surface(tmp_path, head_spec, head_npz):
    glb, side = export(head_npz, tmp_path / "dec.glb", "--faces", "300", "--texture-size", "256",
                       "--image-format", "png")
    prim = glb.primitive
    assert side["material"].startswith("lit") and "normalTexture" in glb.json["materials"][0]
    faces = glb.accessor(prim["indices"]).reshape(-1, 3).astype(np.int64)
    pos = glb.accessor(prim["attributes"]["POSITION"]).astype(np.float64)
    uv = glb.accessor(prim["attributes"]["TEXCOORD_0"]).astype(np.float64)
    n = glb.accessor(prim["attributes"]["NORMAL"]).astype(np.float64)
    t = glb.accessor(prim["attributes"]["TANGENT"]).astype(np.float64)
    assert len(faces) <= 400 and np.allclose(np.abs(t[:, 3]), 1) and np.allclose((n * t[:, :3]).sum(1), 0, atol=1e-6)
    # points on the decimated mesh, and the closest point of the full mesh by brute force
    rng = np.random.default_rng(0)
    face = rng.integers(0, len(faces), 1000)
    bary = rng.dirichlet(np.ones(3), 1000)
    p = np.einsum("nk,nkd->nd", bary, pos[faces[face]])
    head = MorphableHead(head_spec).double()
    v_full, f_full = head.v_template.numpy() / UNIT, head.faces.numpy()
    d2, b = closest_on_triangles(p, np.broadcast_to(v_full[f_full], (len(p),) + v_full[f_full].shape))
    best = d2.argmin(1)
    fb, ff = b[np.arange(len(p)), best], f_full[best]
    colour = np.einsum("nk,nkd->nd", fb, head_spec.colors[ff])
    normal = unit(np.einsum("nk,nkd->nd", fb, vertex_normals(v_full, f_full)[ff]))

    at = np.einsum("nk,nkd->nd", bary, uv[faces[face]])
    texture_err = np.abs(nearest_texel(glb.image(0), at) - colour).max(1)
    # what vertex colours on the decimated mesh would have shown instead
    vertex_err = np.abs(np.einsum("nk,nkd->nd", bary, nearest_texel(glb.image(0), uv)[faces[face]]) - colour).max(1)
    print(f"colour error (median, 99th percentile): texture {np.median(texture_err):.4f}, "
          f"{np.quantile(texture_err, 0.99):.4f}; decimated vertex colours {np.median(vertex_err):.4f}, "
          f"{np.quantile(vertex_err, 0.99):.4f}")
    assert np.median(texture_err) < 0.01 and np.quantile(texture_err, 0.99) < 0.05
    assert np.quantile(vertex_err, 0.99) > 2 * np.quantile(texture_err, 0.99)  # the lips' edge

    decoded = threejs_normal(nearest_texel(glb.image(1), at), n, t, face, bary, faces)
    angle = np.degrees(np.arccos(np.clip((decoded * normal).sum(1), -1, 1)))
    flat = np.degrees(np.arccos(np.clip((unit(np.einsum("nk,nkd->nd", bary, n[faces[face]])) * normal).sum(1), -1, 1)))
    print(f"normal error: mapped median {np.median(angle):.2f} deg, interpolated only {np.median(flat):.2f} deg")
    assert np.median(angle) < 0.75 and np.quantile(angle, 0.95) < 3
    assert np.median(flat) > 2 * np.median(angle)


@pytest.mark.parametrize("v_sign, w", [(-1.0, 1.0), (1.0, -1.0)])
def test_tangents_of_a_plane_point_along_u(v_sign, w):
    """A flat grid in z = 0 with u = x and v = v_sign * y: the tangent is +x, the bitangent w (n x t)
    points up the image (decreasing v), i.e. along -v_sign * y."""
    x, y = np.meshgrid(np.linspace(0, 1, 5), np.linspace(0, 1, 4))
    verts = np.stack([x.ravel(), y.ravel(), np.zeros(x.size)], 1)
    i = np.arange(x.size).reshape(x.shape)
    quads = np.stack([i[:-1, :-1], i[:-1, 1:], i[1:, 1:], i[1:, :-1]], -1).reshape(-1, 4)
    faces = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    uv = np.stack([verts[:, 0], 0.5 + v_sign * (verts[:, 1] - 0.5)], 1)
    t = vertex_tangents(verts, np.tile([0.0, 0, 1], (len(verts), 1)), uv, faces)
    np.testing.assert_allclose(t[:, :3], np.tile([1.0, 0, 0], (len(verts), 1)), atol=1e-12)
    np.testing.assert_array_equal(t[:, 3], w)
    bitangent = t[:, 3:] * np.cross([0.0, 0, 1], t[:, :3])
    np.testing.assert_allclose(bitangent, np.tile([0, -v_sign, 0.0], (len(verts), 1)), atol=1e-12)


def test_light_probe_gives_the_learned_irradiance():
    """three.js lights a Lambert surface by a probe with albedo / pi * shGetIrradianceAt(n, L)
    (three's lights_pars_begin, written out here); the probe must give the SH light of the texture field."""
    from imavatar.fields.shading import SHShading

    torch.manual_seed(0)
    shading = SHShading()
    with torch.no_grad():
        shading.coeffs.add_(0.3 * torch.randn_like(shading.coeffs))
    n = unit(np.random.default_rng(1).normal(size=(200, 3)))
    want = shading(torch.as_tensor(n, dtype=torch.float32)).detach().double().numpy()
    L = np.asarray(three_light_probe(shading.coeffs.detach().numpy()))  # [9, 3]
    x, y, z = n[:, :1], n[:, 1:2], n[:, 2:]
    three = (L[0] * 0.886227 + L[1] * 2.0 * 0.511664 * y + L[2] * 2.0 * 0.511664 * z + L[3] * 2.0 * 0.511664 * x
             + L[4] * 2.0 * 0.429043 * x * y + L[5] * 2.0 * 0.429043 * y * z + L[6] * (0.743125 * z * z - 0.247708)
             + L[7] * 2.0 * 0.429043 * x * z + L[8] * 0.429043 * (x * x - y * y))
    np.testing.assert_allclose(three / np.pi, want, rtol=1e-5, atol=1e-5)
