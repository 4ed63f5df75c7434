"""The mesh view's shading on a real EGL context: the learned SH light against the library's own SH
formula, normal maps carried by the bones, the fixed lights, and the lit / albedo / normals views."""
import json

import numpy as np
import pytest
import torch

from imavatar.fields.shading import sh_basis
from viewer import shading
from viewer.app import main
from viewer.camera import OrbitCamera, framing_focal
from viewer.headless import HeadlessViewer
from viewer.params import AvatarState

S = 128


def _views(viewer, state, camera, views=("mesh", "albedo", "normals")) -> dict:
    return {v: viewer.render(state, camera, v) for v in views}


def _covered(pixels: np.ndarray) -> np.ndarray:
    from scipy import ndimage

    bg = np.round(np.asarray(shading.BACKGROUND) * 255).astype(np.uint8)
    return ndimage.binary_erosion(np.any(pixels != bg, -1), iterations=1)


def _normals(pixels: np.ndarray) -> np.ndarray:
    n = pixels / 255.0 * 2 - 1
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


@pytest.mark.gl
def test_sh_lighting_is_the_implicit_renders_formula(gl_ctx, textured_sphere):
    """lit = albedo * sum_k c_k Y_k(n_world), per pixel: the albedo and normal read back from the albedo
    and normals views of the same frame, the formula from imavatar.fields.shading."""
    light = textured_sphere.sh_light.astype(np.float64)  # conftest.SH_LIGHT
    viewer = HeadlessViewer(textured_sphere, (S, S), ctx=gl_ctx)
    camera = OrbitCamera(yaw=35.0, pitch=-20.0, focal=framing_focal(textured_sphere.mesh().vertices))
    state = AvatarState()
    state.set("head_yaw", 0.4)
    out = _views(viewer, state, camera)
    m = _covered(out["mesh"])
    assert m.mean() > 0.2
    R = camera.view((S, S)).world_mat[:3, :3]
    n_world = _normals(out["normals"][m]) @ R  # camera -> world: the light is fixed in the world
    albedo = out["albedo"][m] / 255.0
    irradiance = (sh_basis(torch.as_tensor(n_world)) @ torch.as_tensor(light)).numpy()
    expected = np.clip(albedo * irradiance, 0, 1) * 255
    diff = np.abs(out["mesh"][m] - expected)
    assert np.mean(diff.max(-1) <= 2.5) > 0.99 and diff.max() < 6  # 8-bit albedo and normals read back
    assert np.ptp(irradiance, 0).min() > 0.3  # the light does vary over the visible sphere
    # the formula is in the world frame: evaluated on camera-frame normals it would not fit
    wrong = np.clip(albedo * (sh_basis(torch.as_tensor(_normals(out["normals"][m]))) @ torch.as_tensor(light))
                    .numpy(), 0, 1) * 255
    assert np.abs(out["mesh"][m] - wrong).mean() > 4 * diff.mean()


def _ray_sphere_normals(camera, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """World-frame normals of the analytic sphere at the origin seen through each pixel -> [S, S, 3], hit [S, S]."""
    view = camera.view((S, S))
    K, wm = view.K(), view.world_mat
    u, v = np.meshgrid(np.arange(S) + 0.5, np.arange(S) + 0.5)
    d_cam = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    d_cam = d_cam * np.array([-1.0, -1.0, -1.0])  # OpenGL-like camera: looking down -z, v down, K00 < 0
    d = d_cam @ wm[:3, :3]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    o = -wm[:3, :3].T @ wm[:3, 3]
    b = d @ o
    disc = b ** 2 - (o @ o - radius ** 2)
    t = -b - np.sqrt(np.clip(disc, 0, None))
    hit = o + t[..., None] * d
    return hit / radius, disc > 0


@pytest.mark.gl
def test_normal_maps_turn_with_the_bones(gl_ctx, textured_sphere, sphere_avatar):
    """A rotated sphere looks the same: its map normals must turn with the head's bones to stay the
    sphere's normals where each pixel sees it."""
    viewer = HeadlessViewer(textured_sphere, (S, S), ctx=gl_ctx)
    camera = OrbitCamera(yaw=20.0, focal=framing_focal(textured_sphere.mesh().vertices))
    truth, hit = _ray_sphere_normals(camera, sphere_avatar.geometry.radius.item())
    R = camera.view((S, S)).world_mat[:3, :3]
    for yaw in (0.0, 0.9):
        state = AvatarState()
        state.set("head_yaw", yaw)
        pixels = viewer.render(state, camera, "normals")
        m = _covered(pixels) & hit
        m &= (truth @ R.T)[..., 2] > 0.5  # away from the rim, where facets and the sphere part ways
        n = _normals(pixels[m]) @ R
        angle = np.degrees(np.arccos(np.clip((n * truth[m]).sum(-1), -1, 1)))
        assert m.sum() > 2000 and np.percentile(angle, 99) < 2.0, (yaw, np.percentile(angle, 99))


@pytest.mark.gl
def test_fixed_lights_and_the_view_switch(gl_ctx, test_source, tmp_path, spec_file):
    """A ground-truth head keeps its fixed lights: lit = colour * (ambient + key + head light) of the
    camera-frame normal; 'albedo' is the colour unlit; a headless script switches views per entry."""
    viewer = HeadlessViewer(test_source, (S, S), ctx=gl_ctx)
    camera = OrbitCamera(yaw=25.0, focal=framing_focal(test_source.mesh().vertices))
    state = AvatarState()
    state.set("expr0", 2.0)
    out = _views(viewer, state, camera)
    m = _covered(out["mesh"])
    expected = shading.shade(out["albedo"][m] / 255.0, _normals(out["normals"][m])) * 255
    diff = np.abs(out["mesh"][m] - expected)
    assert np.mean(diff.max(-1) <= 2.5) > 0.99 and diff.max() < 6
    assert np.abs(out["mesh"][m].astype(int) - out["albedo"][m]).mean() > 10  # lit differs from unlit

    script = tmp_path / "views.json"
    script.write_text(json.dumps([{"expr0": 2.0, "camera": [25, 0, 4], "view": v} for v in ("mesh", "albedo", "normals")]))
    assert main([str(spec_file), "--headless", "--script", str(script), "--size", f"{S}x{S}",
                 "--out", str(tmp_path / "frames")]) == 0
    from PIL import Image

    frames = [np.asarray(Image.open(tmp_path / "frames" / f"{k:05d}.png")) for k in (1, 2, 3)]
    for frame, view in zip(frames, ("mesh", "albedo", "normals")):
        np.testing.assert_array_equal(frame, out[view])
