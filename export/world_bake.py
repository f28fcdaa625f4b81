"""Worlds the node evaluator does not know, rendered by Cycles into a lat-long map.

The world is written to a temporary .blend and rendered in a separate Blender process
(world_bake_job.py) through an equirectangular panoramic camera, box-filtered, one map
pixel per image pixel. A separate process keeps the user's session untouched (no
render handlers run, no Render Result replaced) and works from a render thread, where
Blender's operators may not be called. Maps are cached on disk by the world's content
key, so a world is baked once per machine.
"""
import os
import subprocess
import sys
import tempfile

import bpy
import numpy as np

# Samples per map pixel: the world is all there is, so few are enough to average a pixel.
BAKE_SAMPLES = 16
BAKE_TIMEOUT = 600
_JOB = os.path.join(os.path.dirname(os.path.abspath(__file__)), "world_bake_job.py")


class BakeError(Exception):
    """The bake did not produce a map; str() says why in a few words."""


def cache_directory():
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "vpl-render", "worlds")


def _command(blend, world_name, out, width, height):
    args = [blend, world_name, out, str(width), str(height), str(BAKE_SAMPLES)]
    binary = bpy.app.binary_path
    # Blender as a Python module has no executable of its own: its Python imports bpy.
    if binary and os.path.basename(binary).lower().startswith("blender"):
        return [binary, "-b", "--factory-startup", "--python", _JOB, "--"] + args
    return [sys.executable, _JOB, "--"] + args


def bake(world, key, width, height):
    """Radiance (height, width, 3) of `world` (an original bpy World) in the core's
    lat-long layout (vpl_engine/environment.py), from the cache or rendered now."""
    cached = os.path.join(cache_directory(), f"{key}_{width}x{height}.npy")
    if os.path.isfile(cached):
        try:
            radiance = np.load(cached)
            if radiance.shape == (height, width, 3):
                return radiance
        except (OSError, ValueError):
            pass
    with tempfile.TemporaryDirectory(prefix="vpl_world_") as tmp:
        blend = os.path.join(tmp, "world.blend")
        out = os.path.join(tmp, "world.npy")
        try:
            bpy.data.libraries.write(blend, {world}, path_remap="ABSOLUTE", fake_user=True)
        except (OSError, RuntimeError) as error:
            raise BakeError(f"the world could not be written: {error}") from None
        try:
            done = subprocess.run(_command(blend, world.name, out, width, height), capture_output=True, text=True,
                                  timeout=BAKE_TIMEOUT)
        except (OSError, subprocess.TimeoutExpired) as error:
            raise BakeError(type(error).__name__) from None
        if done.returncode != 0 or not os.path.isfile(out):
            last = (done.stderr.strip().splitlines() or done.stdout.strip().splitlines() or ["no output"])[-1]
            raise BakeError(f"Cycles exited with {done.returncode}: {last[:200]}")
        radiance = np.load(out)
    os.makedirs(cache_directory(), exist_ok=True)
    partial = f"{cached}.{os.getpid()}.tmp.npy"
    np.save(partial, radiance)
    os.replace(partial, cached)
    return radiance
