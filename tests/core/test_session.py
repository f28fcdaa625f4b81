"""Session: what an update keeps and what it rebuilds, and that the images it renders
are those of a fresh session of the edited scene, bit for bit."""
from dataclasses import replace

import numpy as np
import pytest

from vpl_engine import Camera, Changes, Lights, Materials, Scene, Session, Settings
from vpl_engine.passes import COMBINED

from test_camera import look_at, perspective

SETTINGS = Settings(auto_samples=False, use_local=False, distribution="LIGHT_TRACING", aa_samples=2, num_vpls=256, vpl_passes=2, max_bounces=3, clamp=0.1, seed=3, threads=2)


def box(center, size):
    """(vertices, triangles) of an axis-aligned box, outward faces."""
    c, h = np.asarray(center, np.float64), np.asarray(size, np.float64) / 2
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * h + c
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = [t for a, b, c_, d in faces for t in ((a, b, c_), (a, c_, d))]
    return corners, np.array(tris)


def grid(z, n, size):
    """A floor of 2 n^2 triangles at height z."""
    x, y = np.meshgrid(np.linspace(-size, size, n + 1), np.linspace(-size, size, n + 1))
    vertices = np.stack([x.ravel(), y.ravel(), np.full(x.size, z)], axis=1)
    i = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    return vertices, np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def room(crate=(0.3, 0.2, 0.25), glossy=0.3, lamp=(0.0, 0.0, 1.6), power=30.0, eye=(0.0, -2.5, 1.0)):
    """A floor, walls (one object), a crate and a ball of boxes, a lamp; objects
    Floor, Walls, Crate, Post."""
    parts = [("Floor", grid(0.0, 12, 2.0), 0), ("Walls", box((0, 0, 1), (4, 4, 2)), 0),
             ("Crate", box(crate, (0.5, 0.5, 0.5)), 1), ("Post", box((-0.8, 0.6, 0.4), (0.2, 0.2, 0.8)), 0)]
    vertices, triangles, material, objects = [], [], [], []
    for index, (_, (v, t), m) in enumerate(parts):
        triangles.append(t + sum(len(x) for x in vertices))
        vertices.append(v)
        material += [m] * len(t)
        objects += [index] * len(t)
    materials = Materials.build([dict(name="White", diffuse=(0.7, 0.7, 0.7)),
                                 dict(name="Gloss", diffuse=(0.3, 0.5, 0.2), specular_f0=(0.04,) * 3,
                                      roughness=glossy)])
    lights = Lights(point_position=[lamp], point_intensity=[(power,) * 3], point_radius=[0.05],
                    point_direction=[(0, 0, -1)], point_cos_half=[-1.0], point_spot_smooth=[0.0], names=["Lamp"])
    camera = Camera(look_at(eye, (0, 0, 0.5)), perspective(24, 16, 60, 0.05, 50), 24, 16, clip_start=0.05,
                    clip_end=50)
    return Scene(np.concatenate(vertices), np.concatenate(triangles), materials, lights, camera,
                 triangle_material=material, triangle_object=objects, object_names=[p[0] for p in parts])


def assert_same_images(a, b):
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def fresh(scene, settings=SETTINGS):
    with Session(scene) as session:
        return session.render(settings)


@pytest.mark.parametrize("edit, changes, rebuilt", [
    ("moved", Changes(geometry=frozenset({"Crate"})), {"accel": 1, "lights": 1, "vpl_sets": 2}),
    ("material", Changes(materials=True), {"accel": 0, "lights": 1, "vpl_sets": 2}),
    ("lamp", Changes(lights=True), {"accel": 0, "lights": 1, "vpl_sets": 2}),
    ("camera", Changes(camera=True), {"accel": 0, "lights": 0, "vpl_sets": 0}),
])
def test_an_update_renders_as_a_fresh_session_and_rebuilds_only_what_depends_on_it(edit, changes, rebuilt):
    edited = {"moved": room(crate=(-0.2, -0.4, 0.25)), "material": room(glossy=0.6),
              "lamp": room(lamp=(0.3, 0.2, 1.5), power=50.0), "camera": room(eye=(0.5, -2.4, 1.2))}[edit]
    with Session(room()) as session:
        session.render(SETTINGS)
        before = dict(session.builds)
        session.update(edited, changes)
        result = session.render(SETTINGS)
        assert {k: session.builds[k] - before[k] for k in rebuilt} == rebuilt
        assert result.report.reused["accel"] == (rebuilt["accel"] == 0)
    assert_same_images(result, fresh(edited))


def test_dragging_an_object_rebuilds_only_its_own_layer():
    """The first move of the crate builds the layer of everything else once; the moves
    after it rebuild only the crate's; each render is a fresh session's."""
    with Session(room()) as session:
        session.render(SETTINGS)
        for step, x in enumerate((-0.2, -0.1, 0.0, 0.1)):
            moved = room(crate=(x, -0.4, 0.25))
            session.update(moved, Changes(geometry=frozenset({"Crate"})))
            result = session.render(SETTINGS)
            assert session.builds["layers"] == 1 and session.builds["accel"] == 2 + step
            assert len(session._accel.layers) == 2
            assert_same_images(result, fresh(moved))
        # Editing another object as well: the kept layer no longer holds the scene.
        both = room(crate=(0.1, -0.4, 0.25), lamp=(0.0, 0.0, 1.6))
        session.update(both, Changes(geometry=frozenset({"Post"})))
        session.render(SETTINGS)
        assert session.builds["layers"] == 2


def test_edits_of_most_of_the_triangles_rebuild_one_layer():
    with Session(room()) as session:
        session.render(SETTINGS)
        session.update(room(), Changes(geometry=frozenset({"Floor"})))   # 288 of 320 triangles
        session.render(SETTINGS)
        assert session.builds["layers"] == 0 and len(session._accel.layers) == 1


def test_camera_moves_keep_the_light_tracing_vpls_and_other_distributions_do_not():
    settings = replace(SETTINGS, distribution="REJECTION", camera_points=16)
    with Session(room()) as session:
        for eye in ((0.0, -2.5, 1.0), (0.3, -2.5, 1.0)):
            session.update(room(eye=eye), Changes(camera=True))
            session.render(SETTINGS)
            session.render(settings)
        # Light tracing: 2 sets made once; rejection places its VPLs for each render.
        assert session.builds["vpl_sets"] == 2
        assert session.report.reused.get("vpl_sets", 0) == 0
        session.render(replace(SETTINGS, seed=4))     # other settings make other sets
        assert session.builds["vpl_sets"] == 4
        # keep_vpls keeps rejection's first sets over the camera moves too.
        locked = replace(settings, keep_vpls=True)
        first = session.render(locked).report.vpl_set
        session.update(room(eye=(0.6, -2.4, 1.1)), Changes(camera=True))
        again = session.render(locked)
        assert again.report.vpl_set is first and again.report.reused["vpl_sets"] == SETTINGS.vpl_passes
        session.update(room(eye=(0.6, -2.4, 1.1), power=40.0), Changes(lights=True))
        assert session.render(locked).report.vpl_set is not first


def test_a_set_cancelled_while_it_was_made_is_not_kept():
    with Session(room()) as session:
        polls = []

        def cancel():   # the first poll of the global stage is before the first set, the second in it
            polls.extend([session.report.stage] if session.report.stage == "global" else [])
            return len(polls) >= 2
        session.render(SETTINGS, cancel=cancel)
        assert session.report.stage == "cancelled" and session.report.vpls_total == 0
        assert session._vpl_sets == {}
        assert_same_images(session.render(SETTINGS), fresh(room()))


def test_the_report_tells_the_plan_stages_and_times():
    result = fresh(room(), replace(SETTINGS, use_local=True))
    report = result.report
    assert report.plan.stages == ("emission", "direct", "global", "local") == report.stages_run
    assert all(report.seconds[s] > 0 and report.cpu_seconds[s] >= 0 for s in report.stages_run)
    assert report.vpls_done == report.vpls_total > 0
    assert report.local_batches == report.plan.local_batches == SETTINGS.local_per_pixel
    assert report.memory == report.plan.memory.total > 0 and report.stage == "done"
    assert "direct 2 spp" in report.plan.describe() and "global 2 passes" in report.plan.describe()
    np.testing.assert_array_equal(result[COMBINED], result.passes[COMBINED])
    unclamped = fresh(room(), replace(SETTINGS, use_local=True, clamp=0.0)).report
    assert unclamped.plan.stages == ("emission", "direct", "global")   # nothing for local VPLs to restore
