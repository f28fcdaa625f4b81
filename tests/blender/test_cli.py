"""`./vpl-render`: Blender's flags over the bpy module, outputs, one-line failures."""
import subprocess

import bpy
import numpy as np
import OpenImageIO as oiio
import pytest

from blender_util import passes_from_exr, read_exr, reset_blender, set_resolution
from tools.cli import CORNELL_BOX, parse_frames, run_script
from tools.devenv import REPO
from vpl_engine.passes import BY_NAME, COMBINED, COMPONENTS, EMISSION, ENVIRONMENT, LIGHT_CATEGORIES, LIGHT_PASSES, PASSES

VPL_RENDER = str(REPO / "vpl-render")
TINY = ["auto_samples=0", "aa_samples=1", "num_vpls=32", "vpl_passes=1", "max_bounces=1"]


def run(args, cwd):
    return subprocess.run([VPL_RENDER, *args], cwd=cwd, capture_output=True, text=True, timeout=300)


def assert_fails_with_one_line(result, *words):
    assert result.returncode == 1, result.stdout + result.stderr
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("vpl-render: error: "), result.stderr
    for word in words:
        assert word in lines[0]


def files_in(folder):
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def blend_file(tmp_path_factory):
    """The Cornell box saved as a 12x12 .blend with a 1..4 frame range."""
    path = tmp_path_factory.mktemp("blend") / "box.blend"
    scene = reset_blender()
    run_script(CORNELL_BOX, scene)
    set_resolution(scene, 12, 12)
    scene.frame_start, scene.frame_end = 1, 4
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    return path


def test_default_renders_the_cornell_box_to_exr_and_png(tmp_path):
    result = run(["--resolution", "16x16", "--", *TINY], tmp_path)
    assert result.returncode == 0, result.stderr
    assert files_in(tmp_path) == ["out/cornell_box.exr", "out/cornell_box.png"]
    passes = passes_from_exr(tmp_path / "out" / "cornell_box.exr")
    assert set(passes) == {spec.name for spec in PASSES if spec.always}   # no data pass flag is on
    assert passes[COMBINED].shape == (16, 16, 4)
    assert passes[COMBINED][..., :3].mean() > 0.01
    np.testing.assert_allclose(passes[COMBINED][..., :3], sum(passes[n] for n in COMPONENTS), rtol=1e-6, atol=1e-7)
    png = oiio.ImageInput.open(str(tmp_path / "out" / "cornell_box.png"))
    assert (png.spec().width, png.spec().height, png.spec().format) == (16, 16, oiio.UINT8)
    png.close()
    assert "Fra:1" in result.stdout and "Saved:" in result.stdout


def test_blend_file_with_blender_flags(tmp_path, blend_file):
    result = run([str(blend_file), "-E", "VPL_RENDER", "-o", "//frames/box_##", "-F", "OPEN_EXR", "-x", "1",
                  "-f", "1,3..4", "--", *TINY], tmp_path)
    assert result.returncode == 0, result.stderr
    frames = blend_file.parent / "frames"
    assert files_in(frames) == ["box_01.exr", "box_03.exr", "box_04.exr"]
    image = read_exr(frames / "box_03.exr")[""]
    assert image.shape == (12, 12, 4) and image[..., :3].mean() > 0.01
    assert files_in(tmp_path) == []   # `//` is the blend file's folder, not the working directory


def test_animation_range_relative_output_and_no_extension(tmp_path, blend_file):
    result = run([str(blend_file), "-o", "anim/f_#", "-F", "PNG", "-x", "0", "-s", "2", "-e", "3", "-a",
                  "--", *TINY], tmp_path)
    assert result.returncode == 0, result.stderr
    assert files_in(tmp_path) == ["anim/f_2", "anim/f_3"]


def test_missing_file_fails_and_writes_nothing(tmp_path):
    result = run([str(tmp_path / "missing.blend"), "-o", str(tmp_path / "x.exr")], tmp_path)
    assert_fails_with_one_line(result, "missing.blend")
    assert files_in(tmp_path) == []


def test_unwritable_output_fails_before_rendering(tmp_path):
    (tmp_path / "file.txt").write_text("not a folder")
    result = run(["-o", str(tmp_path / "file.txt" / "x.png"), "--resolution", "8x8", "--", *TINY], tmp_path)
    assert_fails_with_one_line(result, "file.txt")
    assert files_in(tmp_path) == ["file.txt"]


@pytest.mark.parametrize("setting, words", [("num_vpls=lots", ("num_vpls", "int")),
                                             ("clamp=-1", ("clamp", ">=")),
                                             ("no_such_setting=1", ("no_such_setting",))])
def test_bad_engine_setting_fails_with_its_message(tmp_path, setting, words):
    result = run(["--resolution", "8x8", "--", setting], tmp_path)
    assert_fails_with_one_line(result, *words)
    assert files_in(tmp_path) == []


@pytest.mark.parametrize("flags, words", [(["-E", "NO_SUCH_ENGINE"], ("NO_SUCH_ENGINE", "VPL_RENDER")),
                                          (["-F", "GIF"], ("GIF", "OPEN_EXR")),
                                          (["-x", "2"], ("-x",)),
                                          (["-f", "one"], ("one",))])
def test_bad_flags_fail_with_one_line(tmp_path, flags, words):
    result = run([*flags, "--resolution", "8x8", "--", *TINY], tmp_path)
    assert_fails_with_one_line(result, *words)
    assert files_in(tmp_path) == []


def test_render_error_reported_by_the_engine_fails_and_writes_nothing(tmp_path):
    script = tmp_path / "pano.py"
    script.write_text(f"import sys\nsys.path.insert(0, {str(CORNELL_BOX.parent)!r})\n"
                      "from cornell_box import build as _build\n"
                      "def build(scene):\n"
                      "    _build(scene)\n"
                      "    scene.camera.data.type = 'PANO'\n")
    result = run(["--scene", str(script), "-o", str(tmp_path / "out" / "pano.exr"), "--resolution", "8x8",
                  "--", *TINY], tmp_path)
    assert_fails_with_one_line(result, "panoramic")
    assert files_in(tmp_path) == ["pano.py"]


def test_frame_syntax():
    scene = reset_blender()
    scene.frame_start, scene.frame_end = 10, 20
    assert parse_frames("3", scene) == [3]
    assert parse_frames("1,4..6,9", scene) == [1, 4, 5, 6, 9]
    assert parse_frames("+2,-1", scene) == [12, 19]
    assert parse_frames("6..4", scene) == [6, 5, 4]


def test_light_pass_flags_of_a_blend_file_add_their_passes(tmp_path):
    """Cycles' Diffuse / Glossy / Transmission passes, on in the view layer, go to the
    multilayer EXR as the data passes do, and recombine to Combined."""
    path = tmp_path / "lit.blend"
    scene = reset_blender()
    run_script(CORNELL_BOX, scene)
    set_resolution(scene, 12, 12)
    for name in (*LIGHT_PASSES, EMISSION, ENVIRONMENT):
        setattr(scene.view_layers[0], BY_NAME[name].view_layer_flag, True)
    bpy.ops.wm.save_as_mainfile(filepath=str(path), copy=True)
    result = run([str(path), "-o", str(tmp_path / "lit_#"), "-F", "OPEN_EXR_MULTILAYER", "-f", "1", "--", *TINY],
                 tmp_path)
    assert result.returncode == 0, result.stderr
    passes = passes_from_exr(tmp_path / "lit_1.exr")
    assert set(passes) == {COMBINED, *COMPONENTS, *LIGHT_PASSES, EMISSION, ENVIRONMENT}
    recombined = passes[EMISSION] + passes[ENVIRONMENT] + sum(
        (passes[f"{category} Direct"] + passes[f"{category} Indirect"]) * passes[f"{category} Color"]
        for category in LIGHT_CATEGORIES)
    np.testing.assert_allclose(recombined, passes[COMBINED][..., :3], rtol=1e-4, atol=1e-6)
    assert passes["Diffuse Color"].max() > 0.3
