"""The scene camera -> vpl_engine.scene.Camera, with Blender's own projection matrix.

`calc_matrix_camera` covers lens / ortho scale, sensor fit, shift, pixel aspect and
clipping, so the core's rays match Blender's framing exactly. The render border becomes
the pixel window Blender renders (its truncation rule), rows counted from the top.
"""
import numpy as np

from ..vpl_engine import scene as vscene


def resolution(render):
    """Full-frame size in pixels, as Blender computes it (integer percentage scaling)."""
    return (render.resolution_x * render.resolution_percentage // 100,
            render.resolution_y * render.resolution_percentage // 100)


def border_window(render, width, height):
    """(x0, y0, x1, y1) top-down rows, x1/y1 exclusive: the border Blender renders or the frame."""
    if not render.use_border:
        return (0, 0, width, height)
    f = np.float32   # Blender multiplies in single precision and truncates
    xmin, xmax = int(f(render.border_min_x) * f(width)), int(f(render.border_max_x) * f(width))
    ymin, ymax = int(f(render.border_min_y) * f(height)), int(f(render.border_max_y) * f(height))
    return (xmin, height - ymax, xmax, height - ymin)


def export_camera(depsgraph, warnings):
    scene = depsgraph.scene_eval
    camera_obj = scene.camera
    if camera_obj is None:
        raise vscene.SceneError("no camera: add a camera or set scene.camera")
    camera_obj = camera_obj.evaluated_get(depsgraph)
    data = camera_obj.data if camera_obj.type == "CAMERA" else None
    if data is not None and data.type == "PANO":
        raise vscene.SceneError(f"camera '{camera_obj.name}': panoramic cameras are not supported, "
                                "use a perspective or orthographic camera")
    render = scene.render
    width, height = resolution(render)
    projection = camera_obj.calc_matrix_camera(depsgraph, x=width, y=height,
                                               scale_x=render.pixel_aspect_x, scale_y=render.pixel_aspect_y)
    if data is not None and data.dof.use_dof:
        warnings.append(f"camera '{camera_obj.name}': depth of field is not supported (rendered sharp)")
    if render.use_motion_blur:
        warnings.append("motion blur is not supported (rendered without)")
    return vscene.Camera(
        world_from_camera=np.array(camera_obj.matrix_world.normalized(), np.float64),
        projection=np.array(projection, np.float64), width=width, height=height,
        orthographic=data is not None and data.type == "ORTHO",
        clip_start=data.clip_start if data is not None else 0.1,
        clip_end=data.clip_end if data is not None else 100.0,
        window=border_window(render, width, height))
