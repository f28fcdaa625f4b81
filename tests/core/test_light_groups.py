"""Light groups (vpl_engine/light_groups.py): the per-group split of direct light, of the
gather and of the local component sums to the unsplit result; the VPLs keep the group of
their light path's emitter through every distribution; the passes sum to Combined."""
from dataclasses import replace

import numpy as np
import pytest

from vpl_engine import Camera, Lights, Materials, Scene, Settings, render
from vpl_engine.accel import Accel
from vpl_engine.distribute import make_vpls
from vpl_engine.gather import gather
from vpl_engine.lights import LightSampler
from vpl_engine.local import LocalComponent
from vpl_engine.passes import COMBINED, EMISSION, ENVIRONMENT, LIGHT_CATEGORIES, LIGHT_PASSES, light_group_pass
from vpl_engine.pipeline import CameraPaths
from vpl_engine.plan import make_plan

from test_camera import look_at, perspective
from test_direct import quad

SIZE = 12
GROUPS = ["key", "fill", "sky", "panel"]
WHITE = dict(name="white", diffuse=(0.7, 0.7, 0.7), specular_tint=(0, 0, 0))
GLOSSY = dict(name="glossy", diffuse=(0.4, 0.4, 0.4), specular_tint=(1, 1, 1), specular_f0=(0.04,) * 3,
              roughness=0.3)
LAMP = dict(name="lamp", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), emission=(4, 3, 2))
SETTINGS = Settings(auto_samples=False, distribution="LIGHT_TRACING", threads=1, seed=5, aa_samples=2,
                    direct_samples=1, num_vpls=300, vpl_passes=2, max_bounces=3, use_local=True, clamp=0.3,
                    local_per_pixel=1, local_tile_size=4)


def box_scene(sun_group=-1, lights=None, world=(0.05, 0.08, 0.1), lamp=LAMP, groups=GROUPS):
    """An open box (floor, two walls, one glossy) with a point light (key), an area light
    (fill), the world (sky), an emissive panel object (panel) and a sun (`sun_group`)."""
    parts = [(quad((0, 0, 0), (1, 0, 0), (0, 1, 0)), 0, 0),          # floor
             (quad((0, 1, 1), (1, 0, 0), (0, 0, 1)), 0, 0),          # back wall
             (quad((-1, 0, 1), (0, 0, 1), (0, 1, 0)), 1, 1),         # glossy side wall
             (quad((0.6, 0.4, 0.9), (0.15, 0, 0), (0, 0.15, 0)), 2, 2)]   # the panel, facing down
    vertices, triangles, material, objects = [], [], [], []
    for (verts, tris), m, obj in parts:
        triangles += [tuple(len(vertices) + i for i in t) for t in tris]
        vertices += verts
        material += [m] * len(tris)
        objects += [obj] * len(tris)
    if lights is None:
        lights = Lights(point_position=[(0.3, -0.2, 1.2)], point_intensity=[(2, 2, 2)], point_radius=[0.05],
                        point_direction=[(0, 0, -1)], point_cos_half=[-1.0], point_spot_smooth=[0.0],
                        area_center=[(-0.4, 0.2, 1.5)], area_u=[(0.2, 0, 0)], area_v=[(0, 0.2, 0)],
                        area_normal=[(0, 0, -1)], area_radiance=[(3, 3, 4)],
                        sun_direction=[(0.3, -0.5, 0.8)], sun_irradiance=[(1, 0.9, 0.8)], sun_half_angle=[0.02],
                        point_group=[0], area_group=[1], sun_group=[sun_group])
    camera = Camera(look_at((0.2, -2.5, 1.6), (0, 0.2, 0.4)), perspective(SIZE, SIZE, 0.9), SIZE, SIZE)
    return Scene(np.array(vertices, np.float64).reshape(-1, 3), np.array(triangles).reshape(-1, 3),
                 Materials.build([WHITE, GLOSSY, lamp]), lights, camera, triangle_material=material,
                 triangle_object=objects, object_names=["walls", "glossy wall", "panel"],
                 object_light_group=[-1, -1, 3 if groups else -1], light_groups=groups, world_color=world,
                 world_light_group=2 if groups else -1)


@pytest.fixture(scope="module")
def scene():
    return box_scene()


@pytest.fixture(scope="module")
def accel(scene):
    with Accel(scene.vertices, scene.triangles) as accel:
        yield accel


def assert_split_sums(split, whole, rtol):
    """The slots of `split` (N, slots, 3) sum to `whole` (N, 3) within rounding."""
    total = split.sum(axis=1)
    assert np.all(np.isfinite(total))
    np.testing.assert_allclose(total, whole, rtol=rtol, atol=rtol * float(np.abs(whole).max()))


def test_emitters_get_their_groups_slots(scene):
    lights = LightSampler(scene)
    none = len(GROUPS)
    # Point (key), area (fill), sun (none), the panel's two triangles, the world (sky).
    np.testing.assert_array_equal(lights.group_slot, [0, 1, none, 3, 3, 2])
    assert lights.world_slot == 2 and lights.group_slots == len(GROUPS) + 1


def test_direct_light_split_sums_to_the_unsplit_direct_light(scene, accel):
    """Camera paths with direct light (next-event estimation, BSDF samples hitting emitters,
    the emitters and world the camera sees) draw the same numbers split or not."""
    lights = LightSampler(scene)
    paths = CameraPaths(scene, SETTINGS, accel, lights, own_emission=False)
    for sample in range(2):
        _, whole = paths.trace(0, 0, SIZE, 0, SIZE * SIZE, sample, with_direct=True)
        _, split = paths.trace(0, 0, SIZE, 0, SIZE * SIZE, sample, with_direct=True, by_group=True)
        assert split.shape == (SIZE * SIZE, len(GROUPS) + 1, 3)
        assert_split_sums(split, whole, 1e-12)
        # Every emitter lights the box: no slot is empty.
        assert np.all(split.sum(axis=(0, 2)) > 0)


def test_gather_split_sums_to_the_unsplit_gather(scene, accel):
    lights = LightSampler(scene)
    vpls = make_vpls(scene, accel, lights, SETTINGS, 0)
    assert set(np.unique(vpls.group)) == {-1, 0, 1, 2, 3}
    gbuffer, _ = CameraPaths(scene, SETTINGS, accel, lights, False).trace(0, 0, SIZE, 0, SIZE * SIZE, 0, False)
    connections = make_plan(scene, SETTINGS).connections[0]
    whole = gather(accel, vpls, gbuffer, connections, scene.radius, 0)
    split = gather(accel, vpls, gbuffer, connections, scene.radius, 0, groups=len(GROUPS) + 1)
    # float32 sums and GGX factors over the VPLs in another order (blocks cut at the
    # groups' runs): within 1e-4.
    assert_split_sums(split.astype(np.float64), whole, 1e-4)
    # Each slot is the gather of its group's VPLs alone.
    for slot, group in enumerate([0, 1, 2, 3, -1]):
        alone = gather(accel, vpls.take(np.flatnonzero(vpls.group == group)), gbuffer, connections, scene.radius, 0)
        np.testing.assert_allclose(split[:, slot], alone, rtol=1e-4, atol=1e-4 * float(whole.max()))


@pytest.fixture
def small_chunks(monkeypatch):
    """Local VPL pairs in many chunks (each chunk's sums are added per slot)."""
    import vpl_engine.local
    monkeypatch.setattr(vpl_engine.local, "PAIRS_PER_CHUNK", 16)


def test_local_split_sums_to_the_unsplit_local(scene, accel, small_chunks):
    lights = LightSampler(scene)
    settings = replace(SETTINGS, local_clamp=0.0)
    vpl_sets = [make_vpls(scene, accel, lights, settings, k) for k in range(settings.vpl_passes)]
    local = LocalComponent(scene, accel, lights, vpl_sets, settings, make_plan(scene, settings).connections)
    assert local.active and local.compensates is False
    gbuffer, _ = CameraPaths(scene, settings, accel, lights, False).trace(0, 0, SIZE, 0, SIZE * SIZE, 0, False)
    row, col = np.divmod(gbuffer.pixel, SIZE)
    receives = np.ones(len(gbuffer), bool)
    whole = local.shade(gbuffer, col, row, receives, 0)
    split = local.shade(gbuffer, col, row, receives, 0, by_group=True)
    assert whole.max() > 0
    assert_split_sums(split, whole, 1e-5)


def test_local_split_with_compensation_sums_to_the_unsplit_local(scene, accel, small_chunks):
    lights = LightSampler(scene)
    settings = replace(SETTINGS, local_clamp=0.3, max_bounces=3)
    vpl_sets = [make_vpls(scene, accel, lights, settings, k) for k in range(settings.vpl_passes)]
    local = LocalComponent(scene, accel, lights, vpl_sets, settings, make_plan(scene, settings).connections)
    assert local.compensates
    gbuffer, _ = CameraPaths(scene, settings, accel, lights, False).trace(0, 0, SIZE, 0, SIZE * SIZE, 0, False)
    row, col = np.divmod(gbuffer.pixel, SIZE)
    receives = np.ones(len(gbuffer), bool)
    assert_split_sums(local.shade(gbuffer, col, row, receives, 1, by_group=True),
                      local.shade(gbuffer, col, row, receives, 1), 1e-5)


@pytest.mark.parametrize("distribution", ["LIGHT_TRACING", "REJECTION", "METROPOLIS"])
def test_vpls_keep_the_group_of_their_light_paths_emitter(distribution):
    """A red-only light in one group, a blue-only one in none and a green panel in a third,
    in a grey box: a VPL's power keeps its path's colour, so its tag must match it."""
    lights = Lights(point_position=[(0.3, 0.3, 1.0), (-0.3, 0.5, 1.2)], point_intensity=[(3, 0, 0), (0, 0, 3)],
                    point_radius=[0.0, 0.0], point_direction=[(0, 0, -1)] * 2, point_cos_half=[-1.0, -1.0],
                    point_spot_smooth=[0.0, 0.0], point_group=[1, -1])
    scene = box_scene(lights=lights, world=(0, 0, 0), lamp=dict(LAMP, emission=(0, 40, 0)))
    settings = replace(SETTINGS, distribution=distribution, num_vpls=400, vpl_passes=1)
    with Accel(scene.vertices, scene.triangles) as accel:
        vpls = make_vpls(scene, accel, LightSampler(scene), settings, 0, {}, None, {})
    assert len(vpls) > 50
    red, green, blue = (vpls.power > 0).T
    assert np.all(red.astype(int) + green + blue == 1)
    np.testing.assert_array_equal(vpls.group, np.where(red, 1, np.where(green, 3, -1)))
    assert red.sum() > 10 and green.sum() > 10 and blue.sum() > 10


def group_images(out):
    return [out[light_group_pass(group).name][..., :3].astype(np.float64) for group in GROUPS]


@pytest.mark.parametrize("settings", [SETTINGS, replace(SETTINGS, auto_samples=True, noise_threshold=0.5,
                                                        time_limit=0.0, threads=1)],
                         ids=["set", "auto"])
def test_group_passes_and_the_ungrouped_light_sum_to_combined(settings):
    """With the sun in a group of its own every emitter is in one: the passes sum to
    Combined. With the sun in none, the same render (same numbers) has the sun's light in
    Combined and in no group pass: Combined minus the passes is that group's pass."""
    grouped = box_scene(sun_group=4, groups=GROUPS + ["sun"])
    everything = render(grouped, settings)
    passes = group_images(everything) + [everything[light_group_pass("sun").name][..., :3].astype(np.float64)]
    combined = everything[COMBINED][..., :3].astype(np.float64)
    np.testing.assert_allclose(sum(passes), combined, rtol=1e-4, atol=1e-4 * combined.max())
    assert all(p.max() > 0 for p in passes)

    ungrouped = render(box_scene(sun_group=-1), settings)
    rest = ungrouped[COMBINED][..., :3].astype(np.float64) - sum(group_images(ungrouped))
    assert light_group_pass("sun").name not in ungrouped
    np.testing.assert_allclose(rest, passes[-1], rtol=1e-4, atol=1e-4 * combined.max())


def test_no_light_groups_no_group_passes():
    lights = Lights(point_position=[(0.3, -0.2, 1.2)], point_intensity=[(2, 2, 2)], point_radius=[0.05],
                    point_direction=[(0, 0, -1)], point_cos_half=[-1.0], point_spot_smooth=[0.0])
    scene = box_scene(lights=lights, groups=[])
    out = render(scene, replace(SETTINGS, use_local=False, num_vpls=50))
    assert not [name for name in out if str(name).startswith("Combined_")]


def test_group_index_out_of_range_is_a_scene_error():
    from vpl_engine.scene import SceneError
    with pytest.raises(SceneError, match="object_light_group: light group index out of range"):
        camera = Camera(look_at((0, -2, 1), (0, 0, 0)), perspective(4, 4, 0.9), 4, 4)
        Scene(np.array([(0, 0, 0), (1, 0, 0), (0, 1, 0)], float), np.array([(0, 1, 2)]),
              Materials.build([WHITE]), Lights(), camera, object_names=["a"], object_light_group=[2],
              light_groups=["one"])


@pytest.mark.parametrize("settings", [SETTINGS, replace(SETTINGS, auto_samples=True, noise_threshold=0.5,
                                                        time_limit=0.0, threads=1)],
                         ids=["set", "auto"])
def test_light_groups_and_light_passes_at_once(settings):
    """Both splits of the same estimates: the group passes sum to Combined, Cycles' light
    passes recombine to it, and Combined is the one rendered without the light passes."""
    scene = box_scene(sun_group=4, groups=GROUPS + ["sun"])
    out = render(scene, settings, data_passes=LIGHT_PASSES + (EMISSION, ENVIRONMENT)).passes
    combined = out[COMBINED][..., :3].astype(np.float64)
    groups = group_images(out) + [out[light_group_pass("sun").name][..., :3].astype(np.float64)]
    np.testing.assert_allclose(sum(groups), combined, rtol=1e-4, atol=1e-4 * combined.max())
    recombined = out[EMISSION] + out[ENVIRONMENT]
    for category in LIGHT_CATEGORIES:
        recombined = recombined + (out[f"{category} Direct"] + out[f"{category} Indirect"]) * out[f"{category} Color"]
    np.testing.assert_allclose(recombined, combined, rtol=1e-4, atol=1e-4 * combined.max())
    plain = render(scene, settings).passes[COMBINED][..., :3]
    np.testing.assert_allclose(combined, plain, rtol=1e-5, atol=1e-6 * combined.max())
