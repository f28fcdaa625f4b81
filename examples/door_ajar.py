"""A far-light scene: a lit room seen through a door ajar (Georgiev & Slusallek 2010's
"lit around a corner" case). The camera is in a dark room; the only light is an area
light in the next room, and light reaches the camera's room through a narrow door gap,
so most light-traced VPLs land where the camera never looks.

    ./vpl-render --scene examples/door_ajar.py        # or import and call build(scene)
"""
import math
import bpy

from scene_parts import add_camera, black_world, box_quads, diffuse_material, quads_object, set_output, two_rooms_quads

ROOM_DEPTH, ROOM_WIDTH, ROOM_HEIGHT = 5.0, 4.0, 3.0
DOOR_Y0, DOOR_Y1, DOOR_HEIGHT = 1.6, 2.5, 2.2
DOOR_OPEN_DEGREES = 20.0


def build(scene):
    """Add the two rooms, the door, the light and the camera to `scene`."""
    white = diffuse_material("Walls", (0.7, 0.7, 0.7))
    wood = diffuse_material("Door", (0.5, 0.35, 0.2))
    d, w, h = ROOM_DEPTH, ROOM_WIDTH, ROOM_HEIGHT
    shell = two_rooms_quads(d, w, h)
    # The dividing wall at x = 0 with a door opening.
    shell += [[(0, 0, 0), (0, DOOR_Y0, 0), (0, DOOR_Y0, h), (0, 0, h)],
              [(0, DOOR_Y1, 0), (0, w, 0), (0, w, h), (0, DOOR_Y1, h)],
              [(0, DOOR_Y0, DOOR_HEIGHT), (0, DOOR_Y1, DOOR_HEIGHT), (0, DOOR_Y1, h), (0, DOOR_Y0, h)]]
    quads_object(scene, "Rooms", shell, white)

    door_width = DOOR_Y1 - DOOR_Y0
    door = quads_object(scene, "Door", box_quads(0.0, 0.04, 0.0, door_width, 0.0, DOOR_HEIGHT - 0.01), wood)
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
