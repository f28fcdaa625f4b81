"""The world -> vpl_engine.Environment: its radiance as a lat-long map (docs/ALGORITHMS.md 12).

The shader linked to the active World Output is evaluated at the centre direction of
every map pixel by the node evaluator (nodes.py): Background and Emission (colour x
strength), Mix Shader and Add Shader of those, and any input the evaluator knows
(Environment Texture in both projections behind Mapping / Texture Coordinate, gradients,
mixes, maths, colour ramps, Light Path's Is Camera Ray). A world that does not depend
on the direction is one pixel. Where a Light Path output changes the result, camera rays
get their own map (Is Camera Ray 1) and every other ray the other (0).

A world with any other node (Sky Texture, noise, node groups ...) is rendered by Cycles
itself through a panoramic camera (world_bake.py), which is exact for every node tree
but sees the world as camera rays do; the report says so. Maps are cached by the world's
content, in memory and for baked worlds on disk, so a second render does not evaluate
or bake again.

The map is as fine as the largest Environment Texture (its height, 64 to 1024 rows, two
columns per row), else BAKE_HEIGHT rows. The world's Ray Visibility for camera rays is
honoured (camera rays see black); its other ray visibilities are named in a warning
when off. `world.color` without nodes; black without a world (as Cycles).
"""
import hashlib

import bpy
import numpy as np

from ..vpl_engine.environment import Environment, pixel_directions
from . import world_bake
from .materials import linked_source
from .nodes import Evaluator, Points, Unsupported
from .textures import _state

# Rows of a map for worlds without images (procedural skies are smooth); columns are 2x.
BAKE_HEIGHT = 256
MIN_HEIGHT, MAX_HEIGHT = 64, 1024
_SHADERS = {"ShaderNodeBackground", "ShaderNodeEmission", "ShaderNodeMixShader", "ShaderNodeAddShader"}
# Content key -> Environment of the worlds evaluated in this process (a few at most).
_CACHE = {}
_CACHE_SIZE = 4


def export_world(scene, textures, warnings):
    """The Environment of scene.world; what it renders approximately goes to `warnings`."""
    world = scene.world
    if world is None:
        return Environment.constant(np.zeros(3))
    tree = world.node_tree
    # `World.use_nodes` is deprecated in Blender 5, where the node tree is always used.
    if tree is None or (bpy.app.version < (5, 0, 0) and not world.use_nodes):
        return Environment.constant(np.array(world.color[:3], np.float64))
    output = tree.get_output_node("CYCLES")
    if output is None or not output.inputs["Surface"].is_linked:
        return Environment.constant(np.zeros(3))
    _check_visibility(world, warnings)
    camera_visible = _camera_visible(world)
    key = (content_key(world), camera_visible)
    cached = _CACHE.get(key)
    if cached is None:
        environment, notes = _evaluate(world, output, textures)
        if not camera_visible:
            environment = Environment(environment.radiance, np.zeros((1, 1, 3)))
        cached = _CACHE[key] = environment, notes
        while len(_CACHE) > _CACHE_SIZE:
            _CACHE.pop(next(iter(_CACHE)))
    environment, notes = cached
    warnings.extend(notes)
    return environment


def _camera_visible(world):
    visibility = getattr(world, "cycles_visibility", None)
    return visibility is None or visibility.camera


def _check_visibility(world, warnings):
    visibility = getattr(world, "cycles_visibility", None)
    if visibility is None:
        return
    hidden = [name for name in ("diffuse", "glossy", "transmission") if not getattr(visibility, name)]
    if hidden:
        warnings.append(f"world '{world.name}': Ray Visibility {', '.join(hidden)} off is not supported, "
                        "the world lights every ray")


def _evaluate(world, output, textures):
    """(Environment, warnings) of a world's node tree."""
    notes = []
    surface = output.inputs["Surface"]
    up = np.array([[0.0, 0.0, 1.0]])
    probe = Evaluator(Points(generated=up, object=up, normal=-up), textures)
    try:
        constant = _shader(probe, surface)
    except Unsupported as unsupported:
        return _baked(world, str(unsupported), notes), notes
    if not probe.uses_points and not probe.uses_light_path:
        return Environment.constant(constant[0]), notes
    # A world that only tells camera rays apart needs one pixel per ray kind.
    height = _height(world) if probe.uses_points else 1
    d = pixel_directions(height, 2 * height)
    maps = []
    for camera_ray in (False, True) if probe.uses_light_path else (False,):
        points = Points(generated=d, object=d, normal=-d, camera_ray=camera_ray)
        radiance = _shader(Evaluator(points, textures), surface)
        maps.append(radiance.reshape(height, 2 * height, 3))
    camera = maps[1] if len(maps) > 1 and not np.array_equal(maps[0], maps[1]) else None
    return Environment(maps[0], camera), notes


def _shader(ev, socket):
    """Radiance (N,3) of the closure feeding a shader socket (black if unlinked)."""
    source = linked_source(socket)
    if source is None:
        return np.zeros((ev.n, 3))
    node = source.node
    if node.bl_idname not in _SHADERS:
        raise Unsupported(node.bl_label)
    if node.bl_idname == "ShaderNodeAddShader":
        return _shader(ev, node.inputs[0]) + _shader(ev, node.inputs[1])
    if node.bl_idname == "ShaderNodeMixShader":
        fac = np.clip(ev.socket(node.inputs["Fac"]), 0.0, 1.0)[:, None]
        return (1 - fac) * _shader(ev, node.inputs[1]) + fac * _shader(ev, node.inputs[2])
    return ev.socket(node.inputs["Color"]) * ev.socket(node.inputs["Strength"])[:, None]


def _height(world):
    """Map rows: the largest Environment Texture's, else BAKE_HEIGHT."""
    heights = [node.image.size[1] for node in _nodes(world.node_tree)
               if node.bl_idname == "ShaderNodeTexEnvironment" and node.image is not None and node.image.size[1] > 0]
    return int(np.clip(max(heights), MIN_HEIGHT, MAX_HEIGHT)) if heights else BAKE_HEIGHT


def _baked(world, unsupported, notes):
    height = _height(world)
    try:
        radiance = world_bake.bake(world.original, content_key(world), 2 * height, height)
    except world_bake.BakeError as error:
        notes.append(f"world '{world.name}': {unsupported} could not be rendered by Cycles ({error}); "
                     "the world is black")
        return Environment.constant(np.zeros(3))
    notes.append(f"world '{world.name}': {unsupported} rendered by Cycles into a {2 * height}x{height} map "
                 "(as camera rays see it)")
    return Environment(radiance)


def _nodes(tree, seen=None):
    """Every node of a tree and of the node groups inside it."""
    seen = set() if seen is None else seen
    if tree is None or tree.name in seen:
        return
    seen.add(tree.name)
    for node in tree.nodes:
        yield node
        if getattr(node, "node_tree", None) is not None:
            yield from _nodes(node.node_tree, seen)


def content_key(world):
    """A digest of everything a world's radiance depends on."""
    return node_tree_key(world.node_tree)


def node_tree_key(tree):
    """A digest of everything a node tree computes from: nodes, their settings and
    inputs, links, images (by file, date and settings), node groups."""
    h = hashlib.sha1()

    def put(*values):
        h.update(repr(values).encode())

    for node in _nodes(tree):
        put(node.id_data.name, node.name, node.bl_idname, node.mute)
        for prop in node.bl_rna.properties:
            if prop.identifier in ("rna_type", "location", "location_absolute", "width", "height", "dimensions",
                                   "select", "show_options", "show_preview", "hide", "show_texture", "label",
                                   "color", "use_custom_color", "warning_propagation"):
                continue
            value = getattr(node, prop.identifier, None)
            if prop.type in ("BOOLEAN", "INT", "FLOAT", "STRING", "ENUM"):
                put(prop.identifier, value if not hasattr(value, "__len__") or isinstance(value, str) else tuple(value))
            elif isinstance(value, bpy.types.Image):
                put(prop.identifier, _state(value))
            elif isinstance(value, bpy.types.ID):
                put(prop.identifier, value.name)
        ramp = getattr(node, "color_ramp", None)
        if ramp is not None:
            put(ramp.color_mode, ramp.interpolation, [(e.position, tuple(e.color)) for e in ramp.elements])
        for socket in node.inputs:
            value = getattr(socket, "default_value", None)
            put(socket.identifier, None if value is None else (tuple(value) if hasattr(value, "__len__") else value))
        if node.bl_idname == "ShaderNodeTexCoord" and node.object is not None:
            put(tuple(map(tuple, node.object.matrix_world)))
    for t in {node.id_data for node in _nodes(tree)}:
        for link in t.links:
            put(t.name, link.from_node.name, link.from_socket.identifier, link.to_node.name,
                link.to_socket.identifier, link.is_muted)
    return h.hexdigest()
