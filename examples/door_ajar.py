"""A far-light scene: a lit room seen through a door ajar (Georgiev & Slusallek 2010's
"lit around a corner" case). The camera is in a dark room; the only light is an area
light in the next room, and light reaches the camera's room through a narrow door gap,
so most light-traced VPLs land where the camera never looks.

    ./vpl-render --scene examples/door_ajar.py        # or import and call build(scene)
"""
import math
import bpy

ROOM_DEPTH, ROOM_WIDTH, ROOM_HEIGHT = 5.0, 4.0, 3.0
DOOR_Y0, DOOR_Y1, DOOR_HEIGHT = 1.6, 2.5, 2.2
DOOR_OPEN_DEGREES = 20.0


def _material(name, color):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.clear()
    bsdf = nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (*color, 1.0)
    out = nodes.new("ShaderNodeOutputMaterial")
    mat.node_tree.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


def _mesh_object(scene, name, quads, material):
    """One object from axis-aligned quads given as 4 corner points each."""
    verts, faces = [], []
    for quad in quads:
        faces.append(tuple(range(len(verts), len(verts) + 4)))
        verts.extend(quad)
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    return obj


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
    white = _material("Walls", (0.7, 0.7, 0.7))
    wood = _material("Door", (0.5, 0.35, 0.2))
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
    _mesh_object(scene, "Rooms", shell, white)

    door_width = DOOR_Y1 - DOOR_Y0
    door = _mesh_object(scene, "Door", _box_quads(0.0, 0.04, 0.0, door_width, 0.0, DOOR_HEIGHT - 0.01), wood)
    door.location = (0.0, DOOR_Y0, 0.0)   # hinged at the door's near edge, opening into the lit room
    door.rotation_euler = (0.0, 0.0, math.radians(180.0 - DOOR_OPEN_DEGREES) - math.pi)

    light = bpy.data.lights.new("Room light", "AREA")
    light.shape = "SQUARE"
    light.size = 1.0
    light.energy = 1000.0
    light_obj = bpy.data.objects.new("Room light", light)
    light_obj.location = (-d / 2, w / 2, h - 0.01)
    scene.collection.objects.link(light_obj)

    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = 24.0
    cam.location = (d - 0.3, 0.4, 1.6)
    cam.rotation_euler = (math.radians(80.0), 0.0, math.radians(72.0))
    scene.collection.objects.link(cam)
    scene.camera = cam

    world = bpy.data.worlds.new("World")
    world.color = (0.0, 0.0, 0.0)
    scene.world = world
    scene.render.resolution_x, scene.render.resolution_y = 320, 240
    scene.render.resolution_percentage = 100
    return scene
