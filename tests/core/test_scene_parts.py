"""Scene geometry cleaned by parts (vpl_engine/scene.py clean_geometry): parts cleaned apart
and concatenated equal the whole cleaned at once, and Scene.from_clean of them equals a
Scene of the whole arrays, warnings included."""
from dataclasses import fields

import numpy as np
import pytest

from vpl_engine import Camera, Lights, Materials, Scene, SceneError
from vpl_engine.scene import CleanGeometry, clean_geometry

NAMES = [f"obj{i}" for i in range(8)]


def random_part(rng, objects):
    """Arrays of a random mesh part with bad triangles: NaN and far-away corners, repeated
    corners (zero area), zero and NaN corner normals, infinite UVs."""
    V, T = int(rng.integers(3, 40)), int(rng.integers(1, 60))
    vertices = rng.normal(size=(V, 3)) * 5
    vertices[rng.random(V) < 0.05] = np.nan
    vertices[rng.random(V) < 0.05, 0] = 3e12
    triangles = rng.integers(0, V, size=(T, 3))
    flat = rng.random(T) < 0.1
    triangles[flat, 2] = triangles[flat, 1]
    normals = rng.normal(size=(T, 3, 3))
    normals[rng.random((T, 3)) < 0.05] = 0
    normals[rng.random((T, 3)) < 0.05] = np.nan
    uvs = rng.random((T, 3, 2))
    uvs[rng.random((T, 3)) < 0.05] = np.inf
    return dict(vertices=vertices, triangles=triangles, corner_normals=normals, corner_uvs=uvs,
                triangle_material=rng.integers(0, 3, T), triangle_object=rng.choice(objects, T))


def joined(parts):
    """The arrays of `parts` as one mesh (vertex indices moved past the earlier parts')."""
    offsets = np.cumsum([0] + [len(p["vertices"]) for p in parts[:-1]])
    whole = {name: np.concatenate([p[name] for p in parts]) for name in parts[0]}
    whole["triangles"] = np.concatenate([p["triangles"] + offset for p, offset in zip(parts, offsets)])
    return whole


def assert_same_geometry(a, b):
    for f in fields(CleanGeometry):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if isinstance(y, np.ndarray):
            assert x.dtype == y.dtype and x.shape == y.shape and np.array_equal(x, y, equal_nan=True), f.name
        elif f.name == "vertex_bounds":
            assert all(a.dtype == b.dtype and np.array_equal(a, b) for a, b in zip(x, y)), f.name
        else:
            assert x == y, f.name


@pytest.mark.parametrize("seed", range(5))
def test_parts_cleaned_apart_equal_the_whole(seed):
    rng = np.random.default_rng(seed)
    parts = [random_part(rng, range(i, i + 3)) for i in range(int(rng.integers(2, 6)))]
    whole = clean_geometry(**joined(parts))
    assert len(whole.removed_unplaced) and len(whole.removed_zero_area)   # the bad triangles are there
    assert_same_geometry(CleanGeometry.concatenate([clean_geometry(**p) for p in parts]), whole)


def test_views_of_the_whole_are_the_parts():
    rng = np.random.default_rng(11)
    parts = [clean_geometry(**random_part(rng, [i])) for i in range(3)]
    whole = CleanGeometry.concatenate(parts)
    views = whole.views(parts)
    for part, view in zip(parts, views):
        assert_same_geometry(view, part)
        assert np.shares_memory(view.corner_normals, whole.corner_normals)
    assert_same_geometry(CleanGeometry.concatenate(views), whole)


def scene_args():
    materials = Materials.build([dict(name="grey"), dict(name="glow", emission=(1, 1, 1)), dict(name="red")])
    lights = Lights(point_position=[[0, 0, 5]], point_intensity=[[10, 10, 10]], point_radius=[0],
                    point_direction=[[0, 0, -1]], point_cos_half=[-1], point_spot_smooth=[0])
    camera = Camera(np.eye(4), np.diag([1.0, 1.0, -1.0, 1.0]), 8, 8)
    return dict(materials=materials, lights=lights, camera=camera, object_names=NAMES, world_color=(0.1, 0.2, 0.3),
                warnings=["from the exporter"])


def test_a_scene_of_clean_parts_equals_a_scene_of_the_whole():
    rng = np.random.default_rng(7)
    parts = [random_part(rng, range(i, i + 4)) for i in range(4)]
    ours = Scene.from_clean(CleanGeometry.concatenate([clean_geometry(**p) for p in parts]), **scene_args())
    fresh = Scene(**joined(parts), **scene_args())
    removals = [w for w in fresh.warnings if w.startswith("removed")]
    assert len(removals) == 2 and "non-finite" in removals[0] and "zero-area" in removals[1]
    assert ours.warnings == fresh.warnings
    for name in ("vertices", "triangles", "corner_normals", "corner_uvs", "triangle_material", "triangle_object",
                 "world_color", "face_normals", "triangle_area", "emissive_triangles"):
        a, b = getattr(ours, name), getattr(fresh, name)
        assert a.dtype == b.dtype and np.array_equal(a, b), name
    assert np.array_equal(ours.materials.emission, fresh.materials.emission)
    assert all(np.array_equal(a, b) for a, b in zip(ours.bounds, fresh.bounds))


def test_clean_parts_are_checked_against_the_materials():
    part = clean_geometry(np.eye(3), [[0, 1, 2]], triangle_material=[3])
    with pytest.raises(SceneError, match="material index out of range"):
        Scene.from_clean(part, **scene_args())


def test_no_parts_is_an_empty_scene():
    scene = Scene.from_clean(CleanGeometry.concatenate([]), **scene_args())
    assert scene.triangles.shape == (0, 3) and scene.corner_normals.shape == (0, 3, 3)
    assert scene.warnings[-1].startswith("the scene has no geometry")
