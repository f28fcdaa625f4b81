"""Run by material_bake.py in its own Blender process:
<blender> -b --factory-startup --python material_bake_job.py -- BLEND OBJECT MATERIAL NODE OUTPUT UV_MAP
    FRAME SIZE MARGIN OUT.npy

Bakes output OUTPUT (an identifier) of node NODE of material MATERIAL on object OBJECT
of BLEND with Cycles: the socket routed into an Emission shader of strength 1, bake type
Emit into a SIZE x SIZE float image over UV map UV_MAP, islands extended by MARGIN
texels. The object's other materials bake black into an image of their own, so only this
material's faces fill the image. With OBJECT and UV_MAP empty, on a square whose UVs
span [0, 1] (a graph of the UVs alone). Saves the RGB, rows top-down, as float32
(SIZE, SIZE, 3).
"""
import sys

import bpy
import numpy as np


def _routed(material, node_name, output, image):
    """`material` (None: a black one) emitting the node output into `image`."""
    material = material or bpy.data.materials.new("vpl_elsewhere")
    material.use_nodes = True
    material.displacement_method = "BUMP"   # the surface as it is: no displaced geometry
    tree = material.node_tree
    socket = None
    if node_name:
        socket = next(s for s in tree.nodes[node_name].outputs if s.identifier == output)
    for node in [n for n in tree.nodes if n.bl_idname == "ShaderNodeOutputMaterial"]:
        tree.nodes.remove(node)
    emission = tree.nodes.new("ShaderNodeEmission")
    emission.inputs["Strength"].default_value = 1.0
    emission.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
    if socket is not None:
        tree.links.new(socket, emission.inputs["Color"])
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    out.target = "ALL"
    tree.links.new(emission.outputs[0], out.inputs["Surface"])
    out.is_active_output = True
    texture = tree.nodes.new("ShaderNodeTexImage")
    texture.image = image
    tree.nodes.active = texture
    return material


def _uv_square(material):
    """An object whose one face's UVs span [0, 1], with `material`."""
    mesh = bpy.data.meshes.new("vpl_uv_square")
    mesh.from_pydata([(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0)], [], [(0, 1, 2, 3)])
    mesh.uv_layers.new(name="UVMap").uv.foreach_set("vector", [0, 0, 1, 0, 1, 1, 0, 1])
    mesh.materials.append(material)
    return bpy.data.objects.new("vpl_uv_square", mesh)


def main(blend, object_name, material_name, node_name, output, uv_map, frame, size, margin, out):
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    with bpy.data.libraries.load(blend, link=False) as (source, target):
        if object_name:
            target.objects = [object_name]
        else:
            target.materials = [material_name]
    obj = target.objects[0] if object_name else _uv_square(target.materials[0])
    scene = bpy.context.scene
    scene.collection.objects.link(obj)
    scene.frame_set(frame)
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    # One sample: Cycles' first bake sample is the texel centre (init_from_bake.h), as the
    # node evaluator's bakes; more would average each texel's area.
    scene.cycles.samples = 1
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    image = bpy.data.images.new("vpl_bake", size, size, alpha=False, float_buffer=True)
    elsewhere = bpy.data.images.new("vpl_elsewhere", 8, 8, alpha=False, float_buffer=True)
    routed = _routed(bpy.data.materials[material_name], node_name, output, image)
    black = _routed(None, "", "", elsewhere)
    for slot in obj.material_slots:
        slot.material = routed if slot.material is not None and slot.material.name == material_name else black
    obj.hide_render = obj.hide_viewport = obj.hide_select = False
    view_layer = bpy.context.view_layer
    for other in view_layer.objects:
        other.select_set(other == obj)
    view_layer.objects.active = obj
    bpy.ops.object.bake(type="EMIT", margin=margin, margin_type="EXTEND", use_clear=True,
                        uv_layer=uv_map or "UVMap", target="IMAGE_TEXTURES")
    pixels = np.empty(size * size * 4, np.float32)
    image.pixels.foreach_get(pixels)
    # Blender images are bottom-up.
    np.save(out, np.ascontiguousarray(pixels.reshape(size, size, 4)[::-1, :, :3]))


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:]
    main(*argv[:6], int(argv[6]), int(argv[7]), int(argv[8]), argv[9])
