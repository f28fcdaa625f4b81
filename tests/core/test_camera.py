"""Camera rays vs Blender's OpenGL-style projection; also the scene helpers of tests/core."""
import numpy as np
import pytest

from vpl_engine import Camera
from vpl_engine.camera import camera_rays, primary_rays, project


def perspective(width, height, fov_x, near=0.1, far=100.0, shift_x=0.0, shift_y=0.0):
    """Blender's calc_matrix_camera for sensor fit AUTO on a landscape frame: an OpenGL
    frustum whose half width at the near plane is near*tan(fov_x/2); shift is in units of
    the frame width."""
    hw = near * np.tan(fov_x / 2)
    hh = hw * height / width
    dx, dy = 2 * hw * shift_x, 2 * hw * shift_y
    l, r, b, t = -hw + dx, hw + dx, -hh + dy, hh + dy
    return np.array([[2 * near / (r - l), 0, (r + l) / (r - l), 0],
                     [0, 2 * near / (t - b), (t + b) / (t - b), 0],
                     [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)],
                     [0, 0, -1, 0]])


def orthographic(width, height, scale, near=0.1, far=100.0, shift_x=0.0, shift_y=0.0):
    """Blender's ortho projection: `scale` = ortho_scale = frame width in scene units."""
    hw = scale / 2
    hh = hw * height / width
    dx, dy = 2 * hw * shift_x, 2 * hw * shift_y
    l, r, b, t = -hw + dx, hw + dx, -hh + dy, hh + dy
    return np.array([[2 / (r - l), 0, 0, -(r + l) / (r - l)],
                     [0, 2 / (t - b), 0, -(t + b) / (t - b)],
                     [0, 0, -2 / (far - near), -(far + near) / (far - near)],
                     [0, 0, 0, 1]])


def look_down(height, x=0.0, y=0.0):
    """Camera frame at (x, y, height) looking down -Z (world), +Y up in the image."""
    m = np.eye(4)
    m[:3, 3] = (x, y, height)
    return m


def look_at(eye, target, up=(0, 0, 1)):
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
    return m


def _rotation(seed):
    q, _ = np.linalg.qr(np.random.default_rng(seed).normal(size=(3, 3)))
    m = np.eye(4)
    m[:3, :3] = q * np.sign(np.linalg.det(q))
    m[:3, 3] = (1.0, -2.0, 3.0)
    return m


@pytest.mark.parametrize("ortho", [False, True])
@pytest.mark.parametrize("shift", [(0.0, 0.0), (0.13, -0.07)])
def test_project_inverts_primary_rays(ortho, shift):
    w, h = 40, 24
    proj = orthographic(w, h, 3.0, 0.5, 50, *shift) if ortho else perspective(w, h, 0.9, 0.5, 50, *shift)
    cam = Camera(_rotation(1), proj, w, h, orthographic=ortho, clip_start=0.5, clip_end=50)
    rng = np.random.default_rng(0)
    px, py = rng.uniform(0, w, 500), rng.uniform(0, h, 500)
    origins, directions, tmax = camera_rays(cam, px, py)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1, atol=1e-12)
    t = rng.uniform(0, 1, 500) * tmax
    qx, qy, depth = project(cam, origins + directions * t[:, None])
    np.testing.assert_allclose(qx, px, atol=1e-7)
    np.testing.assert_allclose(qy, py, atol=1e-7)
    # Origins on the near plane, tmax reaching the far plane (planes, as Cycles clips).
    _, _, near_depth = project(cam, origins)
    _, _, far_depth = project(cam, origins + directions * tmax[:, None])
    np.testing.assert_allclose(near_depth, 0.5, rtol=1e-9)
    np.testing.assert_allclose(far_depth, 50, rtol=1e-9)
    assert np.all(depth >= 0.5 - 1e-9)
    if ortho:
        view_axis = -cam.world_from_camera[:3, 2]
        np.testing.assert_allclose(directions, np.broadcast_to(view_axis, directions.shape), atol=1e-12)


def test_optical_axis_hits_centre_pixel_and_shift_moves_it():
    w, h = 64, 48
    cam = Camera(look_down(5.0), perspective(w, h, 0.8), w, h)
    px, py, depth = project(cam, np.array([[0.0, 0.0, 1.0]]))
    assert px[0] == pytest.approx(w / 2, abs=1e-9) and py[0] == pytest.approx(h / 2, abs=1e-9)
    assert depth[0] == pytest.approx(4.0)
    # Shift in units of the frame width: the frustum moves right/up, the image of the
    # axis moves left/down by shift * width pixels.
    shifted = Camera(look_down(5.0), perspective(w, h, 0.8, shift_x=0.1, shift_y=0.05), w, h)
    px, py, _ = project(shifted, np.array([[0.0, 0.0, 1.0]]))
    assert px[0] == pytest.approx(w / 2 - 0.1 * w, abs=1e-9)
    assert py[0] == pytest.approx(h / 2 + 0.05 * w, abs=1e-9)
    # And the centre pixel's ray of the unshifted camera is the optical axis.
    _, d = primary_rays(cam, np.array([w / 2]), np.array([h / 2]))
    np.testing.assert_allclose(d[0], (0, 0, -1), atol=1e-12)


def test_pixel_rows_go_down_and_columns_right():
    w, h = 32, 32
    cam = Camera(look_down(5.0), orthographic(w, h, 2.0), w, h, orthographic=True)
    o, _ = primary_rays(cam, np.array([0.5, 31.5, 0.5]), np.array([0.5, 0.5, 31.5]))
    assert o[0, 0] < 0 < o[1, 0] and o[0, 1] > 0 > o[2, 1]
    np.testing.assert_allclose(o[0, :2], (-1 + 1 / 32, 1 - 1 / 32), atol=1e-12)


def test_extreme_clip_range_gives_finite_rays():
    # clip_start 1 mm, clip_end 100 km, the projection rounded to float32 as Blender
    # stores it: its far plane is at infinity. The rays are those of a normal range.
    w, h = 16, 12
    extreme = perspective(w, h, 0.8, near=0.001, far=1e5).astype(np.float32).astype(np.float64)
    normal = perspective(w, h, 0.8, near=0.001, far=100.0)
    px, py = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    o, d, tmax = camera_rays(Camera(look_down(5.0), extreme, w, h, clip_start=0.001, clip_end=1e5), px.ravel(), py.ravel())
    o_ref, d_ref, _ = camera_rays(Camera(look_down(5.0), normal, w, h, clip_start=0.001, clip_end=100.0), px.ravel(), py.ravel())
    assert np.isfinite(o).all() and np.isfinite(d).all() and np.isfinite(tmax).all()
    np.testing.assert_allclose(d, d_ref, atol=1e-6)
    np.testing.assert_allclose(o, o_ref, atol=1e-6)
