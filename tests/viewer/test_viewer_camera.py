import numpy as np
import pytest
import torch

from imavatar.data.camera import default_world_mat, intrinsics_matrix, project
from imavatar.errors import ImavatarError
from viewer.camera import OrbitCamera, parse_camera, projection_matrix, view_matrix


def test_default_camera_is_the_data_convention():
    cam = OrbitCamera()
    np.testing.assert_allclose(cam.world_mat(), default_world_mat().numpy(), atol=1e-12)
    np.testing.assert_allclose(cam.eye(), [0, 0, 4])
    i = cam.intrinsics((512, 512))
    assert i[0] < 0 and i[1] == pytest.approx(-i[0]) and tuple(i[2:]) == (0.5, 0.5)


def test_gl_projection_reproduces_the_library_projection():
    """NDC of view*proj must land on the pixel the library's project() gives."""
    rng = np.random.default_rng(0)
    cam = OrbitCamera(yaw=25, pitch=-10, distance=3.5, target=np.array([0.05, -0.1, 0.0]), focal=2.8)
    W, H = 640, 360
    view = cam.view((W, H))
    pts = rng.uniform(-0.4, 0.4, size=(50, 3))
    K = intrinsics_matrix(torch.as_tensor(view.intrinsics), (H, W))
    uv = project(torch.as_tensor(pts)[None], torch.as_tensor(view.world_mat)[None], K[None])[0].numpy()
    np.testing.assert_allclose(view.K(), K.numpy(), atol=1e-12)
    clip = (projection_matrix(view.K(), (W, H)) @ view_matrix(view.world_mat) @ np.c_[pts, np.ones(50)].T).T
    ndc = clip[:, :3] / clip[:, 3:]
    u = (ndc[:, 0] + 1) / 2 * W
    v = (1 - ndc[:, 1]) / 2 * H  # GL rows count upwards, image rows downwards
    np.testing.assert_allclose(np.c_[u, v], uv, atol=1e-9)
    assert np.all(np.abs(ndc[:, 2]) < 1)  # inside the depth range


def test_orbit_pan_zoom():
    cam = OrbitCamera()
    cam.orbit(-300, 0)  # 0.3 deg per pixel -> yaw 90
    np.testing.assert_allclose(cam.eye(), [4, 0, 0], atol=1e-9)
    cam = OrbitCamera()
    cam.pan(100, 0, viewport_height=500)  # dragging right moves the scene right: the target goes left
    assert cam.target[0] < 0 and cam.target[1] == 0
    d = cam.distance
    cam.zoom(1)
    assert cam.distance < d
    cam.orbit(0, 1e6)
    assert cam.pitch <= 89


def test_parse_camera():
    cam = parse_camera("30,-10,5", focal=3.0)
    assert (cam.yaw, cam.pitch, cam.distance, cam.focal) == (30, -10, 5, 3.0)
    for bad in ("30,10", "a,b,c", "0,0,-1", "0,95,4"):
        with pytest.raises(ImavatarError, match="--camera"):
            parse_camera(bad)
