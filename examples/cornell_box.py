"""The classic Cornell box (Cornell University Program of Computer Graphics' measured
data, in millimetres), built into a Blender scene: red/green/white Diffuse BSDF walls,
two blocks, an area light just under the ceiling, the original camera, 256x256.

    ./vpl-render                               # renders this scene to out/
    ./vpl-render --scene examples/cornell_box.py -o out/box_# -F OPEN_EXR_MULTILAYER
"""
import math
import bpy

from scene_parts import black_world, diffuse_material, mesh_object, set_output

# Cornell coordinates: x to the camera's left, y up, z away from the camera (mm).
WALLS = {
    "Floor": ("white", [[(552.8, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 559.2), (549.6, 0.0, 559.2)]]),
    "Ceiling": ("white", [[(556.0, 548.8, 0.0), (556.0, 548.8, 559.2), (0.0, 548.8, 559.2), (0.0, 548.8, 0.0)]]),
    "Back wall": ("white", [[(549.6, 0.0, 559.2), (0.0, 0.0, 559.2), (0.0, 548.8, 559.2), (556.0, 548.8, 559.2)]]),
    "Right wall": ("green", [[(0.0, 0.0, 559.2), (0.0, 0.0, 0.0), (0.0, 548.8, 0.0), (0.0, 548.8, 559.2)]]),
    "Left wall": ("red", [[(552.8, 0.0, 0.0), (549.6, 0.0, 559.2), (556.0, 548.8, 559.2), (556.0, 548.8, 0.0)]]),
    "Short block": ("white", [
        [(130.0, 165.0, 65.0), (82.0, 165.0, 225.0), (240.0, 165.0, 272.0), (290.0, 165.0, 114.0)],
        [(290.0, 0.0, 114.0), (290.0, 165.0, 114.0), (240.0, 165.0, 272.0), (240.0, 0.0, 272.0)],
        [(130.0, 0.0, 65.0), (130.0, 165.0, 65.0), (290.0, 165.0, 114.0), (290.0, 0.0, 114.0)],
        [(82.0, 0.0, 225.0), (82.0, 165.0, 225.0), (130.0, 165.0, 65.0), (130.0, 0.0, 65.0)],
        [(240.0, 0.0, 272.0), (240.0, 165.0, 272.0), (82.0, 165.0, 225.0), (82.0, 0.0, 225.0)]]),
    "Tall block": ("white", [
        [(423.0, 330.0, 247.0), (265.0, 330.0, 296.0), (314.0, 330.0, 456.0), (472.0, 330.0, 406.0)],
        [(423.0, 0.0, 247.0), (423.0, 330.0, 247.0), (472.0, 330.0, 406.0), (472.0, 0.0, 406.0)],
        [(472.0, 0.0, 406.0), (472.0, 330.0, 406.0), (314.0, 330.0, 456.0), (314.0, 0.0, 456.0)],
        [(314.0, 0.0, 456.0), (314.0, 330.0, 456.0), (265.0, 330.0, 296.0), (265.0, 0.0, 296.0)],
        [(265.0, 0.0, 296.0), (265.0, 330.0, 296.0), (423.0, 330.0, 247.0), (423.0, 0.0, 247.0)]]),
}
# Reflectances as in Mitsuba's and pbrt's versions of the scene.
COLORS = {"white": (0.725, 0.71, 0.68), "red": (0.63, 0.065, 0.05), "green": (0.14, 0.45, 0.091)}
LIGHT_CENTER, LIGHT_SIZE = (278.0, 548.8, 279.5), (130.0, 105.0)
LIGHT_COLOR = (1.0, 0.85, 0.6)
LIGHT_POWER = 2.0   # W: radiance P / (pi A) ~ 47 W/(m^2 sr), well exposed with the Standard view
CAMERA_POSITION, CAMERA_LENS, CAMERA_SENSOR = (278.0, 273.0, -800.0), 35.0, 25.0
RESOLUTION = 256


def to_blender(point):
    """Cornell millimetres to Blender metres, Z up, camera looking along +Y, centred on X = 0."""
    x, y, z = point
    return ((278.0 - x) / 1000.0, z / 1000.0, y / 1000.0)


def build(scene):
    """Add the Cornell box, its light and camera to `scene` and set 256x256 output."""
    materials = {key: diffuse_material(key.capitalize(), color) for key, color in COLORS.items()}
    for name, (color, quads) in WALLS.items():
        # The x mirror of to_blender() flips orientation: reverse the corners to keep normals inward.
        verts = [to_blender(p) for quad in quads for p in reversed(quad)]
        faces = [tuple(range(4 * i, 4 * i + 4)) for i in range(len(quads))]
        mesh_object(scene, name, verts, faces, materials[color])

    light = bpy.data.lights.new("Light", "AREA")
    light.shape = "RECTANGLE"
    light.size, light.size_y = LIGHT_SIZE[0] / 1000.0, LIGHT_SIZE[1] / 1000.0
    light.energy = LIGHT_POWER
    light.color = LIGHT_COLOR
    light_obj = bpy.data.objects.new("Light", light)
    x, y, z = to_blender(LIGHT_CENTER)
    light_obj.location = (x, y, z - 0.001)   # just under the ceiling, emitting down (-Z)
    scene.collection.objects.link(light_obj)

    camera = bpy.data.cameras.new("Camera")
    camera.lens = CAMERA_LENS
    camera.sensor_width = CAMERA_SENSOR
    camera.sensor_fit = "AUTO"
    camera_obj = bpy.data.objects.new("Camera", camera)
    camera_obj.location = to_blender(CAMERA_POSITION)
    camera_obj.rotation_euler = (math.radians(90.0), 0.0, 0.0)   # look along +Y, Z up
    scene.collection.objects.link(camera_obj)
    scene.camera = camera_obj

    black_world(scene)
    set_output(scene, RESOLUTION, RESOLUTION)
    scene.view_settings.view_transform = "Standard"
    return scene
