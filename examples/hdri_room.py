"""A corner of a room open to the sky, lit by an HDRI: a diffuse and a glossy sphere on a
floor between two walls. The HDRI is made here (an equirectangular float image, packed
into the scene): a sky brightening to the zenith, a warm horizon, a dark ground and a
sharp sun 35 degrees up, about 1 degree across, carrying most of the light; rotated by
a Mapping node in front of the Environment Texture as users turn their HDRIs. Issue
#21's world-lighting scene.

    ./vpl-render --scene examples/hdri_room.py   # or import and call build(scene)
"""
import math

import bpy
import numpy as np

from scene_parts import add_camera, diffuse_material, node_material, quads_object, set_output, uv_sphere, mesh_object

HDRI_HEIGHT = 256
SUN_ELEVATION = math.radians(35.0)
SUN_AZIMUTH = math.radians(-60.0)       # in the image's own frame, before the Mapping rotation
SUN_RADIUS = math.radians(0.6)
SUN_RADIANCE = 3000.0
MAPPING_ROTATION_Z = math.radians(-40.0)


def hdri_pixels(height=HDRI_HEIGHT):
    """(height, 2 height, 4) float32 RGBA, rows bottom-up as Blender stores images."""
    width = 2 * height
    v = (np.arange(height) + 0.5) / height                    # 0 at the bottom row
    u = (np.arange(width) + 0.5) / width
    theta = (1.0 - v) * math.pi                                # Cycles' equirectangular layout
    phi = (0.5 - u) * 2 * math.pi
    st = np.sin(theta)[:, None]
    d = np.stack([st * np.cos(phi)[None, :], st * np.sin(phi)[None, :], np.cos(theta)[:, None] * np.ones(width)], -1)
    up = d[..., 2:3]
    sky = np.array([0.25, 0.45, 1.0]) * (0.15 + 0.85 * np.clip(up, 0, 1) ** 0.5)
    horizon = np.array([1.0, 0.6, 0.3]) * 0.8 * np.exp(-np.abs(up) / 0.08)
    ground = np.array([0.25, 0.2, 0.15]) * 0.6
    rgb = np.where(up > 0, sky, ground) + horizon
    sun = np.array([math.cos(SUN_ELEVATION) * math.cos(SUN_AZIMUTH), math.cos(SUN_ELEVATION) * math.sin(SUN_AZIMUTH),
                    math.sin(SUN_ELEVATION)])
    rgb = np.where((d @ sun > math.cos(SUN_RADIUS))[..., None], SUN_RADIANCE * np.array([1.0, 0.92, 0.8]), rgb)
    return np.concatenate([rgb, np.ones((height, width, 1))], axis=-1).astype(np.float32)


def hdri_world(scene, strength=1.0):
    """A world of the made HDRI behind Texture Coordinate -> Mapping (rotated about Z)."""
    image = bpy.data.images.new("Made sky", 2 * HDRI_HEIGHT, HDRI_HEIGHT, alpha=False, float_buffer=True)
    image.pixels.foreach_set(hdri_pixels().ravel())
    image.pack()
    world = bpy.data.worlds.new("HDRI")
    tree = world.node_tree
    tree.nodes.clear()
    coords = tree.nodes.new("ShaderNodeTexCoord")
    mapping = tree.nodes.new("ShaderNodeMapping")
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, MAPPING_ROTATION_Z)
    environment = tree.nodes.new("ShaderNodeTexEnvironment")
    environment.image = image
    background = tree.nodes.new("ShaderNodeBackground")
    background.inputs["Strength"].default_value = strength
    output = tree.nodes.new("ShaderNodeOutputWorld")
    tree.links.new(coords.outputs["Generated"], mapping.inputs["Vector"])
    tree.links.new(mapping.outputs["Vector"], environment.inputs["Vector"])
    tree.links.new(environment.outputs["Color"], background.inputs["Color"])
    tree.links.new(background.outputs["Background"], output.inputs["Surface"])
    scene.world = world
    return world


def build(scene):
    """Add the floor, the two walls, the spheres, the HDRI world and the camera to `scene`."""
    floor = diffuse_material("Floor", (0.6, 0.6, 0.6))
    wall = diffuse_material("Walls", (0.75, 0.7, 0.6))
    quads_object(scene, "Floor", [[(-3, -3, 0), (3, -3, 0), (3, 3, 0), (-3, 3, 0)]], floor)
    quads_object(scene, "Walls", [[(-3, 3, 0), (3, 3, 0), (3, 3, 2.5), (-3, 3, 2.5)],      # back, facing -y
                                  [(-3, -3, 0), (-3, 3, 0), (-3, 3, 2.5), (-3, -3, 2.5)]], wall)  # left, facing +x
    for name, center, material in (
            ("Diffuse ball", (-0.8, 0.6, 0.55), diffuse_material("Diffuse ball", (0.8, 0.25, 0.2))),
            ("Glossy ball", (0.7, 0.2, 0.55), node_material("Glossy ball", "ShaderNodeBsdfGlossy",
                                                            Color=(0.9, 0.9, 0.9, 1.0), Roughness=0.3))):
        if material.node_tree.nodes.get("Glossy BSDF"):
            material.node_tree.nodes["Glossy BSDF"].distribution = "GGX"
        verts, faces = [], []
        uv_sphere(center, 0.55, 24, 48, verts, faces)
        mesh_object(scene, name, verts, faces, material)
    hdri_world(scene)
    add_camera(scene, (2.6, -4.2, 2.0), (math.radians(74), 0.0, math.radians(33)), 32.0)
    set_output(scene, 320, 240)
