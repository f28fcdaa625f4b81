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

The Denoising Data passes are Cycles' denoising features (film/denoising_passes.h), of
the first hit whose albedo is at least a quarter diffuse-like (bsdf.feature_albedos):
camera paths pass mirrors and smooth glass on the way, their feature throughput
multiplied by the specular-like albedo there. Denoising Depth sums that throughput's
mean times each ray's length up to and including that hit; Denoising Normal is its
shading normal in Cycles' camera space (x right, y up, z forward); Denoising Albedo its
diffuse-like albedo times the feature throughput, plus, as Cycles adds them, the
emitters and the world these paths see before it (their radiance times the path and the
feature throughputs). All three are averaged over the samples. Where Cycles would follow
a smooth but not mirror-like GGX lobe (roughness under 0.27) to the next hit, camera
paths here stop: such a surface is the hit.
"""
import numpy as np

from . import bsdf
from .passes import (BY_NAME, DATA_PASSES, DENOISING_ALBEDO, DENOISING_DEPTH, DENOISING_NORMAL, DENOISING_PASSES, DEPTH,
                     EMISSION, ENVIRONMENT, MATERIAL_INDEX, MIST, MIST_FALLOFFS, NORMAL, OBJECT_INDEX, POSITION)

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
        self.wants_features = any(name in names for name in DENOISING_PASSES)
        # The emitters and world the primary rays see, for Denoising Albedo (per seen ray).
        self.albedo_seen = np.zeros((num_pixels, 3)) if DENOISING_ALBEDO in names else None
        # Objects beyond object_pass_index (none from the exporter) have index 0.
        self.object_pass_index = np.zeros(max(len(scene.object_pass_index),
                                              int(scene.triangle_object.max(initial=-1)) + 1))
        self.object_pass_index[:len(scene.object_pass_index)] = scene.object_pass_index

    def record(self, sample, points, prim):
        """Add the primary hits `points` (SurfacePoints, pixel: index in the window) of
        triangles `prim` of AA sample `sample`."""
        pixel, position, buffers = points.pixel, points.position, self.buffers
        if len(pixel) == 0:   # (reshape cannot infer a width from no values)
            return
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
        if self.albedo_seen is not None:
            self.albedo_seen[pixel] += emission + world

    def record_features(self, points, feature_throughput, distance):
        """Cycles' denoising features at the hits `points` (of rays `distance` long) of the
        camera paths still looking for them, whose feature throughputs are (N,3) ->
        (rows that go on looking: specular-like, through a delta lobe; their feature
        throughput after the hit)."""
        go_on, after, albedos = self.feature_step(points, feature_throughput)
        self.add_features(points, feature_throughput, distance, go_on, albedos)
        return go_on, after

    @staticmethod
    def feature_step(points, feature_throughput):
        """record_features' result without the recording -> (go_on, feature throughput
        after the hit, the albedos add_features takes)."""
        diffuse, specular, delta = bsdf.feature_albedos(points.params, points.normal, points.wo)
        weight, nonspecular = np.mean(diffuse + specular, axis=1), np.mean(diffuse, axis=1)
        go_on = (4.0 * nonspecular <= weight) & (weight > 0) & np.any(delta > 0, axis=1)
        return go_on, feature_throughput * specular, (diffuse, weight)

    def add_features(self, points, feature_throughput, distance, go_on, albedos):
        """The recording half of record_features (feature_step's go_on and albedos)."""
        diffuse, weight = albedos
        pixel, buffers = points.pixel, self.buffers
        if DENOISING_DEPTH in buffers:
            buffers[DENOISING_DEPTH][pixel, 0] += np.mean(feature_throughput, axis=1) * distance
        here = ~go_on
        if DENOISING_NORMAL in buffers:
            # Cycles' camera space: Blender's camera frame with z forward. Cycles weighs its
            # closures' normals by their weights: none (0) at an emitter without a BSDF.
            normal = points.normal[here] @ self.camera_from_world[:3, :3].T
            buffers[DENOISING_NORMAL][pixel[here]] += normal * (1.0, 1.0, -1.0) * (weight[here] > 0)[:, None]
        if DENOISING_ALBEDO in buffers:
            buffers[DENOISING_ALBEDO][pixel[here]] += feature_throughput[here] * diffuse[here]

    def record_feature_emission(self, pixel, radiance):
        """Add emission `radiance` (times the path and feature throughputs) that camera
        paths still looking for their denoising features see beyond the primary rays."""
        if DENOISING_ALBEDO in self.buffers:
            self.buffers[DENOISING_ALBEDO][pixel] += radiance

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
            elif name == DENOISING_ALBEDO:
                value = buffer / count + self.albedo_seen / np.maximum(self.seen_count, 1)[:, None]
            elif name in (DENOISING_NORMAL, DENOISING_DEPTH):
                value = buffer / count
            else:
                value = buffer
            out[name] = value.astype(np.float32).reshape(height, width, -1)
        return out
