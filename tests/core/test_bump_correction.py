"""Cycles' Bump Map Correction: bsdf.bump_shadowing and surface.valid_specular_normal
against Cycles' bump_shadowing_term (closure/bsdf.h) and ensure_valid_specular_reflection
(closure/bsdf_util.h) transcribed; a normal-mapped plane under a sun, whose direct light
and VPLs take the shadowing term of the sun's direction; the smooth normals carried by
SurfacePoints."""
from dataclasses import replace
import math

import numpy as np
import pytest

from vpl_engine import Materials, render
from vpl_engine import bsdf, sampling
from vpl_engine.accel import Accel
from vpl_engine.distribute.light_tracing import trace_light_paths
from vpl_engine.lights import LightSampler
from vpl_engine.surface import SurfacePoints, bump_alpha2, interaction, valid_specular_normal

from test_direct import DIRECT, RHO, WHITE, settings
from test_normal_map import SUN_DIR, mapped_plane, shade


def cycles_bump_shadowing_term(smooth, mapped, light, diffuse, correction):
    """Cycles' bump_shadowing_term, line by line, for one closure (is_eval)."""
    if np.array_equal(mapped, smooth):
        return 1.0
    cos_ns_i, cos_ns_n, cos_n_i = np.dot(smooth, light), np.dot(smooth, mapped), np.dot(mapped, light)
    if cos_ns_i * cos_ns_n * cos_n_i < 0.0:
        return 0.0
    if not diffuse or not correction:
        return 1.0
    cos_i, cos_d = abs(cos_ns_i), abs(cos_ns_n)
    if cos_d >= 1.0 or cos_i >= 1.0:
        return 1.0
    if cos_i < 1e-6:
        return 0.0
    bump_alpha2 = min(max(0.125 * (1.0 / cos_d ** 2 - 1.0), 0.0), 1.0)
    lam = 0.5 * (math.sqrt(1.0 + bump_alpha2 * max(1.0 / cos_i ** 2 - 1.0, 0.0)) - 1.0)   # bsdf_lambda GGX
    return 1.0 / (1.0 + lam)


def unit(*v):
    v = np.array(v, np.float64)
    return v / np.linalg.norm(v)


SMOOTH = unit(0, 0, 1)
CASES = [(unit(0.5, 0, 1), unit(1, 0, 1)),         # tilted 27 degrees, light 45 degrees from the zenith
         (unit(0.5, 0, 1), unit(1, 0, 0.364)),     # 70 degrees
         (unit(-1, 0.3, 1), unit(1, 0, 0.1)),      # tilted away, grazing
         (unit(1, 0, 0.2), unit(1, 0, -0.05)),     # light below the smooth surface, above the mapped normal
         (unit(0.2, 0.1, 1), unit(0, 0, 1)),       # light along the smooth normal
         (SMOOTH, unit(1, 0, 0.2))]                # nothing mapped


@pytest.mark.parametrize("correction", [False, True])
def test_bump_shadowing_is_cycles_term(correction):
    mapped = np.array([n for n, _ in CASES])
    light = np.array([w for _, w in CASES])
    smooth = np.broadcast_to(SMOOTH, mapped.shape)
    alpha2 = bump_alpha2(smooth, mapped, np.full(len(mapped), correction))
    lobes, diffuse = bsdf.bump_shadowing(np.sum(smooth * light, axis=1), np.sum(mapped * light, axis=1),
                                         np.sum(smooth * mapped, axis=1), alpha2)
    for k, (n, w) in enumerate(CASES):
        assert lobes[k] == pytest.approx(cycles_bump_shadowing_term(SMOOTH, n, w, False, correction), abs=1e-12)
        assert diffuse[k] == pytest.approx(cycles_bump_shadowing_term(SMOOTH, n, w, True, correction), abs=1e-12)
    # The grazing sun of the Blender tests dims markedly; the sign test zeroes the fourth case.
    if correction:
        assert diffuse[1] < 0.95 and diffuse[2] < 0.9
    assert lobes[3] == 0 and diffuse[5] == 1


def cycles_valid_specular_normal(geo, wo, n):
    """Cycles' ensure_valid_specular_reflection, line by line."""
    reflected = 2 * np.dot(n, wo) * n - wo
    iz = np.dot(wo, geo)
    threshold = min(0.9 * iz, 0.01)
    if np.dot(geo, reflected) >= threshold:
        return n
    x = n - np.dot(n, geo) * geo
    x = x / np.linalg.norm(x)
    ix = np.dot(wo, x)
    a, b, c = ix ** 2 + iz ** 2, 2 * (ix ** 2 + iz ** 2 + iz * threshold), (threshold + iz) ** 2
    root = math.sqrt(max(b * b - 4 * a * c, 0.0))
    nz2 = 0.25 * (b + root) / a if ix < 0 else 0.25 * (b - root) / a
    return math.sqrt(max(1 - nz2, 0.0)) * x + math.sqrt(max(nz2, 0.0)) * geo


def test_valid_specular_normal_is_cycles():
    geo = np.broadcast_to(SMOOTH, (4, 3))
    wo = np.array([unit(-1, 0, 0.5), unit(-1, 0, 0.1), unit(0, 1, 1), unit(1, 0, 1)])
    normal = np.array([unit(1, 0, 1), unit(0.3, 0, 1), unit(0, -1, 1.2), unit(0.1, 0, 1)])
    lifted = valid_specular_normal(geo, wo, normal)
    for k in range(4):
        np.testing.assert_allclose(lifted[k], cycles_valid_specular_normal(geo[k], wo[k], normal[k]), atol=1e-12)
        reflected = 2 * np.dot(lifted[k], wo[k]) * lifted[k] - wo[k]
        assert reflected[2] >= min(0.9 * wo[k, 2], 0.01) - 1e-9
    np.testing.assert_array_equal(lifted[3], normal[3])      # its reflection is above the surface


TILT = np.array([np.sqrt(0.75), 0.0, 0.5])      # 60 degrees towards the sun's side


def corrected_plane():
    scene = mapped_plane(0.5 * TILT + 0.5)
    scene.materials.bump_correction[0] = 1
    return scene


def sun_shadowing():
    return cycles_bump_shadowing_term(SMOOTH, TILT, SUN_DIR, True, True)


def test_direct_light_takes_the_shadowing_term():
    image = render(corrected_plane(), settings(aa_samples=1))[DIRECT][..., 0]
    assert sun_shadowing() < 0.96
    np.testing.assert_allclose(image, shade(TILT) * sun_shadowing(), rtol=1e-4)


def test_vpls_take_the_shadowing_term_of_their_arrival():
    scene = corrected_plane()
    with Accel(scene.vertices, scene.triangles) as accel:
        vpls = trace_light_paths(scene, accel, LightSampler(scene), 256, 256, 1, sampling.rng(0, 0, 0))
    assert len(vpls) > 100
    np.testing.assert_allclose(vpls.params.diffuse, RHO * sun_shadowing(), rtol=1e-5)


def test_materials_default_to_no_correction():
    assert Materials.build([WHITE]).bump_correction.tolist() == [0]


def test_surface_points_keep_the_smooth_normals_through_take_and_concatenate():
    scene = corrected_plane()
    with Accel(scene.vertices, scene.triangles) as accel:
        origins = np.array([[0.2, 0.3, 1.0], [-0.4, 0.1, 1.0]])
        directions = np.broadcast_to([0.0, 0.0, -1.0], (2, 3))
        hits = accel.intersect(origins, directions)
    mapped = interaction(scene, hits, origins, directions)
    np.testing.assert_allclose(mapped.smooth_normal, [[0, 0, 1]] * 2, atol=1e-12)
    np.testing.assert_allclose(mapped.normal, [TILT] * 2, atol=1e-6)
    assert np.all(mapped.bump_alpha2 > 0)
    plain = replace(mapped, smooth_normal=None, bump_alpha2=None)
    assert plain.take([1]).bump() is None and SurfacePoints.concatenate([plain, plain]).bump() is None
    joined = SurfacePoints.concatenate([plain, mapped.take([1])])
    # Points without their smooth normals have nothing mapped: no shadowing.
    np.testing.assert_array_equal(joined.smooth_normal[:2], plain.normal)
    np.testing.assert_array_equal(joined.bump_alpha2, [0, 0, mapped.bump_alpha2[1]])
