"""Add Denoise Nodes: the compositor denoises the render with Blender's Denoise node.

Render Layers -> Denoise (Image; Albedo = Denoising Albedo, Normal = Denoising Normal)
-> the compositor's output, with the view layer's Denoising Data passes turned on. The
compositor tree is Blender 5's `scene.compositing_node_group` (a node group whose Group
Output is the result; the Denoise node's options are input sockets) or, in Blender
4.2-4.5, `scene.node_tree` with `scene.use_nodes` and a Composite node: found by feature
detection. The nodes are found again by name, so a second run rewires them instead of
adding more.
"""
import bpy

from ..engine import flag_owner
from ..vpl_engine.passes import DENOISING_ALBEDO, DENOISING_FLAG, DENOISING_NORMAL

TREE_NAME = "VPL Denoise"
# The engines with the Denoising Data passes.
ENGINES = ("VPL_RENDER", "CYCLES")
RENDER_LAYERS, DENOISE, OUTPUT = "VPL Render Layers", "VPL Denoise", "VPL Output"


def is_node_group_compositor(scene):
    """Blender 5: the compositor is a node group on the scene, its result a Group Output."""
    return hasattr(scene, "compositing_node_group")


def compositor_tree(scene):
    """The scene's compositor node tree, made (and turned on) where it has none."""
    if is_node_group_compositor(scene):
        if scene.compositing_node_group is None:
            scene.compositing_node_group = bpy.data.node_groups.new(TREE_NAME, "CompositorNodeTree")
        return scene.compositing_node_group
    scene.use_nodes = True
    return scene.node_tree


def node(tree, name, kind, location):
    """The node `name` of `tree`, added as a `kind` node at `location` where missing."""
    found = tree.nodes.get(name)
    if found is None or found.bl_idname != kind:
        found = tree.nodes.new(kind)
        found.name = found.label = name
        found.location = location
    return found


def output_socket(scene, tree):
    """The socket the compositor's result comes from: Blender 5's Group Output (with an
    Image output in the tree's interface), or 4.x's Composite node."""
    if is_node_group_compositor(scene):
        if not any(item.item_type == 'SOCKET' and item.in_out == 'OUTPUT' for item in tree.interface.items_tree):
            tree.interface.new_socket(name="Image", in_out='OUTPUT', socket_type='NodeSocketColor')
        return node(tree, OUTPUT, "NodeGroupOutput", (600, 0)).inputs[0]
    return node(tree, OUTPUT, "CompositorNodeComposite", (600, 0)).inputs["Image"]


def set_option(denoise, name, value, attribute, attribute_value):
    """A Denoise option: an input socket in Blender 5, a node property before."""
    if name in denoise.inputs:
        denoise.inputs[name].default_value = value
    elif hasattr(denoise, attribute):
        setattr(denoise, attribute, attribute_value)


def add_denoise_nodes(scene, view_layer):
    """Wire the compositor of `scene` as the module says, for `view_layer` -> the Denoise node."""
    owner, flag = flag_owner(view_layer, DENOISING_FLAG)
    if owner is None:
        raise RuntimeError("the view layer has no Denoising Data flag (the Cycles add-on is off)")
    setattr(owner, flag, True)
    tree = compositor_tree(scene)
    layers = node(tree, RENDER_LAYERS, "CompositorNodeRLayers", (0, 0))
    layers.scene, layers.layer = scene, view_layer.name
    denoise = node(tree, DENOISE, "CompositorNodeDenoise", (300, 0))
    set_option(denoise, "HDR", True, "use_hdr", True)
    set_option(denoise, "Prefilter", "Accurate", "prefilter", 'ACCURATE')
    for source, target in (("Image", "Image"), (DENOISING_ALBEDO, "Albedo"), (DENOISING_NORMAL, "Normal")):
        if source not in layers.outputs:
            raise RuntimeError(f"Render Layers has no '{source}' output")
        tree.links.new(layers.outputs[source], denoise.inputs[target])
    tree.links.new(denoise.outputs["Image"], output_socket(scene, tree))
    scene.render.use_compositing = True
    return denoise


class VPL_OT_add_denoise_nodes(bpy.types.Operator):
    """Denoise the render in the compositor: Render Layers -> Denoise (with the Denoising Albedo and Normal passes, which this turns on) -> output"""
    bl_idname = "render.vpl_add_denoise_nodes"
    bl_label = "Add Denoise Nodes"
    bl_options = {'REGISTER', 'UNDO'}

    @classmethod
    def poll(cls, context):
        if context.scene is None or context.view_layer is None:
            return False
        if context.scene.render.engine not in ENGINES:
            cls.poll_message_set("The render engine has no Denoising Data passes: choose VPL or Cycles")
            return False
        return True

    def execute(self, context):
        try:
            add_denoise_nodes(context.scene, context.view_layer)
        except RuntimeError as exc:
            self.report({'ERROR'}, str(exc))
            return {'CANCELLED'}
        self.report({'INFO'}, "The compositor denoises the render (Render Layers -> Denoise -> output)")
        return {'FINISHED'}
