"""Bad and odd input at the core boundary (scene.py, settings.py, resources.py), faults
(cancel at every stage), determinism, and property tests on random small scenes.

Every case of the table says what must happen: a SceneError / SettingsError /
ResourceError whose message names the problem, or a render whose warnings name it and
whose image is finite and >= 0 (nothing NaN ever reaches an image).
"""
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings as hyp_settings, strategies as st

import vpl_engine
from vpl_engine import (Camera, Lights, Materials, ResourceError, Scene, SceneError, Settings, SettingsError,
                        Texture, render)
from vpl_engine import accel as accel_module, gather as gather_module, resources, session as session_module
from vpl_engine.plan import make_plan
from vpl_engine.distribute import light_tracing, rejection
from vpl_engine.passes import COMBINED, COMPONENTS, DIRECT, GLOBAL, LOCAL

SIZE = 8
FAST = dict(distribution="LIGHT_TRACING", use_local=False, local_clamp=0.0, aa_samples=1, num_vpls=48, vpl_passes=2, max_bounces=2, threads=1, seed=1)


# ---------------------------------------------------------------------------- scene builders
def perspective(fov=1.2, near=0.01, far=100.0, aspect=1.0):
    f = 1.0 / np.tan(fov / 2)
    return np.array([[f / aspect, 0, 0, 0], [0, f, 0, 0],
                     [0, 0, (far + near) / (near - far), 2 * far * near / (near - far)], [0, 0, -1, 0]])


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    eye, target, up = (np.asarray(v, np.float64) for v in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    right = np.cross(up, back)
    if np.linalg.norm(right) < 1e-9:
        right = np.cross((0.0, 1.0, 0.0), back)
    right /= np.linalg.norm(right)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = right, np.cross(back, right), back, eye
    return m


def camera(eye=(0.5, 0.1, 0.5), target=(0.5, 1.0, 0.5), size=SIZE, scale=1.0, **kw):
    return Camera(look_at(np.multiply(eye, scale), np.multiply(target, scale)),
                  perspective(near=0.01 * scale, far=100 * scale), size, size,
                  clip_start=0.01 * scale, clip_end=100 * scale, **kw)


def box(scale=1.0):
    """Closed unit cube [0, scale]^3 with inward faces: vertices (8,3), triangles (12,3)."""
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], float) * scale
    quads = [(0, 2, 6, 4), (1, 5, 7, 3), (0, 4, 5, 1), (2, 3, 7, 6), (0, 1, 3, 2), (4, 6, 7, 5)]
    return corners, np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])


def lamp(position=(0.5, 0.5, 0.9), intensity=(1.0, 1.0, 1.0), radius=0.0, direction=(0, 0, -1), cos_half=-1.0,
         smooth=0.0, name="Lamp", scale=1.0):
    return dict(point_position=[np.multiply(position, scale)], point_intensity=[np.multiply(intensity, scale ** 2)],
                point_radius=[radius], point_direction=[direction], point_cos_half=[cos_half],
                point_spot_smooth=[smooth], names=[name])


def panel(u=(0.1, 0, 0), v=(0, 0.1, 0), normal=(0, 0, -1), radiance=(5.0, 5.0, 5.0), name="Panel"):
    return dict(area_center=[(0.5, 0.5, 0.95)], area_u=[u], area_v=[v], area_normal=[normal],
                area_radiance=[radiance], names=[name])


def sun(direction=(0, 0, 1), irradiance=(1.0, 1.0, 1.0), half_angle=0.01, name="Sun"):
    return dict(sun_direction=[direction], sun_irradiance=[irradiance], sun_half_angle=[half_angle], names=[name])


def room(lights=None, materials=None, vertices=None, triangles=None, cam=None, scale=1.0, **kw):
    """The closed box ('Box') lit by a point lamp, seen from inside."""
    v, t = box(scale)
    return Scene(v if vertices is None else vertices, t if triangles is None else triangles,
                 Materials.build(materials or [dict(name="White", diffuse=(0.7, 0.7, 0.7))]),
                 Lights(**(lamp(scale=scale) if lights is None else lights)),
                 cam or camera(scale=scale), object_names=["Box"], **kw)


def with_vertex(index, value):
    v, _ = box()
    v[index] = value
    return v


def assert_valid(images, shape=(SIZE, SIZE)):
    assert set(images) == {COMBINED, *COMPONENTS}
    for name, image in images.items():
        assert image.shape == (*shape, 4) and image.dtype == np.float32, name
        assert np.all(np.isfinite(image)), name
        assert np.all(image >= 0), name
    np.testing.assert_array_equal(images[COMBINED][..., :3],
                                  images[DIRECT][..., :3] + images[GLOBAL][..., :3] + images[LOCAL][..., :3])


# ---------------------------------------------------------------------------- the table
# (case, build() -> (scene, settings), expected): expected is (exception type, words of
# its message) or ("warns", words of one warning, image check) with image check one of
# "lit" (mean > 0), "black" (all zero) or None (finite and >= 0 only).
def case_settings(**kw):
    return lambda: (room(), Settings(auto_samples=False, **dict(FAST, **kw)))


TEXTURED = dict(name="Textured", base_texture=0, diffuse=(1, 1, 1))
CASES = [
    # geometry
    ("NaN vertex", lambda: (room(vertices=with_vertex(0, np.nan)), None), ("warns", ["non-finite", "Box"], "lit")),
    ("infinite vertex", lambda: (room(vertices=with_vertex(7, np.inf)), None), ("warns", ["non-finite", "Box"], "lit")),
    ("vertex beyond 1e12", lambda: (room(vertices=with_vertex(3, 1e20)), None), ("warns", ["too distant", "Box"], "lit")),
    ("zero-area triangle", lambda: (room(vertices=np.vstack([box()[0], [[0.2, 0.2, 0.2]] * 3]),
                                         triangles=np.vstack([box()[1], [[8, 9, 10]]])), None),
     ("warns", ["removed 1 zero-area triangles", "Box"], "lit")),
    ("collinear triangle", lambda: (room(vertices=np.vstack([box()[0], [[0, 0, 0], [1, 1, 1], [2, 2, 2]]]),
                                         triangles=np.vstack([box()[1], [[8, 9, 10]]])), None),
     ("warns", ["zero-area"], "lit")),
    ("vertex index out of range", lambda: (room(triangles=[[0, 1, 99]]), None), (SceneError, ["vertex index"])),
    ("triangles not (T, 3)", lambda: (room(triangles=[[0, 1, 2, 3]]), None), (SceneError, ["triangles", "(T, 3)"])),
    ("NaN shading normals", lambda: (room(corner_normals=np.full((12, 3, 3), np.nan)), None), ("ok", [], "lit")),
    ("corner normals of wrong shape", lambda: (room(corner_normals=np.ones((3, 3, 3))), None),
     (SceneError, ["corner_normals"])),
    ("NaN UVs and texture", lambda: (room(materials=[dict(TEXTURED)], corner_uvs=np.full((12, 3, 2), np.nan)), None),
     ("ok", [], None)),
    ("no geometry", lambda: (room(vertices=np.zeros((0, 3)), triangles=np.zeros((0, 3))), None),
     ("warns", ["no geometry"], "black")),
    ("empty scene", lambda: (room(vertices=np.zeros((0, 3)), triangles=np.zeros((0, 3)), lights={}), None),
     ("warns", ["image is black"], "black")),
    # materials
    ("material index out of range", lambda: (room(triangle_material=np.full(12, 5)), None),
     (SceneError, ["material index"])),
    ("roughness 5", lambda: (room(materials=[dict(name="Rough", roughness=5.0)]), None),
     ("warns", ["material 'Rough'", "roughness"], "lit")),
    ("NaN albedo", lambda: (room(materials=[dict(name="Broken", diffuse=(np.nan, 0.5, 0.5))]), None),
     ("warns", ["material 'Broken'", "diffuse"], "lit")),
    ("negative albedo", lambda: (room(materials=[dict(name="Neg", diffuse=(-1, 0.5, 0.5))]), None),
     ("warns", ["material 'Neg'", "diffuse"], "lit")),
    ("infinite emission", lambda: (room(materials=[dict(name="Sun-hot", emission=(np.inf, 1, 1))]), None),
     ("warns", ["material 'Sun-hot'", "emission"], "lit")),
    ("IOR 0", lambda: (room(materials=[dict(name="Glass", transmission=1, roughness=0, ior=0.0)]), None),
     ("warns", ["material 'Glass'", "ior"], None)),
    ("material array of wrong shape", lambda: (room(materials=[dict(name="Flat", diffuse=0.5)]), None),
     (SceneError, ["materials.diffuse"])),
    # lights
    ("NaN light power", lambda: (room(lights=lamp(intensity=(np.nan, 1, 1))), None),
     ("warns", ["'Lamp'", "not finite, removed", "image is black"], "black")),
    ("infinite light power", lambda: (room(lights=lamp(intensity=(np.inf, 1, 1))), None),
     ("warns", ["'Lamp'", "not finite, removed"], "black")),
    ("zero-power light", lambda: (room(lights=lamp(intensity=(0, 0, 0))), None),
     ("warns", ["'Lamp'", "emits no light, removed"], "black")),
    ("negative light colour", lambda: (room(lights=lamp(intensity=(-1, 1, 1))), None),
     ("warns", ["'Lamp'", "negative colour"], "lit")),
    ("NaN light position", lambda: (room(lights=lamp(position=(np.nan, 0, 0))), None),
     ("warns", ["'Lamp'", "position"], "black")),
    ("negative light radius", lambda: (room(lights=lamp(radius=-1.0)), None), ("warns", ["'Lamp'", "radius"], "lit")),
    ("zero spot size", lambda: (room(lights=lamp(cos_half=1.0)), None), ("warns", ["'Lamp'", "spot size is zero"], "black")),
    ("spot without direction", lambda: (room(lights=lamp(cos_half=0.5, direction=(0, 0, 0))), None),
     ("warns", ["'Lamp'", "spot direction"], "black")),
    ("zero-area area light", lambda: (room(lights=panel(u=(0, 0, 0))), None),
     ("warns", ["'Panel'", "zero area, removed"], "black")),
    ("area light without normal", lambda: (room(lights=panel(u=(0, 0.1, 0), v=(0.1, 0, 0), normal=(0, 0, 0))), None),
     ("ok", [], "lit")),
    ("sun without direction", lambda: (room(lights=sun(direction=(0, 0, 0))), None),
     ("warns", ["'Sun'", "direction"], "black")),
    ("sun angle NaN", lambda: (room(lights=sun(half_angle=np.nan)), None), ("warns", ["'Sun'", "angle"], None)),
    ("unnamed lights", lambda: (room(lights={k: v for k, v in lamp(intensity=(0, 0, 0)).items() if k != "names"}),
                                None), ("warns", ["'point light 0'", "emits no light"], "black")),
    ("NaN world colour", lambda: (room(lights={}, world_color=(np.nan, 1, 1)), None),
     ("warns", ["world colour"], "black")),
    ("no lights", lambda: (room(lights={}), None), ("warns", ["no lights", "image is black"], "black")),
    # camera
    ("NaN camera matrix", lambda: (room(cam=Camera(np.full((4, 4), np.nan), perspective(), 8, 8)), None),
     (SceneError, ["camera matrix is not finite"])),
    ("zero lens", lambda: (room(cam=Camera(np.eye(4), np.zeros((4, 4)), 8, 8)), None), (SceneError, ["singular"])),
    ("zero camera scale", lambda: (room(cam=Camera(np.diag([0, 0, 0, 1.0]), perspective(), 8, 8)), None),
     (SceneError, ["singular"])),
    ("zero resolution", lambda: (room(cam=Camera(np.eye(4), perspective(), 0, 8)), None), (SceneError, ["resolution"])),
    ("empty border", lambda: (room(cam=camera(window=(4, 4, 4, 8))), None), (SceneError, ["border"])),
    ("border outside the frame", lambda: (room(cam=camera(window=(20, 20, 30, 30))), None), (SceneError, ["border"])),
    ("empty clipping range", lambda: (room(cam=Camera(np.eye(4), perspective(), 8, 8, clip_start=2, clip_end=1)), None),
     (SceneError, ["clipping"])),
    ("everything behind the camera", lambda: (room(cam=camera(eye=(0.5, -1, 0.5), target=(0.5, -2, 0.5))), None),
     ("ok", [], "black")),
    # settings and resources
    ("negative num_vpls", lambda: (room(), Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=-1)), (SettingsError, ["num_vpls", ">= 0"])),
    ("unknown distribution", lambda: (room(), Settings(auto_samples=False, use_local=False, distribution="MAGIC")), (SettingsError, ["distribution"])),
    ("string setting", lambda: (room(), Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples="4")), (SettingsError, ["aa_samples"])),
    ("num_vpls beyond memory", case_settings(num_vpls=10_000_000, vpl_passes=1),
     (ResourceError, ["10,000,000 light paths", "memory budget is 2048 MB", "lower num_vpls", "Memory Budget"])),
    ("resolution beyond memory", lambda: (room(cam=camera(size=60_000)), Settings(auto_samples=False, **FAST)),
     (ResourceError, ["60000x60000 pixels", "lower the resolution"])),
    ("local VPLs keep every pass", case_settings(num_vpls=2_000_000, vpl_passes=64, use_local=True, memory_budget_mb=256),
     (ResourceError, ["64 VPL passes", "256 MB"])),
]


@pytest.mark.parametrize("build, expected", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input(build, expected):
    assert len(CASES) >= 25
    if isinstance(expected[0], type):
        error, words = expected
        with pytest.raises(error) as failure:
            scene, settings = build()
            render(scene, settings or Settings(auto_samples=False, **FAST), progress=lambda *a: pytest.fail("work started"))
        message = str(failure.value)
        assert "\n" not in message
        for word in words:
            assert word in message
        return
    kind, words, image_check = expected
    scene, settings = build()
    images = render(scene, settings or Settings(auto_samples=False, **FAST))
    assert_valid(images)
    text = " | ".join(images.report.warnings)
    if kind == "ok":
        assert not [w for w in images.report.warnings if "image is black" not in w], text
    for word in words:
        assert word in text, text
    rgb = images[COMBINED][..., :3]
    if image_check == "lit":
        assert rgb.mean() > 0
    elif image_check == "black":
        assert not rgb.any()


def test_a_non_finite_pass_is_zeroed_with_a_warning_naming_it(monkeypatch):
    from vpl_engine import gather as gather_module
    real = gather_module.gather

    def poisoned(*args, **kwargs):
        out = real(*args, **kwargs)
        out[::3] = np.nan
        return out
    monkeypatch.setattr(gather_module, "gather", poisoned)
    images = render(room(), Settings(auto_samples=False, **FAST))
    assert_valid(images)
    assert any(w.startswith(f"{GLOBAL}:") and "non-finite pixels set to zero" in w for w in images.report.warnings)
    assert images[DIRECT][..., :3].mean() > 0


def test_cleaning_does_not_change_the_callers_lights():
    lights = Lights(**lamp(intensity=(-1, 1, 1)))
    first, second = room(lights=None), room(lights=None)
    first, second = (Scene(s.vertices, s.triangles, s.materials, lights, s.camera) for s in (first, second))
    assert lights.point_intensity[0, 0] == -1 and first.lights.point_intensity[0, 0] == 0
    assert first.warnings == second.warnings == ["light 'Lamp': negative colour set to 0"]


@pytest.mark.parametrize("scale", [1e-3, 1e4])
def test_scene_scale_does_not_change_the_image(scale):
    """Offsets and clamps are relative to the scene radius; light scaled by scale^2."""
    settings = Settings(auto_samples=False, **dict(FAST, num_vpls=64))
    unit = render(room(), settings)[COMBINED]
    scaled = render(room(scale=scale), settings)[COMBINED]
    np.testing.assert_allclose(scaled, unit, rtol=2e-3, atol=1e-5)


# ---------------------------------------------------------------------------- resources
def test_memory_plan_adapts_chunks_to_the_budget():
    scene = room(cam=camera(size=256))
    big = make_plan(scene, Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", memory_budget_mb=4096)).memory
    small = make_plan(scene, Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", memory_budget_mb=64)).memory
    assert big.cache_gbuffer and not small.cache_gbuffer
    assert small.camera_chunk == resources.MIN_CAMERA_CHUNK < big.camera_chunk
    assert small.total <= 64 * resources.MB < big.total
    # The estimate grows with what the render keeps.
    more = make_plan(scene, Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=400_000, vpl_passes=2)).memory
    assert more.fixed["vpls"].bytes > big.fixed["vpls"].bytes * 100


def test_memory_estimate_bounds_the_measured_peak():
    """tracemalloc peak of a render (NumPy memory; Embree is outside Python's allocator)
    stays under the estimate, and the estimate is not wildly pessimistic."""
    import tracemalloc
    scene = room(cam=camera(size=16))
    settings = Settings(auto_samples=False, **dict(FAST, num_vpls=8_000, vpl_passes=1, max_bounces=4))
    estimate = make_plan(scene, settings).memory.total
    tracemalloc.start()
    try:
        render(scene, settings)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < estimate < 20 * peak


def test_resource_error_is_raised_before_any_work(monkeypatch):
    built = []
    monkeypatch.setattr(session_module, "Accel", lambda *a: built.append(a))
    with pytest.raises(ResourceError, match="lower num_vpls or raise vpl_passes"):
        render(room(), Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", num_vpls=10_000_000, vpl_passes=1, memory_budget_mb=64))
    assert built == []
    assert issubclass(ResourceError, SceneError) and vpl_engine.ResourceError is ResourceError


# ---------------------------------------------------------------------------- cancel at each stage
class _Watch:
    """Counts the rays traced after Esc and the cancel polls of each stage."""

    def __init__(self, session, stage, after_polls):
        self.session, self.stage, self.after_polls = session, stage, after_polls
        self.where = None
        self.polls = 0
        self.pressed = False
        self.rays_after = 0

    def cancel(self):
        # The stage's own polls, also while a worker of it is inside a watched call.
        if self.stage in (self.where, self.session.report.stage):
            self.polls += 1
            self.pressed = self.pressed or self.polls > self.after_polls
        return self.pressed


@pytest.fixture
def watched(monkeypatch):
    """watch(stage, after_polls) -> _Watch; stages: emission, direct, vpls, gather, local."""
    from vpl_engine import distribute
    watches = []

    def inside(name, fn):
        def wrapped(*args, **kwargs):
            if not watches:
                return fn(*args, **kwargs)
            watch = watches[-1]
            outer, watch.where = watch.where, name
            try:
                return fn(*args, **kwargs)
            finally:
                watch.where = outer
        return wrapped

    class CountingAccel(accel_module.Accel):
        def _run(self, fn, n):
            if watches and watches[-1].pressed:
                watches[-1].rays_after += n
            super()._run(fn, n)

    monkeypatch.setattr(session_module, "Accel", CountingAccel)
    monkeypatch.setattr(distribute, "make_vpls", inside("vpls", distribute.make_vpls))
    monkeypatch.setattr(gather_module, "gather", inside("gather", gather_module.gather))
    # Small light-path batches, so a pass's light tracing has several.
    monkeypatch.setattr(light_tracing, "MAX_PATHS_PER_BATCH", 64)
    monkeypatch.setattr(rejection, "MAX_PATHS_PER_BATCH", 64)

    def watch(session, stage, after_polls):
        watches.append(_Watch(session, stage, after_polls))
        return watches[-1]
    return watch


CANCEL_SETTINGS = dict(local_clamp=0.0, aa_samples=2, num_vpls=512, vpl_passes=2, max_bounces=3, threads=2, seed=2, clamp=0.2,
                       camera_points=16)


@pytest.mark.parametrize("stage, after_polls, distribution", [
    ("emission", 0, "LIGHT_TRACING"), ("direct", 1, "LIGHT_TRACING"), ("vpls", 3, "LIGHT_TRACING"), ("vpls", 3, "REJECTION"),
    ("vpls", 2, "METROPOLIS"), ("gather", 1, "LIGHT_TRACING"), ("local", 1, "LIGHT_TRACING")])
def test_cancel_at_each_stage_stops_within_a_batch_with_a_valid_image(watched, stage, after_polls, distribution):
    settings = Settings(auto_samples=False, **CANCEL_SETTINGS, distribution=distribution, use_local=stage == "local")
    full = render(room(cam=camera(size=16)), settings)
    with vpl_engine.Session(room(cam=camera(size=16))) as session:
        watch = watched(session, stage, after_polls)
        images = session.render(settings, cancel=watch.cancel)
    assert watch.pressed and images.report.stage == "cancelled"
    assert_valid(images, (16, 16))
    # At most the batch running when Esc came: the gather's blocks in flight
    # (blocks_in_flight of <= one block's pairs of shadow rays); no rays anywhere else.
    in_flight = gather_module.blocks_in_flight(settings.threads) * gather_module.BLOCKS["vpl"][0]
    assert watch.rays_after <= (in_flight if stage in ("gather", "local") else 0)
    if stage == "emission":     # nothing yet
        assert not any(images[name][..., :3].any() for name in (DIRECT, GLOBAL, LOCAL))
    elif stage == "direct":     # the first AA sample only
        assert 0 < images[DIRECT][..., :3].mean() and not images[GLOBAL][..., :3].any()
        assert not np.array_equal(images[DIRECT], full[DIRECT])
    else:   # every AA sample of direct light; VPL passes whole (local: all) or absent (first pass)
        np.testing.assert_array_equal(images[DIRECT], full[DIRECT])
        if stage == "local":
            np.testing.assert_array_equal(images[GLOBAL], full[GLOBAL])
            assert not images[LOCAL][..., :3].any() and full[LOCAL][..., :3].any()
        else:
            assert images.report.vpls_done == 0 and not images[GLOBAL][..., :3].any()


# ---------------------------------------------------------------------------- determinism
def busy_room(window=None, size=16):
    materials = [dict(name="White", diffuse=(0.7, 0.7, 0.7)),
                 dict(name="Gloss", diffuse=(0.2, 0.3, 0.5), specular_f0=(0.04,) * 3, roughness=0.3),
                 dict(name="Mirror", diffuse=(0, 0, 0), specular_f0=(0.9,) * 3, roughness=0.0)]
    return room(materials=materials, triangle_material=np.repeat([0, 1, 2, 0, 1, 0], 2),
                lights={**lamp(radius=0.05), **panel(), "names": ["Lamp", "Panel"]},
                cam=camera(size=size, window=window))


@pytest.mark.parametrize("kw", [dict(distribution="LIGHT_TRACING", use_local=True),
                                dict(distribution="REJECTION", use_vsl=True),
                                dict(distribution="METROPOLIS", progressive_clamp=True)],
                         ids=["light tracing + local", "rejection + VSL", "metropolis + progressive"])
def test_bit_identical_over_runs_threads_and_borders(kw):
    settings = Settings(**dict(dict(auto_samples=False, distribution="LIGHT_TRACING", use_local=False, local_clamp=0.0,
                                    aa_samples=2, num_vpls=128, vpl_passes=2, max_bounces=3, seed=5, threads=1,
                                    camera_points=32), **kw))
    one = render(busy_room(), settings)
    again = render(busy_room(), settings)
    two = render(busy_room(), replace(settings, threads=2))
    border = render(busy_room(window=(3, 5, 12, 14)), replace(settings, threads=2))
    for name in one:
        np.testing.assert_array_equal(one[name], again[name])
        np.testing.assert_array_equal(one[name], two[name])
        np.testing.assert_array_equal(one[name][5:14, 3:12], border[name])
    assert one[GLOBAL][..., :3].mean() > 0


# ---------------------------------------------------------------------------- properties
SPECIALS = np.array([0.0, -1.0, 1e-30, 1e30, np.nan, np.inf, -np.inf])


class Numbers:
    """Uniform numbers from a seeded stream, one in eight replaced by a special float
    (hypothesis draws the structure and the seed; its own floats crowd at 0)."""

    def __init__(self, seed):
        self.rng = np.random.default_rng(seed)

    def __call__(self, low, high, *shape):
        values = self.rng.uniform(low, high, shape)
        odd = self.rng.random(shape) < 1 / 8
        return np.where(odd, self.rng.choice(SPECIALS, shape), values)


@st.composite
def scenes(draw):
    """1-10 triangles around the origin, 1-3 materials, 1-4 lights, a camera looking at
    the origin; any number may be NaN, infinite, zero, negative or huge."""
    x = Numbers(draw(st.integers(0, 2 ** 32 - 1)))
    n, num_materials = draw(st.integers(1, 10)), draw(st.integers(1, 3))
    k, a, s = draw(st.integers(1, 2)), draw(st.integers(0, 1)), draw(st.integers(0, 1))
    emissive = draw(st.booleans())
    materials = [dict(name=f"m{i}", diffuse=x(0, 1, 3), specular_f0=x(0, 1, 3), specular_tint=x(0, 1, 3),
                      roughness=x(0, 1), transmission=x(0, 1) * draw(st.booleans()), ior=x(1, 3),
                      emission=x(0, 5, 3) * emissive, metallic=x(0, 1), base_texture=draw(st.integers(-2, 1)))
                 for i in range(num_materials)]
    lights = Lights(point_position=x(-3, 3, k, 3), point_intensity=x(0, 20, k, 3), point_radius=x(0, 0.5, k),
                    point_direction=x(-1, 1, k, 3), point_cos_half=np.where(x(0, 1, k) < 0.5, -1, x(-1, 1, k)),
                    point_spot_smooth=x(0, 10, k), point_soft_falloff=x(0, 1, k) < 0.5,
                    area_center=x(-2, 2, a, 3), area_u=x(-1, 1, a, 3), area_v=x(-1, 1, a, 3),
                    area_normal=x(-1, 1, a, 3), area_radiance=x(0, 20, a, 3), area_ellipse=x(0, 1, a) < 0.5,
                    sun_direction=x(-1, 1, s, 3), sun_irradiance=x(0, 5, s, 3), sun_half_angle=x(0, 1, s))
    direction = x.rng.normal(size=3)
    eye = 4 * direction / np.linalg.norm(direction)
    width, height = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    ortho = draw(st.booleans())
    projection = perspective(aspect=width / height) if not ortho else np.diag([0.5, 0.5, -0.02, 1.0])
    scene_camera = Camera(look_at(eye, x.rng.uniform(-0.5, 0.5, 3)), projection, width, height,
                          orthographic=ortho, clip_start=0.01, clip_end=100.0)
    return Scene(x(-2, 2, 3 * n, 3), np.arange(3 * n).reshape(n, 3),
                 Materials.build(materials, [Texture("t", x(-1, 2, 2, 2, 3))]), lights, scene_camera,
                 triangle_material=[draw(st.integers(0, num_materials - 1)) for _ in range(n)],
                 world_color=x(0, 1, 3) * draw(st.booleans()))


render_settings = st.builds(
    Settings, aa_samples=st.integers(1, 2), direct_samples=st.integers(1, 2), max_bounces=st.integers(0, 3),
    max_specular_depth=st.integers(0, 3), distribution=st.sampled_from(["LIGHT_TRACING", "REJECTION", "METROPOLIS"]),
    num_vpls=st.sampled_from([0, 64, 256]), vpl_passes=st.integers(1, 2), camera_points=st.integers(1, 16),
    clamp=st.sampled_from([0.0, 0.1, 1.0]), progressive_clamp=st.booleans(), use_vsl=st.booleans(),
    use_local=st.booleans(), local_method=st.sampled_from(["TILES", "KOLLIG_KELLER"]),
    local_tile_size=st.integers(1, 4), pixel_filter=st.sampled_from(["BOX", "BLACKMAN_HARRIS"]),
    seed=st.integers(0, 2 ** 31 - 1), threads=st.integers(1, 2), auto_samples=st.booleans(),
    noise_threshold=st.just(0.3))


@hyp_settings(max_examples=60, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(data=st.data())
def test_random_scenes_render_finite_non_negative_images(data):
    try:
        scene = data.draw(scenes())
    except SceneError:
        return      # documented validation error (e.g. a singular random camera)
    settings = data.draw(render_settings)
    images = render(scene, settings)
    assert_valid(images, (scene.camera.height, scene.camera.width))
    assert all(isinstance(w, str) and w for w in images.report.warnings)


@hyp_settings(max_examples=12, deadline=None, derandomize=True, suppress_health_check=list(HealthCheck))
@given(rho=st.floats(0.0, 0.9), glossy=st.booleans(), roughness=st.floats(0.2, 1.0),
       max_bounces=st.integers(0, 4), distribution=st.sampled_from(["LIGHT_TRACING", "REJECTION", "METROPOLIS"]),
       clamp=st.sampled_from([0.0, 0.05, 0.3]), use_vsl=st.booleans(), use_local=st.booleans(),
       seed=st.integers(0, 1000))
def test_white_furnace_box_never_exceeds_the_emitted_energy(rho, glossy, roughness, max_bounces, distribution, clamp,
                                                            use_vsl, use_local, seed):
    """Walls emitting Le, reflecting rho (Lambert, or a white GGX metal that reflects at
    most rho): any closed box is then at radiance Le * sum_k rho^k over the bounces
    followed, so the image mean may not exceed it (beyond Monte Carlo noise)."""
    le = 1.0
    wall = dict(name="Wall", emission=(le,) * 3, diffuse=(0.0,) * 3 if glossy else (rho,) * 3,
                specular_f0=(rho,) * 3 if glossy else (0.0,) * 3, specular_tint=(1.0,) * 3 if glossy else (0.0,) * 3,
                roughness=roughness)
    scene = room(materials=[wall], lights={}, cam=camera(size=8, eye=(0.5, 0.5, 0.5), target=(0.9, 0.8, 0.3)))
    num_vpls = 400
    settings = Settings(auto_samples=False, local_clamp=0.0, aa_samples=2, direct_samples=2, camera_points=32, local_tile_size=4, max_bounces=max_bounces, distribution=distribution, num_vpls=num_vpls,
                        vpl_passes=2, clamp=clamp, use_vsl=use_vsl, use_local=use_local, seed=seed, threads=2)
    images = render(scene, settings)
    assert_valid(images, (8, 8))
    direct = le * (1 + rho)
    global_part = le * sum(rho ** k for k in range(2, max_bounces + 2))   # Cycles' bounces: 0 = direct only
    # Direct light: pixel noise averages over 256 samples; the global part is one set of
    # VPLs for all pixels (relative sigma ~ sqrt(2 / num_vpls)).
    bound = direct * 1.1 + global_part * (1 + 6 * np.sqrt(2 / num_vpls))
    assert images[COMBINED][..., :3].mean() <= bound
