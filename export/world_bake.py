"""Worlds the node evaluator does not know, rendered by Cycles into a lat-long map.

The world is written to a temporary .blend and rendered in a separate Blender process
(world_bake_job.py) through an equirectangular panoramic camera, box-filtered, one map
pixel per image pixel. A separate process keeps the user's session untouched (no
render handlers run, no Render Result replaced) and works from a render thread, where
Blender's operators may not be called. Maps are cached on disk by the world's content
key, so a world is baked once per machine. material_bake.py runs its jobs and keeps its
cache the same way (run_job, cached, store).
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


def cache_directory(kind="worlds"):
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "vpl-render", kind)


def _command(job, args):
    binary = bpy.app.binary_path
    # Blender as a Python module has no executable of its own: its Python imports bpy.
    if binary and os.path.basename(binary).lower().startswith("blender"):
        return [binary, "-b", "--factory-startup", "--python", job, "--"] + args
    return [sys.executable, job, "--"] + args


def run_job(job, args, out):
    """Run the Blender script `job` with `args` in a process of its own and load the
    array it saved to `out`; BakeError if it did not."""
    try:
        done = subprocess.run(_command(job, args), capture_output=True, text=True, timeout=BAKE_TIMEOUT)
    except (OSError, subprocess.TimeoutExpired) as error:
        raise BakeError(type(error).__name__) from None
    if done.returncode != 0 or not os.path.isfile(out):
        last = (done.stderr.strip().splitlines() or done.stdout.strip().splitlines() or ["no output"])[-1]
        raise BakeError(f"Cycles exited with {done.returncode}: {last[:200]}")
    try:
        return np.load(out)
    except (OSError, ValueError) as error:
        raise BakeError(f"unreadable result: {error}") from None


def cached(path, shape):
    """The array cached at `path`, or None (absent, unreadable or of another shape)."""
    if os.path.isfile(path):
        try:
            array = np.load(path)
            if array.shape == shape:
                return array
        except (OSError, ValueError):
            pass
    return None


def store(path, array):
    """Cache `array` at `path`, atomically (a concurrent reader sees all or nothing)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    partial = f"{path}.{os.getpid()}.tmp.npy"
    np.save(partial, array)
    os.replace(partial, path)


def write_blend(path, datablocks, what):
    """Write `datablocks` and what they use to the .blend `path`; BakeError if it fails."""
    try:
        bpy.data.libraries.write(path, set(datablocks), path_remap="ABSOLUTE", fake_user=True)
    except (OSError, RuntimeError, TypeError, ValueError, ReferenceError) as error:
        raise BakeError(f"{what} could not be written: {error}") from None


def bake(world, key, width, height):
    """Radiance (height, width, 3) of `world` (an original bpy World) in the core's
    lat-long layout (vpl_engine/environment.py), from the cache or rendered now."""
    path = os.path.join(cache_directory(), f"{key}_{width}x{height}.npy")
    radiance = cached(path, (height, width, 3))
    if radiance is not None:
        return radiance
    with tempfile.TemporaryDirectory(prefix="vpl_world_") as tmp:
        blend = os.path.join(tmp, "world.blend")
        out = os.path.join(tmp, "world.npy")
        write_blend(blend, {world}, "the world")
        radiance = run_job(_JOB, [blend, world.name, out, str(width), str(height), str(BAKE_SAMPLES)], out)
    store(path, radiance)
    return radiance
