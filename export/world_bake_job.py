"""Run by world_bake.py in its own Blender process:
<blender> -b --factory-startup --python world_bake_job.py -- BLEND WORLD OUT.npy WIDTH HEIGHT SAMPLES

Renders world WORLD of BLEND with Cycles through an equirectangular panoramic camera and
saves the radiance, rows top-down, as float32 (HEIGHT, WIDTH, 3) to OUT.npy. The camera
is turned so that the image's layout is the core's (vpl_engine/environment.py): column
0 looks along -X, the top row at the zenith.
"""
import math
import os
import sys
import tempfile

import bpy
import numpy as np


def main(blend, world_name, out, width, height, samples):
    bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
    with bpy.data.libraries.load(blend, link=False) as (source, target):
        target.worlds = [world_name]
    scene = bpy.context.scene
    scene.world = target.worlds[0]
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.use_denoising = False
    scene.cycles.seed = 0
    scene.render.resolution_x, scene.render.resolution_y = width, height
    scene.render.resolution_percentage = 100
    scene.render.filter_size = 1.0
    scene.cycles.pixel_filter_type = "BOX"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    camera = bpy.data.cameras.new("bake")
    camera.type = "PANO"
    camera.panorama_type = "EQUIRECTANGULAR"
    rig = bpy.data.objects.new("bake", camera)
    rig.rotation_euler = (math.radians(90.0), 0.0, math.radians(-90.0))
    scene.collection.objects.link(rig)
    scene.camera = rig
    settings = scene.render.image_settings
    settings.file_format = "OPEN_EXR"
    settings.color_depth = "32"
    with tempfile.TemporaryDirectory() as tmp:
        scene.render.filepath = os.path.join(tmp, "world.exr")
        bpy.ops.render.render(write_still=True)
        image = bpy.data.images.load(scene.render.filepath)
        pixels = np.array(image.pixels[:], np.float32).reshape(height, width, image.channels)
    # Blender images are bottom-up.
    np.save(out, np.ascontiguousarray(pixels[::-1, :, :3]))


if __name__ == "__main__":
    argv = sys.argv[sys.argv.index("--") + 1:]
    main(argv[0], argv[1], argv[2], int(argv[3]), int(argv[4]), int(argv[5]))
