"""A room lit by many emitters, the light tree's case (bench/many_lights.py): 100 small
point lamps of 1-200 W hung at different heights over the room and an emissive sphere of
20,480 triangles (an icosphere) on a table, with a few boxes on the floor. Any point is
lit mostly by the few lamps near it, which choosing emitters by flux alone ignores.

    ./vpl-render --scene examples/many_lights.py         # or import and call build(scene)
"""
import math
import random
import bpy

from scene_parts import add_camera, black_world, box_quads, diffuse_material, quads_object, set_output

ROOM_DEPTH, ROOM_WIDTH, ROOM_HEIGHT = 8.0, 6.0, 3.0
LAMPS = 100
LAMP_WATTS = (1.0, 200.0)
LAMP_RADIUS = 0.03
SPHERE_RADIUS = 0.35
SPHERE_SUBDIVISIONS = 6        # 20 * 4^(6 - 1) triangles
SPHERE_STRENGTH = 8.0


def emission_material(name, strength):
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.clear()
    emission = nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = strength
    out = nodes.new("ShaderNodeOutputMaterial")
    mat.node_tree.links.new(emission.outputs["Emission"], out.inputs["Surface"])
    return mat


def build(scene):
    """Add the room, the lamps, the emissive sphere and the camera to `scene`."""
    d, w, h = ROOM_DEPTH, ROOM_WIDTH, ROOM_HEIGHT
    walls = diffuse_material("Walls", (0.7, 0.7, 0.7))
    floor = [(0, 0, 0), (d, 0, 0), (d, w, 0), (0, w, 0)]
    ceiling = [(0, 0, h), (0, w, h), (d, w, h), (d, 0, h)]
    sides = [[(0, 0, 0), (0, 0, h), (d, 0, h), (d, 0, 0)], [(0, w, 0), (d, w, 0), (d, w, h), (0, w, h)],
             [(0, 0, 0), (0, w, 0), (0, w, h), (0, 0, h)], [(d, 0, 0), (d, 0, h), (d, w, h), (d, w, 0)]]
    quads_object(scene, "Room", [floor, ceiling] + sides, walls)
    boxes = diffuse_material("Boxes", (0.6, 0.45, 0.3))
    quads_object(scene, "Boxes", box_quads(1.5, 2.3, 1.0, 1.8, 0.0, 0.8) + box_quads(5.2, 6.4, 3.8, 4.6, 0.0, 0.5)
                 + box_quads(3.6, 4.4, 2.6, 3.4, 0.0, 0.7), boxes)     # the last one is the sphere's table

    rng = random.Random(7)
    for i in range(LAMPS):
        light = bpy.data.lights.new(f"Lamp {i}", "POINT")
        light.energy = rng.uniform(*LAMP_WATTS)
        light.shadow_soft_size = LAMP_RADIUS
        light.color = (1.0, rng.uniform(0.7, 1.0), rng.uniform(0.5, 1.0))
        obj = bpy.data.objects.new(f"Lamp {i}", light)
        obj.location = (rng.uniform(0.3, d - 0.3), rng.uniform(0.3, w - 0.3), rng.uniform(1.2, h - 0.2))
        scene.collection.objects.link(obj)

    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=SPHERE_SUBDIVISIONS, radius=SPHERE_RADIUS,
                                          location=(4.0, 3.0, 0.7 + SPHERE_RADIUS))
    sphere = bpy.context.object
    sphere.name = "Glowing sphere"
    sphere.data.materials.append(emission_material("Glow", SPHERE_STRENGTH))

    add_camera(scene, (0.4, 0.4, 1.7), (math.radians(78.0), 0.0, math.radians(-55.0)), lens=20.0)
    black_world(scene)
    set_output(scene, 320, 240)
    return scene
