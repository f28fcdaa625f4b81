"""Building blocks shared by the example scenes (bpy). The scene scripts import this
module by name: tools.devenv.load_scene_script puts examples/ on the import path."""
import bpy


def diffuse_material(name, color):
    """A material with one Diffuse BSDF of `color` (RGB)."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    nodes = mat.node_tree.nodes
    nodes.clear()
    bsdf = nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (*color, 1.0)
    out = nodes.new("ShaderNodeOutputMaterial")
    mat.node_tree.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


def mesh_object(scene, name, verts, faces, material):
    """A mesh object from vertex and face lists with one material, linked to `scene`."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(verts, [], faces)
    mesh.materials.append(material)
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    return obj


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
