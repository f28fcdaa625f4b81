"""A far-light scene: a lit room seen through a door ajar (Georgiev & Slusallek 2010's
"lit around a corner" case). The camera is in a dark room; the only light is an area
light in the next room, and light reaches the camera's room through a narrow door gap,
so most light-traced VPLs land where the camera never looks.

    ./vpl-render --scene examples/door_ajar.py        # or import and call build(scene)
"""
import math
import bpy

from scene_parts import add_camera, black_world, diffuse_material, mesh_object, set_output

ROOM_DEPTH, ROOM_WIDTH, ROOM_HEIGHT = 5.0, 4.0, 3.0
DOOR_Y0, DOOR_Y1, DOOR_HEIGHT = 1.6, 2.5, 2.2
DOOR_OPEN_DEGREES = 20.0


def _quads_object(scene, name, quads, material):
    """One object from quads given as 4 corner points each."""
    faces = [tuple(range(4 * i, 4 * i + 4)) for i in range(len(quads))]
    return mesh_object(scene, name, [p for quad in quads for p in quad], faces, material)


def _box_quads(x0, x1, y0, y1, z0, z1):
    return [
        [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0)],
        [(x0, y0, z1), (x0, y1, z1), (x1, y1, z1), (x1, y0, z1)],
        [(x0, y0, z0), (x0, y0, z1), (x1, y0, z1), (x1, y0, z0)],
        [(x0, y1, z0), (x1, y1, z0), (x1, y1, z1), (x0, y1, z1)],
        [(x0, y0, z0), (x0, y1, z0), (x0, y1, z1), (x0, y0, z1)],
        [(x1, y0, z0), (x1, y0, z1), (x1, y1, z1), (x1, y1, z0)],
    ]


def build(scene):
    """Add the two rooms, the door, the light and the camera to `scene`."""
    white = diffuse_material("Walls", (0.7, 0.7, 0.7))
    wood = diffuse_material("Door", (0.5, 0.35, 0.2))
    d, w, h = ROOM_DEPTH, ROOM_WIDTH, ROOM_HEIGHT
    shell = []
    for x0, x1 in ((-d, 0.0), (0.0, d)):
        shell += [
            [(x0, 0, 0), (x1, 0, 0), (x1, w, 0), (x0, w, 0)],           # floor
            [(x0, 0, h), (x0, w, h), (x1, w, h), (x1, 0, h)],           # ceiling
            [(x0, 0, 0), (x0, 0, h), (x1, 0, h), (x1, 0, 0)],           # side walls
            [(x0, w, 0), (x1, w, 0), (x1, w, h), (x0, w, h)],
        ]
    shell += [[(-d, 0, 0), (-d, w, 0), (-d, w, h), (-d, 0, h)],        # end walls
              [(d, 0, 0), (d, 0, h), (d, w, h), (d, w, 0)]]
    # The dividing wall at x = 0 with a door opening.
    shell += [[(0, 0, 0), (0, DOOR_Y0, 0), (0, DOOR_Y0, h), (0, 0, h)],
              [(0, DOOR_Y1, 0), (0, w, 0), (0, w, h), (0, DOOR_Y1, h)],
              [(0, DOOR_Y0, DOOR_HEIGHT), (0, DOOR_Y1, DOOR_HEIGHT), (0, DOOR_Y1, h), (0, DOOR_Y0, h)]]
    _quads_object(scene, "Rooms", shell, white)

    door_width = DOOR_Y1 - DOOR_Y0
    door = _quads_object(scene, "Door", _box_quads(0.0, 0.04, 0.0, door_width, 0.0, DOOR_HEIGHT - 0.01), wood)
    door.location = (0.0, DOOR_Y0, 0.0)   # hinged at the door's near edge, opening into the lit room
    door.rotation_euler = (0.0, 0.0, math.radians(180.0 - DOOR_OPEN_DEGREES) - math.pi)

    light = bpy.data.lights.new("Room light", "AREA")
    light.shape = "SQUARE"
    light.size = 1.0
    light.energy = 1000.0
    light_obj = bpy.data.objects.new("Room light", light)
    light_obj.location = (-d / 2, w / 2, h - 0.01)
    scene.collection.objects.link(light_obj)

    add_camera(scene, (d - 0.3, 0.4, 1.6), (math.radians(80.0), 0.0, math.radians(72.0)), lens=24.0)
    black_world(scene)
    set_output(scene, 320, 240)
    return scene
