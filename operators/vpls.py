"""Show VPLs: the last render's VPL set as points in the scene, coloured by power.

The points are a mesh of loose vertices (world positions) with the attributes `power`
(the VPL's RGB power, as the core has it), `vpl_color` (power scaled so the brightest
percent is white, for display) and `depth` (light bounces before the VPL), turned into a
point cloud by a Geometry Nodes modifier, so they show in the viewport and keep every
VPL inspectable in the spreadsheet. The object is hidden from renders.
"""
import bpy
import numpy as np

from .. import engine

OBJECT_NAME = "VPLs"
NODE_GROUP = "VPL Points"
MATERIAL = "VPL Power"
# Display colour: power / this quantile of the VPLs' largest channel, clipped to 1.
DISPLAY_QUANTILE = 0.99


def display_colors(power):
    """(N,4) RGBA in [0, 1] for (N,3) powers: scaled so the brightest percent saturates."""
    power = np.asarray(power, np.float64)
    peak = np.quantile(power.max(axis=1), DISPLAY_QUANTILE) if len(power) else 0.0
    rgb = np.clip(power / peak, 0.0, 1.0) if peak > 0 else np.zeros_like(power)
    return np.concatenate([rgb, np.ones((len(power), 1))], axis=1).astype(np.float32)


def _material():
    material = bpy.data.materials.get(MATERIAL)
    if material is not None:
        return material
    material = bpy.data.materials.new(MATERIAL)
    material.use_nodes = True
    nodes, links = material.node_tree.nodes, material.node_tree.links
    nodes.clear()
    attribute = nodes.new("ShaderNodeAttribute")
    attribute.attribute_name = "vpl_color"
    emission = nodes.new("ShaderNodeEmission")
    output = nodes.new("ShaderNodeOutputMaterial")
    links.new(attribute.outputs["Color"], emission.inputs["Color"])
    links.new(emission.outputs["Emission"], output.inputs["Surface"])
    return material


def _node_group():
    group = bpy.data.node_groups.get(NODE_GROUP)
    if group is not None:
        return group
    group = bpy.data.node_groups.new(NODE_GROUP, "GeometryNodeTree")
    group.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    group.interface.new_socket("Radius", in_out="INPUT", socket_type="NodeSocketFloat")
    group.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = group.nodes, group.links
    inputs, outputs = nodes.new("NodeGroupInput"), nodes.new("NodeGroupOutput")
    to_points = nodes.new("GeometryNodeMeshToPoints")
    set_material = nodes.new("GeometryNodeSetMaterial")
    set_material.inputs["Material"].default_value = _material()
    links.new(inputs.outputs["Geometry"], to_points.inputs["Mesh"])
    links.new(inputs.outputs["Radius"], to_points.inputs["Radius"])
    links.new(to_points.outputs["Points"], set_material.inputs["Geometry"])
    links.new(set_material.outputs["Geometry"], outputs.inputs["Geometry"])
    return group


def vpl_mesh(vpl_set):
    mesh = bpy.data.meshes.new(OBJECT_NAME)
    count = len(vpl_set)
    mesh.vertices.add(count)
    mesh.vertices.foreach_set("co", np.asarray(vpl_set.position, np.float32).reshape(-1))
    power = np.concatenate([np.asarray(vpl_set.power, np.float32), np.ones((count, 1), np.float32)], axis=1)
    mesh.attributes.new("power", "FLOAT_COLOR", "POINT").data.foreach_set("color", power.reshape(-1))
    mesh.attributes.new("vpl_color", "FLOAT_COLOR", "POINT").data.foreach_set(
        "color", display_colors(vpl_set.power).reshape(-1))
    mesh.attributes.new("depth", "INT", "POINT").data.foreach_set("value", np.asarray(vpl_set.depth, np.int32))
    mesh.update()
    return mesh


def show_vpls(scene, vpl_set, point_radius):
    """The object OBJECT_NAME in `scene` holding `vpl_set` (replacing an earlier one)."""
    mesh = vpl_mesh(vpl_set)
    obj = bpy.data.objects.get(OBJECT_NAME)
    if obj is None or obj.type != "MESH":
        obj = bpy.data.objects.new(OBJECT_NAME, mesh)
    else:
        old = obj.data
        obj.data = mesh
        if old.users == 0:
            bpy.data.meshes.remove(old)
    if obj.name not in scene.collection.all_objects:
        scene.collection.objects.link(obj)
    obj.matrix_world.identity()
    obj.hide_render = True   # a visualisation: renders of the scene stay as they were
    modifier = obj.modifiers.get(NODE_GROUP) or obj.modifiers.new(NODE_GROUP, "NODES")
    modifier.node_group = _node_group()
    radius_socket = next(s for s in modifier.node_group.interface.items_tree
                         if getattr(s, "in_out", "") == "INPUT" and s.name == "Radius")
    modifier[radius_socket.identifier] = float(point_radius)
    obj.update_tag()
    return obj


class VPL_OT_show_vpls(bpy.types.Operator):
    """Add the VPLs of the last VPL render (its last VPL pass) to the scene as points coloured by power"""
    bl_idname = "render.vpl_show_vpls"
    bl_label = "Show VPLs"
    bl_options = {'REGISTER', 'UNDO'}

    point_size: bpy.props.FloatProperty(
        name="Point Size", description="Radius of the points as a fraction of the scene's radius",
        default=0.004, min=1e-5, max=0.1, precision=4)

    @classmethod
    def poll(cls, context):
        if engine.last_render is None or engine.last_render.report.vpl_set is None:
            cls.poll_message_set("Render with VPL first (with Max Bounces and VPLs above 0)")
            return False
        return context.scene is not None

    def execute(self, context):
        last = engine.last_render
        vpl_set = last.report.vpl_set
        obj = show_vpls(context.scene, vpl_set, last.radius * self.point_size)
        self.report({'INFO'}, f"{len(vpl_set):,} VPLs of scene '{last.scene}' in object '{obj.name}'")
        return {'FINISHED'}
