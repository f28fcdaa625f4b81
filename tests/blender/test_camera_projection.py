"""The exported camera projects world points onto the pixels Blender's own
`world_to_camera_view` gives, for every framing option, and the border window is the
pixel rectangle Blender renders."""
import math
import sys

import bpy
import numpy as np
import pytest
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

from blender_util import add_camera, export_scene, reset_blender


def project(camera, points):
    """vpl_engine.camera.project as the add-on imports it."""
    return sys.modules["vpl_render"].vpl_engine.camera.project(camera, points)


CASES = {
    "perspective": dict(),
    "orthographic": dict(type="ORTHO", ortho_scale=7.0),
    "shift": dict(shift_x=0.2, shift_y=-0.15),
    "fit_horizontal_tall": dict(sensor_fit="HORIZONTAL", resolution=(36, 64)),
    "fit_vertical_wide": dict(sensor_fit="VERTICAL", resolution=(64, 36), sensor_height=20.0),
    "fit_auto_tall": dict(sensor_fit="AUTO", resolution=(30, 50), shift_x=0.1),
    "ortho_shift_vertical": dict(type="ORTHO", ortho_scale=5.0, sensor_fit="VERTICAL", shift_y=0.3,
                                 resolution=(48, 32)),
    "pixel_aspect": dict(pixel_aspect=(2.0, 1.0), resolution=(40, 40)),
    "pixel_aspect_y": dict(pixel_aspect=(1.0, 1.5), resolution=(48, 40), shift_x=-0.1),
    "percentage": dict(resolution=(80, 60), percentage=50, lens=35.0),
}


def setup(case):
    scene = reset_blender()
    options = dict(CASES[case])
    width, height = options.pop("resolution", (48, 32))
    render = scene.render
    render.resolution_x, render.resolution_y = width, height
    render.resolution_percentage = options.pop("percentage", 100)
    render.pixel_aspect_x, render.pixel_aspect_y = options.pop("pixel_aspect", (1.0, 1.0))
    camera = add_camera(scene, (1.0, -6.0, 2.5), (math.radians(70), 0.0, math.radians(10)),
                        lens=options.pop("lens", 50.0))
    camera.scale = (1.3, 0.7, 2.0)   # object scale must not change the view
    for name, value in options.items():
        setattr(camera.data, name, value)
    return scene, camera


def random_points_in_view(scene, camera, count=64):
    """World points spread over the frame at several depths (through Blender's view frame)."""
    rng = np.random.default_rng(7)
    view = camera.matrix_world.normalized()   # Blender ignores the camera object's scale
    frame = [view @ v for v in camera.data.view_frame(scene=scene)]
    origin = view.translation
    points = []
    for a, b, depth in zip(rng.uniform(0.05, 0.95, count), rng.uniform(0.05, 0.95, count), rng.uniform(0.5, 3, count)):
        on_frame = frame[2].lerp(frame[1], a).lerp(frame[3].lerp(frame[0], a), b)
        if camera.data.type == "ORTHO":
            points.append(on_frame + (on_frame - origin).project(view.col[2].xyz) * (depth - 1))
        else:
            points.append(origin + (on_frame - origin) * depth)
    return points


@pytest.mark.parametrize("case", list(CASES))
def test_points_land_on_blenders_pixels(case):
    scene, camera = setup(case)
    s = export_scene()
    render = scene.render
    width = render.resolution_x * render.resolution_percentage // 100
    height = render.resolution_y * render.resolution_percentage // 100
    assert (s.camera.width, s.camera.height) == (width, height)
    assert s.camera.orthographic == (camera.data.type == "ORTHO")
    np.testing.assert_allclose(np.linalg.norm(s.camera.world_from_camera[:3, :3], axis=0), 1.0, atol=1e-6)
    points = random_points_in_view(scene, camera)
    px, py, depth = project(s.camera, np.array([tuple(p) for p in points]))
    for p, x, y, z in zip(points, px, py, depth):
        ref = world_to_camera_view(scene, camera, Vector(p))
        assert 0 < ref.x < 1 and 0 < ref.y < 1
        assert x == pytest.approx(ref.x * width, abs=1e-3)
        assert y == pytest.approx((1 - ref.y) * height, abs=1e-3)   # Blender's y is bottom-up
        assert z == pytest.approx(ref.z, rel=1e-5)


@pytest.mark.parametrize("border", [(0.0, 1.0, 0.0, 1.0), (0.1, 0.6, 0.25, 0.9), (0.33, 0.67, 0.0, 0.5)])
def test_border_window_is_the_rendered_rectangle(border, tmp_path):
    scene, _ = setup("perspective")
    render = scene.render
    render.use_border = True
    render.border_min_x, render.border_max_x, render.border_min_y, render.border_max_y = border
    s = export_scene()
    w, h = s.camera.width, s.camera.height
    xmin, xmax = int(w * border[0]), int(w * border[1])
    ymin, ymax = int(h * border[2]), int(h * border[3])
    assert s.camera.window == (xmin, h - ymax, xmax, h - ymin)
    # Blender renders (and crops to) exactly that many pixels.
    render.use_crop_to_border = True
    scene.render.engine = "CYCLES"
    scene.cycles.samples = 1
    scene.render.filepath = str(tmp_path / "border.png")
    bpy.ops.render.render(write_still=True)
    image = bpy.data.images.load(str(tmp_path / "border.png"))
    assert tuple(image.size) == (xmax - xmin, ymax - ymin)


def test_clipping_and_missing_camera():
    scene, camera = setup("perspective")
    camera.data.clip_start, camera.data.clip_end = 0.25, 40.0
    s = export_scene()
    assert (s.camera.clip_start, s.camera.clip_end) == pytest.approx((0.25, 40.0))
    scene.camera = None
    with pytest.raises(sys.modules["vpl_render"].vpl_engine.SceneError, match="no camera"):
        export_scene()
