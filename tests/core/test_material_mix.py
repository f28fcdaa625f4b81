"""Mix Shaders by factors that vary over the surface (bsdf.params_at): the per-point
merge of two materials is the exporter's constant merge where the factor is constant,
each material exactly where it is 0 or 1, nests, and reads the view where the factor is
a program of it (Fresnel, Layer Weight) through the attributes surface.interaction hands
params_at."""
from dataclasses import fields

import numpy as np
import pytest

from vpl_engine import Lights, Materials, Scene, Texture, bsdf
from vpl_engine.accel import Hits
from vpl_engine.surface import interaction

from test_direct import down_camera, quad

LUM = float(np.dot((0.6, 0.5, 0.4), bsdf.LUMINANCE))
# A textured Principled-like dielectric over a diffuse layer, a coloured Multiscatter
# Glossy and a glass: every group of the merge's rules differs between them.
PLASTIC = dict(name="plastic", diffuse=(0.7, 0.1, 0.1), specular_tint=(1, 1, 1), specular_f0=(0.04,) * 3,
               roughness=0.3, dielectric_f0=(0.04,) * 3, diffuse_scale=1.0, layer_weight=1.0, layer_f0=(0.04,) * 3,
               layer_ior=1.5, layer_multiscatter=1.0, specular_dielectric=(0.96,) * 3, specular_ior=1.5,
               specular_multiscatter=(0.1,) * 3, specular_fss_weight=(0.1,) * 3)
GLOSSY = dict(name="glossy", diffuse=(0, 0, 0), specular_tint=(0.6, 0.5, 0.4), specular_f0=(1, 1, 1), roughness=0.6,
              specular_multiscatter=(0.6, 0.5, 0.4), specular_fss_weight=(0.6, 0.5, 0.4), roughness_weight=LUM,
              ior_weight=0.0, specular_ior_weight=0.0)
GLASS = dict(name="glass", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), transmission=1.0, ior=1.45,
             transmission_tint=(0.9, 0.8, 0.7), multiscatter=1.0, roughness=0.1, specular_ior_weight=0.0,
             specular_fss_weight=(0.0,) * 3)
HALF = Texture("0.5", np.full((1, 1, 1), 0.5, np.float32))
THIRD = Texture("0.3", np.full((1, 1, 1), 0.3, np.float32))
HALVES = Texture("0 | 1", np.array([[[0.0], [1.0]]], np.float32))   # u < 0.5: 0, u > 0.5: 1
LEFT, RIGHT = (0.25, 0.5), (0.75, 0.5)                                  # its texel centres


def mix(name, factor, first, second):
    return dict(name=name, mix_texture=factor, mix_first=first, mix_second=second)


def constant_merge(materials, parts):
    """The exporter's constant merge (export/materials.py Closure) of rows `parts` ({row:
    weight}) of `materials`, as one Materials entry: their lobe sums, one material each
    (floats and (3,) arrays), added by weight."""
    total = None
    for row, weight in parts.items():
        own = {name: getattr(materials, bsdf.MATERIAL_FIELDS.get(name, name))[row].astype(np.float64)
               for name in LOBE_FIELDS}
        sums = bsdf.lobe_sums(own, {key: getattr(materials, name)[row].astype(np.float64)
                                    for key, name in bsdf.MIX_WEIGHTS.items()})
        scaled = {k: weight * v for k, v in sums.items()}
        total = scaled if total is None else {k: total[k] + scaled[k] for k in total}
    merged = bsdf.lobe_fields(total)
    return {bsdf.MATERIAL_FIELDS.get(k, k): tuple(v) if np.ndim(v) else float(v) for k, v in merged.items()}


LOBE_FIELDS = ("diffuse", "spec_tint", "spec_f0", "roughness", "transmission", "transmission_tint", "multiscatter",
               "ior", "layer_weight", "layer_f0", "layer_ior", "layer_multiscatter", "spec_dielectric", "spec_ior",
               "spec_f82", "spec_multiscatter")


def assert_same(p, q, rtol=2e-5, atol=2e-6):
    for f in fields(p):
        np.testing.assert_allclose(getattr(p, f.name), getattr(q, f.name), rtol=rtol, atol=atol, err_msg=f.name)


def test_lobe_fields_and_sums_are_inverse():
    m = Materials.build([PLASTIC, GLOSSY, GLASS])
    for row in range(3):
        own = {name: getattr(m, bsdf.MATERIAL_FIELDS.get(name, name))[row].astype(np.float64) for name in LOBE_FIELDS}
        back = bsdf.lobe_fields(bsdf.lobe_sums(own, {k: getattr(m, n)[row] for k, n in bsdf.MIX_WEIGHTS.items()}))
        for name in LOBE_FIELDS:
            np.testing.assert_allclose(back[name], own[name], rtol=1e-6, err_msg=name)


@pytest.mark.parametrize("first, second", [(0, 1), (0, 2), (1, 2)])
def test_constant_factor_is_the_exporters_constant_merge(first, second):
    rows = [PLASTIC, GLOSSY, GLASS]
    m = Materials.build(rows + [mix("mixed", 0, first, second)], [THIRD])
    merged = Materials.build([dict(constant_merge(m, {first: 0.7, second: 0.3}), name="merged")])
    uv = np.array([LEFT, RIGHT, (0.1, 0.9)])
    assert_same(bsdf.params_at(m, np.full(3, 3), uv), bsdf.params_at(merged, np.zeros(3, int), uv))


def test_constant_merge_by_hand():
    """Plastic 0.7 + Glossy 0.3: diffuse, tints and the glass weight add; f0 is
    tint-weighted, roughness weighted by the lobe weights, the layer by the luminance of
    the diffuse under it, the Multiscatter Fss by the albedo."""
    m = Materials.build([PLASTIC, GLOSSY, mix("mixed", 0, 0, 1)], [THIRD])
    p = bsdf.params_at(m, [2], [LEFT])
    tint = 0.7 + 0.3 * np.array([0.6, 0.5, 0.4])
    np.testing.assert_allclose(p.diffuse[0], 0.7 * np.array([0.7, 0.1, 0.1]), rtol=1e-6)
    np.testing.assert_allclose(p.spec_tint[0], tint, rtol=1e-6)
    np.testing.assert_allclose(p.spec_f0[0], (0.7 * 0.04 + 0.3 * np.array([0.6, 0.5, 0.4])) / tint, rtol=1e-6)
    roughness = (0.7 * 0.3 + 0.3 * LUM * 0.6) / (0.7 + 0.3 * LUM)
    assert p.alpha[0] == pytest.approx(roughness ** 2, rel=1e-5)
    np.testing.assert_allclose(p.spec_dielectric[0], 0.7 * 0.96, rtol=1e-6)
    assert p.spec_ior[0] == pytest.approx(1.5) and p.layer_ior[0] == pytest.approx(1.5)
    assert p.layer_weight[0] == pytest.approx(1.0)   # all the diffuse is under the layer
    fss = np.array([0.6, 0.5, 0.4])
    np.testing.assert_allclose(p.spec_multiscatter[0], (0.7 * 0.1 ** 2 + 0.3 * fss ** 2) / (0.7 * 0.1 + 0.3 * fss),
                               rtol=1e-5)


def test_factor_zero_and_one_give_each_material_exactly():
    """Textured materials too: each is evaluated at the point first."""
    base = Texture("base", np.array([[[0.9, 0.2, 0.1], [0.1, 0.3, 0.9]]], np.float32))
    rough = Texture("rough", np.array([[[0.2], [0.7]]], np.float32))
    plastic = dict(PLASTIC, base_texture=1, roughness_texture=2)
    m = Materials.build([plastic, GLASS, mix("mixed", 0, 0, 1), mix("swapped", 0, 1, 0)], [HALVES, base, rough])
    uv = np.array([LEFT, RIGHT])
    mixed, swapped = bsdf.params_at(m, [2, 2], uv), bsdf.params_at(m, [3, 3], uv)
    assert_same(mixed.take(np.array([0])), bsdf.params_at(m, [0], uv[:1]))
    assert_same(mixed.take(np.array([1])), bsdf.params_at(m, [1], uv[1:]))
    assert_same(swapped.take(np.array([0])), bsdf.params_at(m, [1], uv[:1]))
    assert_same(swapped.take(np.array([1])), bsdf.params_at(m, [0], uv[1:]))


def test_nested_mixes():
    """Mix(0.5, Mix(0.3, plastic, glossy), glass) = 0.35 plastic + 0.15 glossy + 0.5 glass."""
    m = Materials.build([mix("outer", 0, 1, 4), mix("inner", 1, 2, 3), PLASTIC, GLOSSY, GLASS], [HALF, THIRD])
    merged = Materials.build([dict(constant_merge(m, {2: 0.35, 3: 0.15, 4: 0.5}), name="merged")])
    p = bsdf.params_at(m, [0, 0], [LEFT, RIGHT])
    assert_same(p, bsdf.params_at(merged, [0, 0], [LEFT, RIGHT]))


def test_a_mix_whose_rows_do_not_follow_it_is_its_constant_merge():
    m = Materials.build([PLASTIC, mix("backwards", 0, 0, 2), GLASS, mix("itself", 0, 3, 0)], [HALF])
    scene = _plane_scene(m)
    assert list(scene.materials.mix_texture) == [-1, -1, -1, -1]
    assert any("'backwards'" in w and "Mix Shader" in w for w in scene.warnings)
    assert any("'itself'" in w for w in scene.warnings)


class _Program:
    """A node program (export/nodes.py Program stand-in): Layer Weight Facing with
    blend 0.5, 1 - |incoming . shading_normal|, or whether the point is backfacing."""

    def __init__(self, what):
        self.what = what
        self.reads_view = what == "facing"

    def __call__(self, uv, attributes):
        if self.what == "backfacing":
            value = attributes["backfacing"].astype(np.float64)
        else:
            value = 1.0 - np.abs(np.sum(attributes["incoming"] * attributes["shading_normal"], axis=1))
        return np.repeat(value[:, None], 3, axis=1)


def _plane_scene(materials):
    vertices, triangles = quad((0, 0, 0), (1, 0, 0), (0, 1, 0))
    lights = Lights(sun_direction=[(0.0, 0.0, 1.0)], sun_irradiance=[(1.0, 1.0, 1.0)], sun_half_angle=[0.0])
    return Scene(np.array(vertices), np.array(triangles), materials, lights, down_camera(2.0, 2.0, 4),
                 corner_uvs=np.zeros((2, 3, 2), np.float32), triangle_material=[0, 0])


RED = dict(name="red", diffuse=(0.8, 0.0, 0.0), specular_tint=(0, 0, 0))
BLUE = dict(name="blue", diffuse=(0.0, 0.0, 0.8), specular_tint=(0, 0, 0))


def test_view_dependent_factor_reads_the_hits_view():
    """The factor of a program that reads the view is evaluated with each hit's wo and
    its interpolated normal: at cos 1, 0.5 and ~0 from above, and from below (a back
    face: the normal turned to the viewer, backfacing set)."""
    scene = _plane_scene(Materials.build([mix("facing", 0, 1, 2), RED, BLUE, mix("back", 1, 4, 5), RED, BLUE],
                                         [_Program("facing"), _Program("backfacing")]))
    angles = np.radians([0.0, 60.0, 89.0, 180.0 - 60.0])
    directions = -np.stack([np.sin(angles), np.zeros(4), np.cos(angles)], axis=1)   # rays towards the origin
    hits = Hits(np.ones(4, np.float32), np.zeros(4, np.int32), np.full(4, 0.25, np.float32),
                np.full(4, 0.25, np.float32))
    points = interaction(scene, hits, -directions, directions)
    factor = 1.0 - np.abs(np.cos(angles))
    np.testing.assert_allclose(points.params.diffuse[:, 0], 0.8 * (1 - factor), atol=1e-6)
    np.testing.assert_allclose(points.params.diffuse[:, 2], 0.8 * factor, atol=1e-6)
    scene.triangle_material[:] = 3
    back = interaction(scene, hits, -directions, directions).params.diffuse
    np.testing.assert_allclose(back[:, 2], [0, 0, 0, 0.8], atol=1e-6)


def test_materials_without_mixes_take_no_mix_path(monkeypatch):
    m = Materials.build([PLASTIC, GLASS])
    monkeypatch.setattr(bsdf, "_mixed_sums", None)   # would fail if called
    assert not bsdf.has_mixes(m)
    assert len(bsdf.params_at(m, [0, 1], [LEFT, RIGHT])) == 2


def test_at_light_path_vertices_the_diffuse_takes_the_view_average():
    """From the light's side the GGX lobe is blended by the factor at wo (the light's
    angle, its reflection's), the diffuse by the factor's average over the view, which
    keeps its reflected flux Cycles': 2 int (1 - mu) mu dmu = 1/3 for Facing."""
    glossy_blue = dict(BLUE, specular_tint=(0.5, 0.5, 0.5), specular_f0=(1, 1, 1))
    scene = _plane_scene(Materials.build([mix("facing", 0, 1, 2), RED, glossy_blue], [_Program("facing")]))
    angles = np.radians([0.0, 60.0, 85.0])
    directions = -np.stack([np.sin(angles), np.zeros(3), np.cos(angles)], axis=1)
    hits = Hits(np.ones(3, np.float32), np.zeros(3, np.int32), np.full(3, 0.25, np.float32),
                np.full(3, 0.25, np.float32))
    light = interaction(scene, hits, -directions, directions, from_light=True).params
    camera = interaction(scene, hits, -directions, directions).params
    factor = 1.0 - np.cos(angles)
    np.testing.assert_allclose(light.spec_tint[:, 0], 0.5 * factor, atol=1e-6)
    np.testing.assert_allclose(light.diffuse, np.tile([0.8 * 2 / 3, 0.0, 0.8 / 3], (3, 1)), atol=2e-3)
    np.testing.assert_allclose(camera.diffuse[:, 2], 0.8 * factor, atol=1e-6)
    np.testing.assert_allclose(camera.spec_tint, light.spec_tint, atol=1e-6)
