"""Cycles' data passes of the primary camera hits (kernel/film/data_passes.h, read.h).

As Cycles: Depth, Position and the two indices are those of AA sample 0 alone (Cycles
overwrites them at sample 0); Normal and Mist are averaged over the pixel's samples,
each sample weighing 1 as the pixel filter is importance-sampled (camera.py). Depth is
the distance along the view axis, 1e10 where sample 0 missed (Cycles stores 0 there
and reads it as 1e10); Mist grows from 0 at mist start to 1 at start + depth with the
falloff exponent, along the ray from the camera position (perspective) or the view
axis (orthographic), and misses count as 1; Normal is the world-space shading normal
towards the camera, Position world space, both 0 for misses. The primary hit is the
first surface, a mirror or glass one included (only transparency, which this engine
does not have, lets Cycles' data passes through).

Emission and Environment are Cycles' light passes of those names: the emitters (surfaces,
lamps visible to the camera, sun disks) and the world that the camera rays see directly,
averaged over the rays VPL Direct takes them from; emission seen in a mirror or through
glass is Cycles' Glossy or Transmission light, in neither (kernel/film/write.h,
film_write_emission_or_background_pass: only paths without a bounce).
"""
import numpy as np

from .passes import (BY_NAME, DATA_PASSES, DEPTH, EMISSION, ENVIRONMENT, MATERIAL_INDEX, MIST, MIST_FALLOFFS, NORMAL,
                     OBJECT_INDEX, POSITION)

# What Cycles' Depth pass reads where sample 0 saw the background.
MISS_DEPTH = 1e10


def check_names(names):
    """The data passes `names` asks for, in the table's order; ValueError for others."""
    unknown = set(names) - set(DATA_PASSES)
    if unknown:
        raise ValueError(f"data passes must be among {DATA_PASSES}, got {sorted(unknown)}")
    return tuple(name for name in DATA_PASSES if name in names)


class DataFilm:
    """Per-pixel buffers of the data passes `names` over a window of `num_pixels`."""

    def __init__(self, scene, names, mist, num_pixels):
        self.scene, self.names, self.mist = scene, names, mist
        camera = scene.camera
        self.camera_from_world = np.linalg.inv(camera.world_from_camera)
        self.camera_position = camera.world_from_camera[:3, 3].astype(np.float64)
        self.buffers = {name: np.zeros((num_pixels, BY_NAME[name].channels)) for name in names}
        self.seen_count = np.zeros(num_pixels)   # rays record_seen() had per pixel
        # Objects beyond object_pass_index (none from the exporter) have index 0.
        self.object_pass_index = np.zeros(max(len(scene.object_pass_index),
                                              int(scene.triangle_object.max(initial=-1)) + 1))
        self.object_pass_index[:len(scene.object_pass_index)] = scene.object_pass_index

    def record(self, sample, points, prim):
        """Add the primary hits `points` (SurfacePoints, pixel: index in the window) of
        triangles `prim` of AA sample `sample`."""
        pixel, position, buffers = points.pixel, points.position, self.buffers
        m = self.camera_from_world
        view_z = -(m[2, 0] * position[:, 0] + m[2, 1] * position[:, 1] + m[2, 2] * position[:, 2] + m[2, 3])
        if sample == 0:
            values = {DEPTH: view_z, POSITION: position,
                      OBJECT_INDEX: self.object_pass_index[self.scene.triangle_object[prim]],
                      MATERIAL_INDEX: self.scene.materials.pass_index[points.material]}
            for name, value in values.items():
                if name in buffers:
                    buffers[name][pixel] = np.reshape(value, (len(pixel), -1))
        if NORMAL in buffers:
            buffers[NORMAL][pixel] += points.normal
        if MIST in buffers:
            mist = self.mist
            distance = np.abs(view_z) if self.scene.camera.orthographic else \
                np.linalg.norm(position - self.camera_position, axis=1)
            inv_depth = 1.0 / mist.depth if mist.depth > 0 else 0.0
            fog = np.clip((distance - mist.start) * inv_depth, 0.0, 1.0) ** MIST_FALLOFFS[mist.falloff]
            # Cycles sums 1 - mist over the hits, so misses read 1.
            buffers[MIST][pixel, 0] += 1.0 - fog

    def record_seen(self, pixel, emission, world):
        """Add what one ray per pixel of `pixel` saw directly: emitters `emission`, world `world`."""
        for name, value in ((EMISSION, emission), (ENVIRONMENT, world)):
            if name in self.buffers:
                self.buffers[name][pixel] += value
        self.seen_count[pixel] += 1

    def images(self, samples_done, height, width):
        """{name: float32 (height, width, channels)} after `samples_done` (per pixel) samples."""
        count = np.maximum(samples_done, 1)[:, None]
        out = {}
        for name, buffer in self.buffers.items():
            if name == DEPTH:
                value = np.where(buffer == 0.0, MISS_DEPTH, buffer)
            elif name == NORMAL:
                value = buffer / count
            elif name == MIST:
                value = np.clip(1.0 - buffer / count, 0.0, 1.0)
            elif name in (EMISSION, ENVIRONMENT):
                value = buffer / np.maximum(self.seen_count, 1)[:, None]
            else:
                value = buffer
            out[name] = value.astype(np.float32).reshape(height, width, -1)
        return out
