"""The Cornell box with a glossy metal block, clamped VPLs plus local VPLs, against
Cycles' path tracing and against unclamped VPLs (the same VPLs: same seed).

The box's ceiling light is replaced by an area light of the same size and radiance: the
light mesh hangs 1 cm below the ceiling and emits from both sides (as Cycles' mesh
lights), so the gap between them is a light trap whose glowing ceiling the camera sees
only in rare sub-pixel samples next to the light; those few pixels would dominate the
noise of every method here. The Direct pass comes from a separate render with many
camera samples (the same estimator as a full render's Direct pass, less noisy), so the
comparison measures Global + Local.
"""
import bpy
import bmesh  # after bpy, which provides it
import numpy as np
import pytest

from blender_util import configure_vpl, render_to_exr, set_resolution
from test_cornell import SIZE, cycles_reference, open_cornell_box, region_means

pytestmark = pytest.mark.parity

LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
TOLERANCE = 0.03
GI = dict(distribution="LIGHT_TRACING", max_bounces=4, aa_samples=2, direct_samples=1, num_vpls=8192, vpl_passes=1, seed=2,
          local_per_pixel=8, local_tile_size=16)


def glossy_cornell_box(size=SIZE):
    """The Original box with an area light instead of the light mesh and a gold GGX metal
    tall block (also bench/local.py's scene)."""
    scene = open_cornell_box()
    set_resolution(scene, size, size)
    box = scene.objects["CornellBox-Original"]
    light_slot = [slot.material.name for slot in box.material_slots].index("light")
    to_world = np.array(box.matrix_world)
    mesh = bmesh.new()
    mesh.from_mesh(box.data)
    faces = [f for f in mesh.faces if f.material_index == light_slot]
    corners = np.array([to_world[:3, :3] @ np.array(v.co) + to_world[:3, 3] for f in faces for v in f.verts])
    bmesh.ops.delete(mesh, geom=faces, context="FACES")
    mesh.to_mesh(box.data)
    mesh.free()
    lo, hi = corners.min(axis=0), corners.max(axis=0)
    emitter = bpy.data.materials["light"].node_tree.nodes["Principled BSDF"]
    radiance = np.array(emitter.inputs["Emission Color"].default_value[:3]) * emitter.inputs["Emission Strength"].default_value
    light = bpy.data.lights.new("Area", "AREA")
    light.shape, light.size, light.size_y = "RECTANGLE", hi[0] - lo[0], hi[1] - lo[1]
    # One-sided Lambertian emitter: radiance L = P / (pi A) (docs/BLENDER.md 1), pointing down.
    light.color = radiance / radiance.max()
    light.energy = radiance.max() * np.pi * light.size * light.size_y
    obj = bpy.data.objects.new("Area", light)
    obj.location = (lo + hi) / 2
    scene.collection.objects.link(obj)
    metal = bpy.data.materials["tallBox"].node_tree.nodes["Principled BSDF"]
    metal.distribution = "GGX"          # the core's single-scattering GGX
    metal.inputs["Metallic"].default_value = 1.0
    metal.inputs["Roughness"].default_value = 0.5
    metal.inputs["Base Color"].default_value = (0.9, 0.7, 0.4, 1.0)
    return scene


def contact_pixels(index):
    """Pixels where two materials meet (walls, floor, ceiling and boxes in contact, and
    the boxes' outlines): where clamping removes light."""
    padded = np.pad(index, 1, mode="edge")
    h, w = index.shape
    around = np.stack([padded[1 + dy:1 + dy + h, 1 + dx:1 + dx + w] for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
    return (around != index).any(axis=0) & np.all(around > 0, axis=0)


def relative_errors(ours, reference, index):
    """Image mean (per channel, the worst) and per-region luminance, ours / reference - 1."""
    errors = {"image": float(np.max(np.abs(ours.mean(axis=(0, 1)) / reference.mean(axis=(0, 1)) - 1)))}
    ref_regions, our_regions = region_means(reference, index), region_means(ours, index)
    for name, ref in ref_regions.items():
        errors[name] = float(our_regions[name] @ LUMINANCE / (ref @ LUMINANCE) - 1)
    contact = contact_pixels(index)
    errors["contacts"] = float(ours[contact].mean(axis=0) @ LUMINANCE / (reference[contact].mean(axis=0) @ LUMINANCE) - 1)
    return errors


@pytest.fixture(scope="module")
def renders(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("local_cornell")
    scene = glossy_cornell_box()
    reference, index = cycles_reference(scene, tmp, bounces=4, samples=1024)
    configure_vpl(scene, auto_samples=False, use_local=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=64, direct_samples=4, seed=1)
    direct = render_to_exr(scene, tmp / "direct.exr")["VPL Direct"][..., :3]
    passes = {}
    for clamp in (0.0, 0.1, 0.3):
        configure_vpl(scene, auto_samples=False, clamp=clamp, use_local=clamp > 0, **GI)
        passes[clamp] = render_to_exr(scene, tmp / f"clamp_{clamp}.exr")
    return reference, index, direct, passes


def test_global_plus_local_matches_cycles_and_unclamped_vpls(renders):
    reference, index, direct, passes = renders
    unclamped = direct + passes[0.0]["VPL Global"][..., :3]
    assert np.abs(passes[0.0]["VPL Local"]).max() == 0
    for clamp in (0.1, 0.3):
        p = passes[clamp]
        glob, local = p["VPL Global"][..., :3], p["VPL Local"][..., :3]
        np.testing.assert_allclose(p["Combined"][..., :3], p["VPL Direct"][..., :3] + glob + local, rtol=1e-5, atol=1e-7)
        clamped, restored = direct + glob, direct + glob + local
        vs_cycles, vs_unclamped = relative_errors(restored, reference, index), relative_errors(restored, unclamped, index)
        without_local = relative_errors(clamped, reference, index)
        print(f"\nclamp {clamp}: Direct + Global + Local vs Cycles "
              + ", ".join(f"{k} {v:+.4f}" for k, v in vs_cycles.items())
              + "\n  vs unclamped VPLs " + ", ".join(f"{k} {v:+.4f}" for k, v in vs_unclamped.items())
              + "\n  Direct + Global alone vs Cycles " + ", ".join(f"{k} {v:+.4f}" for k, v in without_local.items()))
        assert len(vs_cycles) >= 9
        for name in vs_cycles:
            assert abs(vs_cycles[name]) < TOLERANCE, (clamp, name, vs_cycles[name])
            assert abs(vs_unclamped[name]) < TOLERANCE, (clamp, name, vs_unclamped[name])
        # Global alone is darker where surfaces meet, by more than the noise of the sum.
        assert without_local["contacts"] < vs_cycles["contacts"] - (0.01 if clamp == 0.1 else 0.04)
    assert relative_errors(direct + passes[0.3]["VPL Global"][..., :3], reference, index)["contacts"] < -0.04


def test_raising_the_clamp_moves_energy_from_global_to_local(renders):
    _, _, _, passes = renders
    mean = {clamp: {name: float(p[name][..., :3].mean()) for name in ("VPL Global", "VPL Local")}
            for clamp, p in passes.items()}
    moved = mean[0.1]["VPL Global"] - mean[0.3]["VPL Global"]
    gained = mean[0.3]["VPL Local"] - mean[0.1]["VPL Local"]
    print(f"\nmeans {mean}\nclamp 0.1 -> 0.3: Global loses {moved:.5f}, Local gains {gained:.5f}")
    assert moved > 0.03 * mean[0.1]["VPL Global"]
    assert gained == pytest.approx(moved, rel=0.15)
    total = {clamp: sum(m.values()) for clamp, m in mean.items()}
    assert total[0.3] == pytest.approx(total[0.1], rel=0.01)
    assert total[0.3] == pytest.approx(total[0.0], rel=0.02)
