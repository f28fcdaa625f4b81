"""The world -> one constant background radiance (the core has no environment maps).

Background (or Emission) colour x strength of the shader linked to the active World
Output; `world.color` without nodes; black without a world (as Cycles). A non-constant
colour is replaced by its average (an Environment Texture's solid-angle mean) or by the
socket's own value, with a warning.
"""
import bpy
import numpy as np

from .materials import convert_value, linked_source, socket_default


def world_color(scene, textures, warnings):
    world = scene.world
    if world is None:
        return np.zeros(3)
    tree = world.node_tree
    # `World.use_nodes` is deprecated in Blender 5, where the node tree is always used.
    if tree is None or (bpy.app.version < (5, 0, 0) and not world.use_nodes):
        return np.array(world.color[:3], np.float64)
    output = tree.get_output_node("CYCLES")
    if output is None or not output.inputs["Surface"].is_linked:
        return np.zeros(3)
    shader = linked_source(output.inputs["Surface"])
    if shader is None:
        return np.zeros(3)
    node = shader.node
    if node.bl_idname not in {"ShaderNodeBackground", "ShaderNodeEmission"}:
        warnings.append(f"world '{world.name}': {node.bl_label} is not supported, rendered black")
        return np.zeros(3)
    color = _color(node.inputs["Color"], world, textures, warnings)
    strength_source = linked_source(node.inputs["Strength"])
    strength = socket_default(node.inputs["Strength"])
    if strength_source is not None:
        if strength_source.node.bl_idname == "ShaderNodeValue":
            strength = socket_default(strength_source)
        else:
            warnings.append(f"world '{world.name}': strength from {strength_source.node.bl_label} "
                            f"replaced by the constant {strength:g}")
    return color * float(strength)


def _color(socket, world, textures, warnings):
    source = linked_source(socket)
    if source is None:
        return convert_value(socket_default(socket), "color")
    node = source.node
    if node.bl_idname == "ShaderNodeRGB":
        return convert_value(socket_default(source), "color")
    if node.bl_idname == "ShaderNodeTexEnvironment" and node.image is not None:
        rgba = textures.linear_rgba(node.image)
        if node.projection == "EQUIRECTANGULAR":
            rows = rgba.shape[0]
            weight = np.sin(np.pi * (np.arange(rows) + 0.5) / rows)[:, None]
            mean = (rgba[:, :, :3] * weight[:, :, None]).sum(axis=(0, 1)) / (weight.sum() * rgba.shape[1])
        else:
            mean = rgba[:, :, :3].mean(axis=(0, 1))
        warnings.append(f"world '{world.name}': environment texture '{node.image.name}' replaced by its "
                        "average colour (constant background)")
        return np.asarray(mean, np.float64)
    value = convert_value(socket_default(socket), "color")
    warnings.append(f"world '{world.name}': colour from {node.bl_label} replaced by the constant "
                    f"({value[0]:.3g}, {value[1]:.3g}, {value[2]:.3g})")
    return value
