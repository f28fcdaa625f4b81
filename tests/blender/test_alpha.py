"""Alpha against Cycles: a leaf card (an image whose alpha is a leaf) between a lamp and
the floor casts a leaf-shaped shadow and is seen only where the leaf is, with its alpha
from the Principled BSDF's Alpha input, from a Mix Shader with a Transparent BSDF, and
as a constant; the floor under it and the card itself agree per 8x8 block."""
import math

import bpy
import numpy as np
import OpenImageIO as oiio
import pytest

from blender_util import (add_camera, add_light, add_plane, configure_cycles, configure_vpl, diffuse_material,
                          export_scene, render_to_exr, reset_blender, set_resolution)

SIZE = 48
LEAF = 64


def leaf_image(folder):
    """A leaf as users have it: a PNG (straight alpha) of one green, alpha 1 inside an
    ellipse with a notch and 0 outside."""
    y, x = (np.mgrid[0:LEAF, 0:LEAF] + 0.5) / LEAF * 2 - 1
    inside = (x / 0.9) ** 2 + (y / 0.5) ** 2 < 1
    inside &= ~((np.abs(y) < 0.08) & (x > 0.4))
    rgba = np.zeros((LEAF, LEAF, 4), np.uint8)
    rgba[..., 0], rgba[..., 1], rgba[..., 2] = 120, 200, 60
    rgba[..., 3] = np.where(inside, 255, 0)
    path = str(folder / "leaf.png")
    out = oiio.ImageOutput.create(path)
    out.open(path, oiio.ImageSpec(LEAF, LEAF, 4, "uint8"))
    out.write_image(rgba)
    out.close()
    return bpy.data.images.load(path)


def leaf_material(kind, folder):
    mat = bpy.data.materials.new(f"Leaf {kind}")
    tree = mat.node_tree
    tree.nodes.clear()
    out = tree.nodes.new("ShaderNodeOutputMaterial")
    coords = tree.nodes.new("ShaderNodeTexCoord")
    if kind == "constant":
        bsdf = tree.nodes.new("ShaderNodeBsdfPrincipled")
        bsdf.inputs["Base Color"].default_value = (0.2, 0.6, 0.1, 1)
        bsdf.inputs["Alpha"].default_value = 0.35
        tree.links.new(bsdf.outputs[0], out.inputs["Surface"])
        return mat
    tex = tree.nodes.new("ShaderNodeTexImage")
    tex.image = leaf_image(folder)
    tree.links.new(coords.outputs["UV"], tex.inputs["Vector"])
    if kind == "principled":
        bsdf = tree.nodes.new("ShaderNodeBsdfPrincipled")
        tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        tree.links.new(tex.outputs["Alpha"], bsdf.inputs["Alpha"])
        tree.links.new(bsdf.outputs[0], out.inputs["Surface"])
    else:
        diffuse = tree.nodes.new("ShaderNodeBsdfDiffuse")
        transparent = tree.nodes.new("ShaderNodeBsdfTransparent")
        mix = tree.nodes.new("ShaderNodeMixShader")
        tree.links.new(tex.outputs["Color"], diffuse.inputs["Color"])
        tree.links.new(tex.outputs["Alpha"], mix.inputs["Fac"])
        tree.links.new(transparent.outputs[0], mix.inputs[1])
        tree.links.new(diffuse.outputs[0], mix.inputs[2])
        tree.links.new(mix.outputs[0], out.inputs["Surface"])
    return mat


def leaf_scene(kind, folder):
    scene = reset_blender()
    add_plane(scene, size=6, material=diffuse_material((0.8, 0.8, 0.8)), name="Floor")
    card = add_plane(scene, size=1.6, location=(0, 0, 0.6), material=leaf_material(kind, folder), name="Leaf")
    card.data.uv_layers.new(name="UVMap")   # the quad's corners at UV (0, 0) to (1, 1)
    card.rotation_euler = (0.0, math.radians(15), math.radians(20))
    # The lamp low at the side: the shadow falls beside the card, on floor the camera sees.
    add_light(scene, "AREA", (2.6, 0.0, 2.0), (0, math.radians(52), 0), energy=300, size=0.3)
    add_camera(scene, (0, 0, 5), (0, 0, 0), ortho_scale=3.2)
    set_resolution(scene, SIZE, SIZE)
    return scene


def _blocks(image):
    return image[..., :3].reshape(SIZE // 8, 8, SIZE // 8, 8, 3).mean(axis=(1, 3))


@pytest.mark.parametrize("kind", ["principled", "mix_transparent", "constant"])
def test_leaf_card_shadow_matches_cycles(tmp_path, kind):
    scene = leaf_scene(kind, tmp_path)
    configure_cycles(scene, 256, 0)
    scene.cycles.transparent_max_bounces = 8
    reference = render_to_exr(scene, tmp_path / "cycles.exr")["Combined"]
    scene = leaf_scene(kind, tmp_path)
    configure_vpl(scene, auto_samples=False, distribution="LIGHT_TRACING", max_bounces=0, aa_samples=64)
    ours = render_to_exr(scene, tmp_path / "ours.exr")["Combined"]
    assert not [w for w in export_scene().warnings if "alpha" in w or "Transparent" in w]
    ref_blocks, our_blocks = _blocks(reference), _blocks(ours)
    floor_only = ~_card_blocks()
    # The shadow is there, on blocks of floor alone: some far darker than the lit floor.
    lit = ref_blocks.max()
    assert ref_blocks[floor_only].min() < 0.5 * lit
    np.testing.assert_allclose(our_blocks[floor_only], ref_blocks[floor_only], rtol=0.03, atol=0.005 * lit)
    # Blocks showing the card: its cut-out edge is filtered as Cycles filters 8-bit
    # straight-alpha images (associated, in sRGB) only to within a few percent.
    np.testing.assert_allclose(our_blocks[~floor_only], ref_blocks[~floor_only], rtol=0.06, atol=0.005 * lit)


def _card_blocks():
    """(6, 6) bool: the 8x8 blocks in which a camera ray (straight down, orthographic)
    meets the card's quad."""
    scene = export_scene()
    card = np.flatnonzero(np.isin(scene.triangle_object, [scene.object_names.index("Leaf")]))
    corners = scene.vertices[scene.triangles[card]].astype(np.float64)
    x = (np.arange(SIZE) + 0.5) / SIZE * 3.2 - 1.6
    px, py = np.meshgrid(x, -x)
    inside = np.zeros(px.shape, bool)
    for a, b, c in corners:   # point-in-triangle of the projection onto the floor
        def edge(p, q):
            return (q[0] - p[0]) * (py - p[1]) - (q[1] - p[1]) * (px - p[0])
        e = np.stack([edge(a, b), edge(b, c), edge(c, a)])
        inside |= np.all(e >= 0, axis=0) | np.all(e <= 0, axis=0)
    return inside.reshape(SIZE // 8, 8, SIZE // 8, 8).any(axis=(1, 3))
