"""Building blocks shared by the example scenes (bpy). The scene scripts import this
module by name: tools.devenv.load_scene_script puts examples/ on the import path."""
import math

import bpy


def node_material(name, bsdf_type, **inputs):
    """A material with one BSDF node of type `bsdf_type`, its inputs set by name."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.clear()
    bsdf = nodes.new(bsdf_type)
    for key, value in inputs.items():
        bsdf.inputs[key].default_value = value
    out = nodes.new("ShaderNodeOutputMaterial")
    mat.node_tree.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


def diffuse_material(name, color):
    """A material with one Diffuse BSDF of `color` (RGB)."""
    return node_material(name, "ShaderNodeBsdfDiffuse", Color=(*color, 1.0))


def mesh_object(scene, name, verts, faces, material):
    """A mesh object from vertex and face lists with one material, linked to `scene`."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    return obj


def quads_object(scene, name, quads, material):
    """One object from quads given as 4 corner points each."""
    faces = [tuple(range(4 * i, 4 * i + 4)) for i in range(len(quads))]
    return mesh_object(scene, name, [p for quad in quads for p in quad], faces, material)


def box_quads(x0, x1, y0, y1, z0, z1):
    """The six outward-facing quads of an axis-aligned box."""
    return [
        [(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0)],
        [(x0, y0, z1), (x0, y1, z1), (x1, y1, z1), (x1, y0, z1)],
        [(x0, y0, z0), (x0, y0, z1), (x1, y0, z1), (x1, y0, z0)],
        [(x0, y1, z0), (x1, y1, z0), (x1, y1, z1), (x0, y1, z1)],
        [(x0, y0, z0), (x0, y1, z0), (x0, y1, z1), (x0, y0, z1)],
        [(x1, y0, z0), (x1, y0, z1), (x1, y1, z1), (x1, y1, z0)],
    ]


def two_rooms_quads(depth, width, height):
    """Inward-facing floor, ceiling and walls of two rooms side by side, x in [-depth, 0]
    and [0, depth] (the dividing wall at x = 0 is the caller's: it has the opening)."""
    d, w, h = depth, width, height
    quads = []
    for x0, x1 in ((-d, 0.0), (0.0, d)):
        quads += [
            [(x0, 0, 0), (x1, 0, 0), (x1, w, 0), (x0, w, 0)],           # floor
            [(x0, 0, h), (x0, w, h), (x1, w, h), (x1, 0, h)],           # ceiling
            [(x0, 0, 0), (x0, 0, h), (x1, 0, h), (x1, 0, 0)],           # side walls
            [(x0, w, 0), (x1, w, 0), (x1, w, h), (x0, w, h)],
        ]
    quads += [[(-d, 0, 0), (-d, w, 0), (-d, w, h), (-d, 0, h)],        # end walls
              [(d, 0, 0), (d, 0, h), (d, w, h), (d, w, 0)]]
    return quads


def add_camera(scene, location, rotation_euler, lens):
    """A perspective camera, made the scene's camera."""
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    cam.data.lens = lens
    cam.location = location
    cam.rotation_euler = rotation_euler
    scene.collection.objects.link(cam)
    scene.camera = cam
    return cam


def black_world(scene):
    """A world that emits nothing (Blender 5 gives new worlds a grey Background node)."""
    world = bpy.data.worlds.new("World")
    world.color = (0.0, 0.0, 0.0)
    if world.node_tree:
        for node in world.node_tree.nodes:
            if node.type == "BACKGROUND":
                node.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    scene.world = world
    return world


def set_output(scene, width, height):
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100


def uv_sphere(center, radius, rings, segments, verts, faces, squash=1.0):
    """A UV sphere (quads, triangles at the poles), its height scaled by `squash`,
    appended to verts / faces."""
    base = len(verts)
    for r in range(1, rings):
        theta = math.pi * r / rings
        for s in range(segments):
            phi = 2 * math.pi * s / segments
            verts.append((center[0] + radius * math.sin(theta) * math.cos(phi),
                          center[1] + radius * math.sin(theta) * math.sin(phi),
                          center[2] + squash * radius * math.cos(theta)))
    top, bottom = len(verts), len(verts) + 1
    verts.append((center[0], center[1], center[2] + squash * radius))
    verts.append((center[0], center[1], center[2] - squash * radius))
    for s in range(segments):
        t = (s + 1) % segments
        faces.append((top, base + s, base + t))
        for r in range(rings - 2):
            a, b = base + r * segments, base + (r + 1) * segments
            faces.append((a + s, b + s, b + t, a + t))
        last = base + (rings - 2) * segments
        faces.append((bottom, last + t, last + s))
