"""Direct light against analytic values, MIS unbiasedness, and determinism of render()."""
import numpy as np
import pytest

from vpl_engine import Camera, Lights, Materials, Scene, Settings, render
from vpl_engine import sampling
from vpl_engine.accel import Accel
from vpl_engine.bsdf import params_at
from vpl_engine.direct import direct_lighting, mis_points
from vpl_engine.lights import EmitterHit, LightSampler
from vpl_engine.surface import SurfacePoints, ray_offset

from test_camera import look_at, look_down, orthographic, perspective

RHO = 0.5
WHITE = dict(name="white", diffuse=(RHO, RHO, RHO), specular_tint=(0, 0, 0))
DIRECT = "VPL Direct"


def quad(center, u, v):
    """Two triangles of the parallelogram center +- u +- v, normal along u x v."""
    c, u, v = (np.asarray(x, np.float64) for x in (center, u, v))
    return [c - u - v, c + u - v, c + u + v, c - u + v], [(0, 1, 2), (0, 2, 3)]


def make_scene(camera, quads, materials=(WHITE,), lights=None, world=None):
    vertices, triangles, material = [], [], []
    for q, m in quads:
        verts, tris = q
        triangles += [tuple(len(vertices) + i for i in t) for t in tris]
        vertices += verts
        material += [m] * len(tris)
    return Scene(np.array(vertices).reshape(-1, 3), np.array(triangles).reshape(-1, 3), Materials.build(list(materials)),
                 lights or Lights(), camera, triangle_material=material, world_color=world)


def floor(size=100.0, material=0):
    return quad((0, 0, 0), (size, 0, 0), (0, size, 0)), material


def down_camera(height, size, pixels):
    return Camera(look_down(height), orthographic(pixels, pixels, size, 0.01, 100), pixels, pixels,
                  orthographic=True, clip_start=0.01, clip_end=100)


def floor_reference(size, pixels, radiance_at, sub=8):
    """Pixel-footprint (box filter) average of radiance_at(x, y) for down_camera's view."""
    offsets = (np.arange(sub) + 0.5) / sub
    px = (np.arange(pixels)[:, None] + offsets[None, :]).reshape(-1)
    coords = (px / pixels - 0.5) * size
    x, y = np.meshgrid(coords, -coords, indexing="xy")
    value = radiance_at(x, y)
    return value.reshape(pixels, sub, pixels, sub).mean(axis=(1, 3))


def point_light(position, intensity, radius=0.0, direction=(0, 0, -1), cos_half=-1.0, smooth=0.0):
    return Lights(point_position=[position], point_intensity=[intensity], point_radius=[radius],
                  point_direction=[direction], point_cos_half=[cos_half], point_spot_smooth=[smooth])


def settings(**kw):
    return Settings(auto_samples=False, **dict(dict(distribution="LIGHT_TRACING", use_local=False, max_bounces=0, threads=1, aa_samples=4, direct_samples=1), **kw))


@pytest.mark.parametrize("radius", [0.0, 0.3])
def test_point_and_sphere_light_on_diffuse_plane(radius):
    h, intensity, size, px = 2.0, 10.0, 2.0, 32
    scene = make_scene(down_camera(1.0, size, px), [floor()], lights=point_light((0, 0, h), (intensity,) * 3, radius))
    image = render(scene, settings(aa_samples=64))[DIRECT]
    # A uniform sphere fully above the horizon gives exactly the irradiance of a point.
    ref = floor_reference(size, px, lambda x, y: RHO / np.pi * intensity * h / (x * x + y * y + h * h) ** 1.5)
    # The sphere's cone samples vary in cosine: noisy pixels, exact mean.
    np.testing.assert_allclose(image[..., 0], ref, rtol=0.01 if radius == 0 else 0.06)
    assert image[..., 0].sum() == pytest.approx(ref.sum(), rel=2e-3)
    np.testing.assert_array_equal(image[..., 0], image[..., 2])


def test_spot_light_falloff():
    h, intensity, size, px = 2.0, 10.0, 3.0, 32
    cos_half, blend = np.cos(np.radians(30)), 0.3
    smooth = 1 / ((1 - cos_half) * blend)
    scene = make_scene(down_camera(1.0, size, px), [floor()],
                       lights=point_light((0, 0, h), (intensity,) * 3, cos_half=cos_half, smooth=smooth))
    image = render(scene, settings(aa_samples=16))[DIRECT]

    def radiance(x, y):
        d2 = x * x + y * y + h * h
        cos = h / np.sqrt(d2)
        t = np.clip((cos - cos_half) * smooth, 0, 1)
        return RHO / np.pi * intensity * t * t * (3 - 2 * t) * cos / d2
    ref = floor_reference(size, px, radiance)
    assert ref.max() > 0 and ref.min() == 0
    # Pixels on the steep edge carry jitter noise; the sum is exact.
    np.testing.assert_allclose(image[..., 0], ref, atol=0.1 * ref.max())
    assert image[..., 0].sum() == pytest.approx(ref.sum(), rel=3e-3)


@pytest.mark.parametrize("half_angle", [0.0, 0.05])
def test_sun_on_diffuse_plane(half_angle):
    irradiance, direction = 3.0, np.array([0.3, 0.0, 1.0]) / np.hypot(0.3, 1.0)
    lights = Lights(sun_direction=[direction], sun_irradiance=[(irradiance,) * 3], sun_half_angle=[half_angle])
    scene = make_scene(down_camera(1.0, 2.0, 16), [floor()], lights=lights)
    image = render(scene, settings())[DIRECT]
    # A finite disk of radiance E / (2 pi (1 - cos)) gives E (1 + cos) / 2 when facing.
    expected = RHO / np.pi * irradiance * direction[2] * (1 + np.cos(half_angle)) / 2
    if half_angle == 0:
        np.testing.assert_allclose(image[..., :3], expected, rtol=1e-5)
    else:   # the cosine varies over the disk: noisy pixels, exact mean
        np.testing.assert_allclose(image[..., :3], expected, rtol=0.03)
        assert image[..., 0].mean() == pytest.approx(expected, rel=2e-3)


def test_world_colour_on_diffuse_plane_and_seen_directly():
    world = np.array([0.2, 0.5, 1.0])
    scene = make_scene(down_camera(1.0, 2.0, 32), [floor()], world=world)
    image = render(scene, settings(direct_samples=4))[DIRECT]
    np.testing.assert_allclose(image[..., :3].mean(axis=(0, 1)), RHO * world, rtol=0.01)
    up = Camera(look_at((0, 0, 1), (0, 0, 5), up=(0, 1, 0)), perspective(8, 8, 1.0), 8, 8)
    sky = render(make_scene(up, [floor()], world=world), settings())[DIRECT]
    np.testing.assert_array_equal(sky[..., :3], np.broadcast_to(world.astype(np.float32), (8, 8, 3)))
    np.testing.assert_array_equal(sky[..., 3], 1.0)


def test_small_distant_area_light_is_a_point():
    h, half, radiance, size, px = 5.0, 0.05, 1000.0, 2.0, 16
    lights = Lights(area_center=[(0, 0, h)], area_u=[(half, 0, 0)], area_v=[(0, half, 0)], area_normal=[(0, 0, -1)],
                    area_ellipse=[False], area_radiance=[(radiance,) * 3])
    scene = make_scene(down_camera(1.0, size, px), [floor()], lights=lights)
    image = render(scene, settings(aa_samples=32))[DIRECT]   # enough jitter for the 2% per-pixel gradient
    intensity = radiance * (2 * half) ** 2   # on axis; times cos_l off axis
    ref = floor_reference(size, px, lambda x, y: RHO / np.pi * intensity * h * h / (x * x + y * y + h * h) ** 2)
    np.testing.assert_allclose(image[..., 0], ref, rtol=0.01)


def _corner_form_factor(x, y):
    """Differential area to a parallel rectangle x by y (in units of the distance), the
    normal through a corner (Howell's catalogue)."""
    a, b = np.sqrt(1 + x * x), np.sqrt(1 + y * y)
    return (x / a * np.arctan(y / a) + y / b * np.arctan(x / b)) / (2 * np.pi)


@pytest.mark.parametrize("emitter", ["rectangle", "disk", "emissive mesh"])
def test_large_area_light_form_factor(emitter):
    h, half, radiance = 1.0, 1.0, 2.0
    camera = down_camera(0.5, 0.01, 16)   # a tiny footprint below the light's centre
    quads, materials, lights = [floor()], [WHITE], None
    if emitter == "emissive mesh":
        # Winding makes it face up (away from the floor): emission is two-sided.
        quads.append((quad((0, 0, h), (half, 0, 0), (0, half, 0)), 1))
        materials.append(dict(name="lamp", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), emission=(radiance,) * 3))
        form_factor = 4 * _corner_form_factor(half / h, half / h)
    else:
        lights = Lights(area_center=[(0, 0, h)], area_u=[(half, 0, 0)], area_v=[(0, half, 0)], area_normal=[(0, 0, -1)],
                        area_ellipse=[emitter == "disk"], area_radiance=[(radiance,) * 3])
        form_factor = half * half / (half * half + h * h) if emitter == "disk" else 4 * _corner_form_factor(half / h, half / h)
    scene = make_scene(camera, quads, materials, lights)
    image = render(scene, settings(aa_samples=8, direct_samples=8))[DIRECT]
    assert image[..., 0].mean() == pytest.approx(RHO * radiance * form_factor, rel=0.01)


def test_emissive_triangles_seen_directly_from_both_sides():
    emission = (2.0, 3.0, 4.0)
    materials = [dict(name="lamp", diffuse=(0.5, 0.5, 0.5), emission=emission)]
    panel = (quad((0, 0, 0), (10, 0, 0), (0, 10, 0)), 0)
    for eye in ((0, 0, 1), (0, 0, -1)):
        camera = Camera(look_at(eye, (0, 0, 0), up=(0, 1, 0)), perspective(8, 8, 1.0), 8, 8)
        image = render(make_scene(camera, [panel], materials), settings())[DIRECT]
        np.testing.assert_allclose(image[..., :3], np.broadcast_to(emission, (8, 8, 3)), rtol=1e-6)


def test_mirror_shows_the_reflected_emitter():
    emission = 5.0
    materials = [dict(name="mirror", diffuse=(0, 0, 0), specular_tint=(1, 1, 1), specular_f0=(0.8, 0.8, 0.8),
                      roughness=0.0),
                 dict(name="lamp", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), emission=(emission,) * 3)]
    # Camera looks down at 45 degrees onto a mirror floor; a vertical emitter wall beyond.
    camera = Camera(look_at((0, -2, 2), (0, 0, 0)), perspective(8, 8, 0.2), 8, 8)
    quads = [(quad((0, 0, 0), (5, 0, 0), (0, 5, 0)), 0), (quad((0, 4, 0), (50, 0, 0), (0, 0, 50)), 1)]
    image = render(make_scene(camera, quads, materials), settings())[DIRECT]
    f = 0.8 + 0.2 * (1 - np.cos(np.pi / 4)) ** 5   # Schlick at the centre; +-0.1 rad across the view
    np.testing.assert_allclose(image[..., :3], emission * np.float32(f), rtol=2e-3)


def _technique_estimates(material, seed=7):
    """{strategy: (mean, standard error) per point} of direct light at 12 points of a
    plane of `material` under an area light, 4000 samples each, and the points."""
    lights = Lights(area_center=[(0.3, 0.0, 1.0)], area_u=[(0.4, 0, 0)], area_v=[(0, 0.3, 0)], area_normal=[(0, 0, -1)],
                    area_ellipse=[False], area_radiance=[(4.0, 4.0, 4.0)])
    scene = make_scene(down_camera(1.0, 1.0, 4), [floor()], [material], lights)
    rng = np.random.default_rng(seed)
    n_points, reps = 12, 4000
    xy = rng.uniform(-0.6, 0.6, (n_points, 2))
    position = np.repeat(np.c_[xy, np.zeros(n_points)], reps, axis=0)
    eye = np.array([-1.0, 0.2, 1.0])
    wo = eye - position
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    up = np.broadcast_to([0.0, 0.0, 1.0], position.shape)
    n = len(position)
    points = SurfacePoints(position, up, up, wo, params_at(scene.materials, np.zeros(n, np.int32), np.zeros((n, 2))),
                           np.zeros(n, np.int32), np.full(n, -1, np.int64), np.ones((n, 3)))
    light_sampler = LightSampler(scene)
    estimates = {}
    with Accel(scene.vertices, scene.triangles) as accel:
        for strategy in ("mis", "light", "bsdf"):
            u = rng.random((6, n))
            value = direct_lighting(accel, light_sampler, points, lambda dim: u[dim], 1, ray_offset(scene.radius), strategy)
            per_point = value[:, 0].reshape(n_points, reps)
            estimates[strategy] = (per_point.mean(axis=1), per_point.std(axis=1) / np.sqrt(reps))
    return estimates, points


def test_mis_light_and_bsdf_sampling_agree_in_expectation():
    """A glossy plane under an area light: each technique alone and their MIS mix are
    unbiased estimators of the same radiance (checked per point with standard errors)."""
    glossy = dict(name="glossy", diffuse=(0.1, 0.1, 0.1), specular_tint=(1, 1, 1), specular_f0=(0.5, 0.5, 0.5),
                  roughness=0.3)
    estimates, points = _technique_estimates(glossy)
    assert np.all(mis_points(points))
    mean_mis, se_mis = estimates["mis"]
    assert np.all(mean_mis > 0.02)
    for other in ("light", "bsdf"):
        mean, se = estimates[other]
        z = (mean - mean_mis) / np.sqrt(se ** 2 + se_mis ** 2)
        assert np.all(np.abs(z) < 4.5), f"{other}: z = {z}"
    # MIS should not be noisier than the worse technique.
    assert np.all(se_mis <= np.maximum(estimates["light"][1], estimates["bsdf"][1]) * 1.05)


@pytest.mark.parametrize("material", [WHITE, dict(name="rough plastic", diffuse=(0.5, 0.4, 0.3), specular_tint=(1, 1, 1),
                                                  specular_f0=(0.04,) * 3, roughness=0.6)], ids=["diffuse", "rough"])
def test_broad_lobes_take_the_light_sample_alone(material):
    """Points whose lobe peaks under MIS_PEAK skip the BSDF sample: there the "mis"
    estimate is the light sample's alone, and BSDF sampling agrees with it in expectation."""
    estimates, points = _technique_estimates(material, seed=8)
    assert not np.any(mis_points(points))
    mean_light, se_light = estimates["light"]
    mean_mis, se_mis = estimates["mis"]
    assert np.all(mean_mis > 0.02)
    assert se_mis == pytest.approx(se_light, rel=0.1)
    mean, se = estimates["bsdf"]
    z = (mean - mean_mis) / np.sqrt(se ** 2 + se_mis ** 2)
    assert np.all(np.abs(z) < 4.5), f"bsdf: z = {z}"


def _busy_scene(width, height, window=None):
    """Floor, glossy box faces, a mirror and a glass pane, all kinds of lights."""
    materials = [WHITE,
                 dict(name="red glossy", diffuse=(0.5, 0.1, 0.1), specular_tint=(1, 1, 1), specular_f0=(0.04,) * 3,
                      roughness=0.3),
                 dict(name="mirror", diffuse=(0, 0, 0), specular_f0=(0.9, 0.9, 0.9), roughness=0.0),
                 dict(name="glass", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), transmission=1.0, ior=1.5, roughness=0.0),
                 dict(name="lamp", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), emission=(3, 2, 1))]
    quads = [(quad((0, 0, 0), (3, 0, 0), (0, 3, 0)), 0),
             (quad((0.5, 0.5, 0.4), (0.4, 0, 0), (0, 0.3, 0.1)), 1),
             (quad((-0.8, 0.3, 0.5), (0, 0.5, 0), (0, 0, 0.5)), 2),
             (quad((0.2, -0.6, 0.3), (0.4, 0, 0), (0, 0.1, 0.3)), 3),
             (quad((-0.5, -0.5, 1.5), (0.2, 0, 0), (0, 0.2, 0)), 4)]
    lights = Lights(point_position=[(1, -1, 2), (-1, 1, 1.5)], point_intensity=[(5, 5, 5), (2, 3, 4)],
                    point_radius=[0.0, 0.2], point_direction=[(0, 0, -1), (0.3, -0.3, -1)],
                    point_cos_half=[-1.0, 0.8], point_spot_smooth=[0.0, 10.0],
                    area_center=[(0, 1, 2)], area_u=[(0.5, 0, 0)], area_v=[(0, 0.3, 0)], area_normal=[(0, 0, -1)],
                    area_ellipse=[True], area_radiance=[(4, 4, 4)],
                    sun_direction=[(0.2, 0.3, 0.93)], sun_irradiance=[(1, 1, 1)], sun_half_angle=[0.01])
    camera = Camera(look_at((0.5, -3, 2.5), (0, 0, 0.3)), perspective(width, height, 0.9), width, height,
                    window=window)
    return make_scene(camera, quads, materials, lights, world=(0.05, 0.1, 0.2))


def test_same_seed_bit_identical_and_seed_changes_noise():
    kw = dict(aa_samples=2, direct_samples=2, seed=3)
    a = render(_busy_scene(24, 20), settings(**kw))
    b = render(_busy_scene(24, 20), settings(**kw))
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])
        assert a[name].dtype == np.float32 and a[name].shape == (20, 24, 4)
    np.testing.assert_array_equal(a["Combined"][..., :3],
                                  a["VPL Direct"][..., :3] + a["VPL Global"][..., :3] + a["VPL Local"][..., :3])
    c = render(_busy_scene(24, 20), settings(**dict(kw, seed=4)))
    assert not np.array_equal(a["Combined"], c["Combined"])
    assert np.all(np.isfinite(a["Combined"])) and a["VPL Direct"][..., :3].mean() > 0


def test_border_window_equals_region_of_full_frame():
    kw = settings(aa_samples=2, direct_samples=2, seed=11)
    full = render(_busy_scene(40, 30), kw)
    window = (7, 5, 29, 23)
    part = render(_busy_scene(40, 30, window), kw)
    for name in full:
        np.testing.assert_array_equal(part[name], full[name][5:23, 7:29])


def test_one_and_two_threads_identical():
    # 96 x 96 camera rays exceed two of accel's per-thread batches.
    one = render(_busy_scene(96, 96), settings(aa_samples=1, threads=1))
    two = render(_busy_scene(96, 96), settings(aa_samples=1, threads=2))
    for name in one:
        np.testing.assert_array_equal(one[name], two[name])


def test_stages_in_pieces_identical_on_one_and_two_threads(monkeypatch):
    # Pieces of at most 8 pixels / points: the tiny image's emission, camera paths (direct,
    # local), gathers and the local VPLs' direct light each run in many, with every data
    # and light pass recorded.
    from vpl_engine import gather
    from vpl_engine.passes import DATA_PASSES
    monkeypatch.setattr(gather, "PIECE_SIZE", 8)
    monkeypatch.setattr(gather, "MIN_PIECE_SIZE", 1)
    kw = dict(aa_samples=2, emission_samples=3, max_bounces=2, num_vpls=64, vpl_passes=2, use_local=True,
              local_per_pixel=1, seed=4)
    one, two = (render(_busy_scene(24, 20), settings(threads=threads, **kw), data_passes=DATA_PASSES)
                for threads in (1, 2))
    assert one.report.stages_run == ("emission", "direct", "global", "local")
    for name in one:
        np.testing.assert_array_equal(one[name], two[name], err_msg=name)


def test_progress_partials_and_cancel():
    calls = []
    report = render(_busy_scene(16, 12), settings(aa_samples=3),
                    progress=lambda f, text, partial: calls.append((f, partial))).report
    fractions = [f for f, _ in calls]
    assert fractions == sorted(fractions) and fractions[-1] == pytest.approx(1.0)
    partials = [p for _, p in calls if p is not None]
    assert len(partials) == 3 and all(p["Combined"].shape == (12, 16, 4) for p in partials)
    assert report.stage == "done" and report.rays > 16 * 12 * 3
    assert report.stages_run == ("emission", "direct")
    # Cancelled before anything: a valid (black) image comes back at once.
    out = render(_busy_scene(16, 12), settings(aa_samples=3), cancel=lambda: True)
    assert all(np.all(v[..., :3] == 0) for v in out.values())


def test_samples_are_keyed_by_full_frame_pixel():
    """pixel_rng depends on the pixel index only, so windows see the full frame's numbers."""
    draw = sampling.pixel_rng(5, sampling.STREAM_CAMERA, np.arange(100), 0)
    part = sampling.pixel_rng(5, sampling.STREAM_CAMERA, np.arange(40, 60), 0)
    np.testing.assert_array_equal(draw(1)[40:60], part(1))


def _all_emitters_scene(world=(0, 0, 0)):
    materials = [WHITE, dict(name="lamp", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), emission=(1.0, 2.0, 3.0))]
    lights = Lights(point_position=[(1, 0, 2)], point_intensity=[(3, 3, 3)], point_radius=[0.25],
                    point_direction=[(0, 0, -1)], point_cos_half=[-1.0], point_spot_smooth=[0.0],
                    area_center=[(-1, 0, 2), (0, 1.5, 1)], area_u=[(0.5, 0, 0), (0.3, 0, 0)],
                    area_v=[(0, 0.3, 0), (0, 0, 0.2)], area_normal=[(0, 0, -1), (0, -1, 0)],
                    area_ellipse=[False, True], area_radiance=[(2, 2, 2), (5, 4, 3)],
                    sun_direction=[(0, 0.6, 0.8)], sun_irradiance=[(2, 2, 2)], sun_half_angle=[0.1])
    quads = [(quad((0, 0, 0), (0.5, 0, 0), (0, 0.5, 0)), 0), (quad((0, -1.5, 1.5), (0.3, 0, 0), (0, 0.2, 0.2)), 1)]
    return make_scene(down_camera(1.0, 1.0, 4), quads, materials, lights, world=world)


@pytest.mark.parametrize("world", [(0, 0, 0), (0.3, 0.2, 0.1)])
def test_light_pdf_and_emission_agree_with_sample_direct(world):
    """For every non-delta emitter: pdf_direct reproduces sample_direct's pdf, and a ray
    along the sampled direction finds the sampled radiance (what MIS relies on)."""
    scene = _all_emitters_scene(world)
    sampler = LightSampler(scene)
    rng = np.random.default_rng(9)
    n = 20000
    position = np.c_[rng.uniform(-0.4, 0.4, (n, 2)), np.zeros(n)]
    normal = np.broadcast_to([0.0, 0.0, 1.0], (n, 3))
    ls = sampler.sample_direct(position, normal, rng.random((n, 3)))
    ok = ~ls.delta & (ls.pdf_w > 0)
    assert ok.mean() > 0.9
    with Accel(scene.vertices, scene.triangles) as accel:
        eps = ray_offset(scene.radius)
        origins = position + normal * eps
        hits = accel.intersect(origins, ls.wi)
        found = sampler.emitted(origins, ls.wi, hits)
        # With the BSDF pdf set equal to the light pdf, the power heuristic gives 1/2
        # exactly when pdf_direct reproduces sample_direct's pdf.
        weighted = sampler.emitted(origins, ls.wi, hits, mis_pdf=ls.pdf_w, mis_normal=normal)
    le = ls.radiance_over_pdf * ls.pdf_w[:, None]
    # Transparent lights: the ray collects every emitter it passes, at least the sampled
    # one (but for a few rays grazing a sphere light's silhouette).
    unoccluded = ok & ~((hits.prim >= 0) & (hits.t < ls.distance - 2 * eps))
    missed = ~np.all(found >= le * (1 - 1e-4) - 1e-6, axis=1) & unoccluded
    assert missed.sum() < 1e-3 * unoccluded.sum()
    alone = np.isclose(found, le, rtol=1e-4).all(axis=1) & unoccluded
    # (With a world colour most rays also collect the background.)
    assert alone.sum() > (0.7 if max(world) == 0 else 0.2) * unoccluded.sum()
    # rtol: the rays start eps above the points the pdfs were sampled for.
    np.testing.assert_allclose(weighted[alone], 0.5 * le[alone], rtol=1e-3)


def test_sample_emission_carries_the_total_flux():
    for world in [(0, 0, 0), (0.3, 0.2, 0.1)]:
        scene = _all_emitters_scene(world)
        sampler = LightSampler(scene)
        n = 400_000
        es = sampler.sample_emission(np.random.default_rng(10).random((n, 6)))
        np.testing.assert_allclose(es.weight.mean(axis=0), sampler.total_power, rtol=0.01)
        np.testing.assert_allclose(np.linalg.norm(es.direction, axis=1), 1, atol=1e-9)
        # Surface emitters send light to their emitting side.
        surface = np.any(es.normal != 0, axis=1)
        assert np.all(np.sum(es.direction[surface] * es.normal[surface], axis=1) >= -1e-9)
    # Flux of the emitters by Cycles' units: area pi L A, two-sided mesh 2 pi L A, point 4 pi I.
    expected = (np.pi * 2 * 1.0 * 0.6 + np.pi * np.array([5, 4, 3]) * np.pi * 0.3 * 0.2
                + 4 * np.pi * 3 + 2 * np.pi * np.array([1, 2, 3]) * (0.6 * np.hypot(0.4, 0.4))
                + np.pi * scene.radius ** 2 * 2 + 4 * np.pi ** 2 * scene.radius ** 2 * np.array([0.3, 0.2, 0.1]))
    np.testing.assert_allclose(sampler.total_power, expected, rtol=1e-5)


@pytest.fixture
def fake_global(monkeypatch):
    """Stand-ins for the global component: VPL set k is a list of k+1 items, gather
    returns (k+1)/10 at every G-buffer point and records the points it saw. The stand-in
    sets have no surfaces to continue camera paths to: no delta chains (and glossy_route
    0 in the tests: no routed lobes)."""
    from vpl_engine import distribute, glossy_paths, gather as gather_module
    seen = []

    class FakeSet(list):
        nbytes = 0      # what a session counts of the sets it keeps

    def make_vpls(scene, accel, light_sampler, settings, pass_index, stats=None, cancel=None, cache=None):
        return FakeSet(range(pass_index + 1))

    def gather(accel, vpl_set, gbuffer, settings, scene_radius, pass_index, cancel, **options):
        seen.append((pass_index, gbuffer.position.copy()))
        return np.full((len(gbuffer), 3), (pass_index + 1) / 10, np.float32)
    monkeypatch.setattr(distribute, "make_vpls", make_vpls, raising=False)
    monkeypatch.setattr(gather_module, "gather", gather)
    monkeypatch.setattr(glossy_paths, "scene_has_delta", lambda scene: False)
    return seen


def test_global_stage_sums_passes_and_recomputes_gbuffers_identically(fake_global, monkeypatch):
    import vpl_engine.resources as resources
    kw = settings(max_bounces=2, num_vpls=10, vpl_passes=3, aa_samples=2, glossy_route=0.0)
    cached = render(_busy_scene(20, 16), kw)
    # Glass and mirror points are delta (not shaded); every other hit is, with its throughput.
    assert cached.report.vpls_total == cached.report.vpls_done == 1 + 2 + 3 and cached.report.stage == "done"
    expected_per_point = (0.1 + 0.2 + 0.3)
    glob = cached["VPL Global"][..., :3]
    assert glob.max() <= expected_per_point * 1.0001 and glob.max() > 0.5 * expected_per_point
    np.testing.assert_array_equal(cached["Combined"][..., :3], cached["VPL Direct"][..., :3] + glob)
    first_run = [p for _, p in fake_global]
    fake_global.clear()
    monkeypatch.setattr(resources, "BYTES_PER_GBUFFER_POINT", 1 << 40)   # no room: recompute G-buffers
    recomputed = render(_busy_scene(20, 16), kw)
    for name in cached:
        np.testing.assert_array_equal(cached[name], recomputed[name])
    for a, (_, b) in zip(first_run, fake_global):
        np.testing.assert_array_equal(a, b)


def test_cancel_during_global_stage_keeps_whole_passes(fake_global):
    kw = settings(max_bounces=2, num_vpls=10, vpl_passes=3, aa_samples=2, glossy_route=0.0)
    full = render(_busy_scene(20, 16), kw)
    # Cancel as soon as pass 1 has started gathering: only pass 0 counts, scaled by 3.
    stop = lambda: any(k == 1 for k, _ in fake_global)
    fake_global.clear()
    part = render(_busy_scene(20, 16), kw, cancel=stop)
    assert part.report.stage == "cancelled"
    np.testing.assert_array_equal(part["VPL Direct"], full["VPL Direct"])
    np.testing.assert_allclose(part["VPL Global"][..., :3], full["VPL Global"][..., :3] * (3 * 0.1 / 0.6), rtol=1e-5)


def _polygon_irradiance(x, normal, corners, radiance):
    """Lambert's exact irradiance at x from a uniform Lambertian polygon wholly above x's
    horizon: (L / 2) |sum_i theta_i n . unit(r_i x r_i+1)|, r_i = corner_i - x."""
    r = [np.asarray(c, np.float64) - x for c in corners]
    total = 0.0
    for a, b in zip(r, r[1:] + r[:1]):
        cross = np.cross(a, b)
        theta = np.arctan2(np.linalg.norm(cross), np.dot(a, b))
        total += theta * np.dot(normal, cross) / np.linalg.norm(cross)
    return radiance * abs(total) / 2


@pytest.mark.parametrize("spot", ["centre", "edge", "rim", "far"])
def test_emissive_triangles_near_their_plane_are_sampled_by_solid_angle(spot):
    """A receiver 1 cm from a big emissive quad (a Cornell box's ceiling above its lamp):
    the light samples' irradiance estimate matches Lambert's polygon formula, with little
    noise per sample where area sampling's 1/d^2 makes the ceiling around a lamp noisy."""
    corners, triangles = quad((0, 0, 0), (0.5, 0, 0), (0, 0.5, 0))
    scene = make_scene(down_camera(1.0, 1.0, 4), [((corners, triangles), 1)],
                       [WHITE, dict(name="lamp", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), emission=(1.0,) * 3)])
    x = {"centre": (0.0, 0.0, 0.01), "edge": (0.49, 0.2, 0.01), "rim": (0.52, 0.1, 0.01), "far": (1.5, 0.3, 0.2)}[spot]
    n = 20000
    position = np.broadcast_to(np.array(x, np.float64), (n, 3))
    normal = np.broadcast_to([0.0, 0.0, -1.0], (n, 3))
    sampler = LightSampler(scene)
    ls = sampler.sample_direct(position, normal, np.random.default_rng(3).random((n, 3)))
    per_sample = ls.radiance_over_pdf[:, 0] * np.maximum(-ls.wi[:, 2], 0.0)
    exact = _polygon_irradiance(np.array(x), np.array([0.0, 0.0, -1.0]), corners, 1.0)
    assert per_sample.mean() == pytest.approx(exact, rel=4 * per_sample.std() / np.sqrt(n) / exact + 1e-3)
    # Uniform in solid angle the estimate is bounded by the cosine; what noise is left
    # comes from picking one of the quad's triangles by power (1.2 at the edge). Area
    # sampling measured 34 (centre), 36 (edge), 23 (rim), 0.8 (far) here.
    assert per_sample.std() / exact < {"centre": 0.8, "edge": 1.5, "rim": 1.5, "far": 0.6}[spot]
    # pdf_direct agrees with the sampled pdf (the MIS weights rely on it).
    with Accel(scene.vertices, scene.triangles) as accel:
        hits = accel.intersect(position, ls.wi)
    lit = (ls.pdf_w > 0) & (hits.prim >= 0)
    assert lit.mean() > 0.99
    emitter = sampler.triangle_emitter[hits.prim[lit]]
    hit = EmitterHit(emitter, hits.t[lit], ls.cos_light[lit], normal[lit])
    np.testing.assert_allclose(sampler.pdf_direct(position[lit], ls.wi[lit], hit), ls.pdf_w[lit], rtol=1e-4)


@pytest.mark.parametrize("emission_samples", [0, 256])
def test_emitter_outline_from_rays_of_its_own(emission_samples):
    """An emissive quad whose edge crosses pixels at a third: with one AA sample a pixel
    sees it or not; emission_samples rays of their own give the covered fraction, and the
    shading (of the floor beside it) still comes from the AA samples."""
    pixels, size, edge = 8, 1.0, 1.0 / 3.0 / 8.0     # the edge a third into pixel column 4
    lamp = dict(name="lamp", diffuse=(0, 0, 0), specular_tint=(0, 0, 0), emission=(1.0,) * 3)
    half = size / 2
    quads = [(quad(((edge + half) / 2, 0, 0.5), ((half - edge) / 2, 0, 0), (0, half, 0)), 1)]
    scene = make_scene(down_camera(1.0, size, pixels), quads, [WHITE, lamp])
    image = render(scene, settings(aa_samples=1, emission_samples=emission_samples, pixel_filter="BOX"))[DIRECT]
    column = image[:, pixels // 2, 0]
    if emission_samples:
        np.testing.assert_allclose(column, 2.0 / 3.0, atol=0.02)
    else:
        assert set(np.unique(column)) <= {0.0, 1.0}


@pytest.mark.parametrize("spot", ["centre", "edge", "rim", "far", "behind"])
def test_rectangle_lights_are_sampled_by_solid_angle(spot):
    """A receiver 1 cm from a rectangle light (a ceiling around its panel, as Cycles
    samples rectangles by solid angle): the irradiance estimate matches Lambert's polygon
    formula with per-sample noise bounded by the cosine (area sampling's 1/d^2 gave tens
    of times the mean here), and pdf_direct agrees with the sampled pdf."""
    half = 0.5
    lights = Lights(area_center=[(0, 0, 0)], area_u=[(half, 0, 0)], area_v=[(0, 0.3, 0)], area_normal=[(0, 0, 1)],
                    area_ellipse=[False], area_radiance=[(1.0,) * 3])
    scene = make_scene(down_camera(1.0, 1.0, 4), [floor()], [WHITE], lights)
    x = {"centre": (0.0, 0.0, 0.01), "edge": (0.49, 0.2, 0.01), "rim": (0.52, 0.1, 0.01), "far": (1.5, 0.3, 0.2),
         "behind": (0.1, 0.0, -0.3)}[spot]
    n = 20000
    position = np.broadcast_to(np.array(x, np.float64), (n, 3))
    normal = np.broadcast_to([0.0, 0.0, -1.0 if spot != "behind" else 1.0], (n, 3))
    sampler = LightSampler(scene)
    ls = sampler.sample_direct(position, normal, np.random.default_rng(3).random((n, 3)))
    per_sample = ls.radiance_over_pdf[:, 0] * np.maximum(_dot_rows(ls.wi, normal), 0.0)
    if spot == "behind":    # one-sided: nothing reaches its back
        assert per_sample.max() == 0
        return
    corners = np.array([[-half, -0.3, 0], [half, -0.3, 0], [half, 0.3, 0], [-half, 0.3, 0]])
    exact = _polygon_irradiance(np.array(x), normal[0], corners, 1.0)
    assert per_sample.mean() == pytest.approx(exact, rel=4 * per_sample.std() / np.sqrt(n) / exact + 1e-3)
    assert per_sample.std() / exact < 0.8
    lit = ls.pdf_w > 0
    assert lit.mean() > 0.99
    emitter = np.zeros(lit.sum(), np.int64)
    hit = EmitterHit(emitter, ls.distance[lit], ls.cos_light[lit], normal[lit])
    np.testing.assert_allclose(sampler.pdf_direct(position[lit], ls.wi[lit], hit), ls.pdf_w[lit], rtol=1e-6)


def _dot_rows(a, b):
    return np.sum(a * b, axis=1)
