"""The far-light scene of the VPL distribution benchmark: a lit room seen through a door
ajar, the light around the corner (Georgiev & Slusallek 2010's case). The camera is in a
dark room; the only light is an area light in the next room, beyond the door's far jamb,
so that no line from it passes the door. The floor-to-ceiling door, 20 degrees ajar, opens into the camera's room; light gets
in only through the gap at its free edge, after a bounce in the lit room, and lands
mostly on the far side of the camera's room (y > DOOR_Y1), which the camera does not see:
what it sees is lit by that light's next bounce. So the few light-traced VPLs that matter
(about 6%) are the ones that got through the gap. (examples/door_ajar.py is the milder
case, with the light seen through the door, that Cycles' references can resolve.)

    ./vpl-render --scene examples/door_gap.py         # or import and call build(scene)
"""
import math
import bpy

from scene_parts import add_camera, black_world, box_quads, diffuse_material, quads_object, set_output, two_rooms_quads

ROOM_DEPTH, ROOM_WIDTH, ROOM_HEIGHT = 5.0, 4.0, 3.0
DOOR_Y0, DOOR_Y1 = 1.6, 2.5
WALL = 0.02                # the dividing wall's thickness
# Bright, as the camera sees only light that came through the gap: its view's mean is
# about 0.4, where bench/metrics.py's rel-MSE is meant to work.
LIGHT_WATTS = 30000.0
DOOR_OPEN_DEGREES = 20.0


def build(scene):
    """Add the two rooms, the door, the light and the camera to `scene`."""
    white = diffuse_material("Walls", (0.7, 0.7, 0.7))
    wood = diffuse_material("Door", (0.5, 0.35, 0.2))
    d, w, h = ROOM_DEPTH, ROOM_WIDTH, ROOM_HEIGHT
    shell = two_rooms_quads(d, w, h)
    # The dividing wall between x = -WALL and 0 with a full-height door opening (no gap above
    # the door). Not infinitely thin: a point of the camera's room within a ray offset of such
    # a wall (in a corner) would see through it into the lit room.
    t = -WALL
    shell += [[(0, 0, 0), (0, DOOR_Y0, 0), (0, DOOR_Y0, h), (0, 0, h)],
              [(0, DOOR_Y1, 0), (0, w, 0), (0, w, h), (0, DOOR_Y1, h)],
              [(t, 0, 0), (t, 0, h), (t, DOOR_Y0, h), (t, DOOR_Y0, 0)],
              [(t, DOOR_Y1, 0), (t, DOOR_Y1, h), (t, w, h), (t, w, 0)],
              [(t, DOOR_Y0, 0), (t, DOOR_Y0, h), (0, DOOR_Y0, h), (0, DOOR_Y0, 0)],     # the jambs
              [(t, DOOR_Y1, 0), (0, DOOR_Y1, 0), (0, DOOR_Y1, h), (t, DOOR_Y1, h)]]
    quads_object(scene, "Rooms", shell, white)

    door_width = DOOR_Y1 - DOOR_Y0
    # Its hinge end reaches into the wall, which leaves no crack at the hinge.
    door = quads_object(scene, "Door", box_quads(0.0, 0.04, -0.03, door_width, 0.0, h), wood)
    door.location = (0.0, DOOR_Y0, 0.0)   # hinged at the door's near edge, opening into the camera's room
    door.rotation_euler = (0.0, 0.0, math.radians(180.0 - DOOR_OPEN_DEGREES) - math.pi)

    light = bpy.data.lights.new("Room light", "AREA")
    light.shape = "SQUARE"
    light.size = 0.8
    light.energy = LIGHT_WATTS
    light_obj = bpy.data.objects.new("Room light", light)
    # 0.6 m beyond the far jamb: lines from it through the opening pass behind the door's
    # free edge, so the camera's room gets no direct light.
    light_obj.location = (-d / 2, 3.5, h - 0.01)
    scene.collection.objects.link(light_obj)

    # Level, its right edge looking along -x just short of y = DOOR_Y1: it sees the hinge
    # side of the room and the door, not the gap nor most of what the gap lights.
    lens = 24.0
    half_fov = math.atan(18.0 / lens)      # the 36 mm sensor's width
    add_camera(scene, (d - 0.2, DOOR_Y1 - 0.1, 1.5), (math.radians(90.0), 0.0, math.pi / 2 + half_fov), lens=lens)
    black_world(scene)
    set_output(scene, 320, 240)
    return scene
