"""Helpers for tests that drive Blender (the `bpy` module): scenes, Cycles references, EXR I/O."""
import sys
from pathlib import Path
import numpy as np
import bpy
import OpenImageIO as oiio

from tools.devenv import load_addon


def reset_blender():
    """An empty factory scene with the extension registered."""
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    load_addon()
    return bpy.context.scene


def read_exr(path):
    """All channels of an EXR (single- or multi-part) as {layer.pass or '': (H, W, C)} top-down.

    Channel names 'ViewLayer.Combined.R' group by 'ViewLayer.Combined'; plain 'R','G','B','A'
    group under ''."""
    groups = {}
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise OSError(f"cannot read {path}: {oiio.geterror()}")
    try:
        sub = 0
        while inp.seek_subimage(sub, 0):
            spec = inp.spec()
            # Explicit subimage: the (chbegin, chend) overload crashes on multi-part files.
            pixels = inp.read_image(sub, 0, 0, spec.nchannels, "float")
            for c, name in enumerate(spec.channelnames):
                prefix, _, chan = name.rpartition(".")
                groups.setdefault(prefix, {})[chan] = pixels[:, :, c]
            sub += 1
    finally:
        inp.close()
    order = "RGBAXYZVUW"
    return {k: np.stack([v[c] for c in sorted(v, key=lambda c: order.find(c) if c in order else 99)], axis=2)
            for k, v in groups.items()}


def passes_from_exr(path, view_layer="ViewLayer"):
    """{pass name: (H, W, C)} from a multilayer EXR Blender wrote."""
    prefix = view_layer + "."
    return {k[len(prefix):]: v for k, v in read_exr(path).items() if k.startswith(prefix)}


def render_to_exr(scene, path, multilayer=True):
    """Render `scene` with its current engine to `path` (EXR, float), return the passes."""
    path = Path(path)
    img = scene.render.image_settings
    if multilayer:
        if hasattr(img, "media_type"):
            img.media_type = "MULTI_LAYER_IMAGE"
        img.file_format = "OPEN_EXR_MULTILAYER"
    else:
        if hasattr(img, "media_type"):
            img.media_type = "IMAGE"
        img.file_format = "OPEN_EXR"
    img.color_depth = "32"
    scene.render.filepath = str(path)
    scene.render.use_file_extension = False
    bpy.ops.render.render(write_still=True, scene=scene.name)
    if multilayer:
        return passes_from_exr(path, bpy.context.view_layer.name if scene.view_layers else "ViewLayer")
    return {"Combined": read_exr(path)[""]}


def configure_cycles(scene, samples, max_bounces, threads=2, seed=0):
    """Cycles set up as a fair reference (see DEVELOPERS guide)."""
    scene.render.engine = "CYCLES"
    c = scene.cycles
    c.device = "CPU"
    c.samples = samples
    c.use_adaptive_sampling = False
    c.use_denoising = False
    c.sample_clamp_direct = 0.0
    c.sample_clamp_indirect = 0.0
    c.blur_glossy = 0.0
    c.light_sampling_threshold = 0.0
    c.max_bounces = max_bounces
    for name in ("diffuse_bounces", "glossy_bounces", "transmission_bounces", "volume_bounces",
                 "transparent_max_bounces"):
        setattr(c, name, max(max_bounces, 1) if name == "transparent_max_bounces" else max_bounces)
    c.caustics_reflective = True
    c.caustics_refractive = True
    c.seed = seed
    c.use_animated_seed = False
    scene.render.threads_mode = "FIXED"
    scene.render.threads = threads
    scene.view_settings.view_transform = "Standard"
    scene.render.film_transparent = False


def configure_vpl(scene, **settings):
    scene.render.engine = "VPL_RENDER"
    for name, value in settings.items():
        setattr(scene.vpl, name, value)


def set_resolution(scene, width, height):
    scene.render.resolution_x = width
    scene.render.resolution_y = height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = 1
    scene.render.pixel_aspect_y = 1


def add_camera(scene, location, rotation_euler, lens=50.0, ortho_scale=None):
    data = bpy.data.cameras.new("Camera")
    data.lens = lens
    if ortho_scale is not None:
        data.type = "ORTHO"
        data.ortho_scale = ortho_scale
    obj = bpy.data.objects.new("Camera", data)
    obj.location = location
    obj.rotation_euler = rotation_euler
    scene.collection.objects.link(obj)
    scene.camera = obj
    return obj


def add_light(scene, kind, location, rotation=(0, 0, 0), scale=(1, 1, 1), name=None, **props):
    """A light object of `kind` ('POINT', 'SPOT', 'AREA', 'SUN') with light-data `props`,
    named `name` (default: the kind)."""
    name = name or kind.title()
    data = bpy.data.lights.new(name, kind)
    for prop, value in props.items():
        setattr(data, prop, value)
    obj = bpy.data.objects.new(name, data)
    obj.location, obj.rotation_euler, obj.scale = location, rotation, scale
    scene.collection.objects.link(obj)
    return obj


def add_plane(scene, size=2.0, location=(0, 0, 0), material=None, name="Plane"):
    mesh = bpy.data.meshes.new(name)
    h = size / 2
    mesh.from_pydata([(-h, -h, 0), (h, -h, 0), (h, h, 0), (-h, h, 0)], [], [(0, 1, 2, 3)])
    obj = bpy.data.objects.new(name, mesh)
    obj.location = location
    if material is not None:
        mesh.materials.append(material)
    scene.collection.objects.link(obj)
    return obj


def diffuse_material(color=(0.8, 0.8, 0.8), name="Diffuse"):
    """A Diffuse BSDF material of RGB `color`, or of the output socket `color(nodes, links)`
    returns (a node graph on its Color)."""
    mat = bpy.data.materials.new(name)
    mat.use_nodes = True
    tree = mat.node_tree
    tree.nodes.clear()
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    bsdf = tree.nodes.new("ShaderNodeBsdfDiffuse")
    if callable(color):
        tree.links.new(color(tree.nodes, tree.links), bsdf.inputs["Color"])
    else:
        bsdf.inputs["Color"].default_value = (*color, 1.0)
    tree.links.new(bsdf.outputs["BSDF"], out.inputs["Surface"])
    return mat


def mirror_material(color=(1.0, 1.0, 1.0), name="Mirror"):
    """A Glossy BSDF material of roughness 0 (a perfect mirror) of RGB `color`."""
    mat = bpy.data.materials.new(name)
    nodes = mat.node_tree.nodes
    nodes.clear()
    glossy = nodes.new("ShaderNodeBsdfGlossy")
    glossy.inputs["Roughness"].default_value = 0.0
    glossy.inputs["Color"].default_value = (*color, 1.0)
    mat.node_tree.links.new(glossy.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    return mat


def set_world_color(scene, color, strength=1.0):
    world = scene.world or bpy.data.worlds.new("World")
    scene.world = world
    world.use_nodes = True
    bg = world.node_tree.nodes.get("Background") or world.node_tree.nodes.new("ShaderNodeBackground")
    bg.inputs["Color"].default_value = (*color, 1.0)
    bg.inputs["Strength"].default_value = strength
    out = world.node_tree.nodes.get("World Output") or world.node_tree.nodes.new("ShaderNodeOutputWorld")
    if not out.inputs["Surface"].is_linked:
        world.node_tree.links.new(bg.outputs["Background"], out.inputs["Surface"])
    return world


def write_exr(path, image):
    """Write a float (H, W, C) top-down array as a single-part float EXR (RGB or RGBA)."""
    image = np.ascontiguousarray(image, np.float32)
    height, width, channels = image.shape
    spec = oiio.ImageSpec(width, height, channels, "float")
    spec.channelnames = ("R", "G", "B", "A")[:channels]
    spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(str(path))
    if out is None or not out.open(str(path), spec):
        raise OSError(f"cannot write {path}: {oiio.geterror()}")
    try:
        out.write_image(image)
    finally:
        out.close()


def export_scene(cancel=None):
    """The extension's export of the current scene (vpl_engine.Scene), as the engine builds it."""
    load_addon()
    return sys.modules["vpl_render"].export.build_scene(bpy.context.evaluated_depsgraph_get(), cancel=cancel)
