"""The packaged extension: manifest, `make extension`, install into a throw-away Blender
profile, enable and render there like a user would."""
import os
import subprocess
import sys
import zipfile

import pytest

from blender_util import read_exr
from tools.devenv import REPO

pytestmark = pytest.mark.packaging

BLENDER_EXT = (REPO / ".venv" / "lib" / "python3.11" / "site-packages" / "bpy" / "5.0" / "scripts" / "addons_core"
               / "bl_pkg" / "cli" / "blender_ext.py")
MODULE = "bl_ext.user_default.vpl_render"

INSTALL = """
import sys, bpy
bpy.ops.extensions.package_install_files(filepath=sys.argv[1], repo="user_default", enable_on_install=False)
"""

RENDER = """
import sys, bpy
bpy.ops.preferences.addon_enable(module=sys.argv[1])
bpy.ops.wm.read_homefile(use_empty=True)
scene = bpy.context.scene
mesh = bpy.data.meshes.new("Plane")
mesh.from_pydata([(-2, -2, 0), (2, -2, 0), (2, 2, 0), (-2, 2, 0)], [], [(0, 1, 2, 3)])
scene.collection.objects.link(bpy.data.objects.new("Plane", mesh))
lamp = bpy.data.objects.new("Lamp", bpy.data.lights.new("Lamp", "POINT"))
lamp.data.energy = 100.0
lamp.location = (0, 0, 2)
scene.collection.objects.link(lamp)
camera = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
camera.location = (0, 0, 3)
scene.collection.objects.link(camera)
scene.camera = camera
scene.render.engine = "VPL_RENDER"
scene.vpl.aa_samples, scene.vpl.num_vpls, scene.vpl.vpl_passes = 1, 16, 1
scene.render.resolution_x = scene.render.resolution_y = 8
scene.render.resolution_percentage = 100
img = scene.render.image_settings
img.file_format = "OPEN_EXR"
img.color_depth = "32"
scene.render.filepath = sys.argv[2]
scene.render.use_file_extension = False
bpy.ops.render.render(write_still=True)
engines = [c for c in bpy.types.RenderEngine.__subclasses__() if getattr(c, "bl_idname", "") == "VPL_RENDER"]
print("ENGINE_MODULE", *[c.__module__ for c in engines])
"""


def blender_python(code, *args, profile):
    env = dict(os.environ, BLENDER_USER_RESOURCES=str(profile))
    env.pop("PYTHONPATH", None)
    return subprocess.run([sys.executable, "-c", code, *map(str, args)], cwd=profile, env=env,
                          capture_output=True, text=True, timeout=600)


def test_manifest_validates():
    result = subprocess.run([sys.executable, str(BLENDER_EXT), "validate", str(REPO)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr


@pytest.fixture(scope="module")
def linux_zip():
    result = subprocess.run(["make", "-s", "extension"], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert result.returncode == 0, result.stdout + result.stderr
    path = REPO / "dist" / "vpl_render-0.1.0-linux_x64.zip"
    assert path.is_file()
    return path


def test_zip_holds_the_extension_and_its_linux_wheels_only(linux_zip):
    names = set(zipfile.ZipFile(linux_zip).namelist())
    for required in ("blender_manifest.toml", "__init__.py", "engine.py", "properties.py", "ui/panels.py",
                     "operators/__init__.py", "vpl_engine/pipeline.py", "export/__init__.py", "LICENSE"):
        assert required in names
    wheels = sorted(n for n in names if n.startswith("wheels/"))
    assert len(wheels) == 2 and all("manylinux" in w for w in wheels)
    assert {w.split("-")[2] for w in wheels} == {"cp311", "cp313"}
    top = {n.split("/")[0] for n in names}
    for excluded in (".venv", ".git", ".ci", ".notes", "tests", "bench", "examples", "scenes", "out", "dist", "tools",
                     "docs", "Makefile", "requirements.txt", "pytest.ini", "vpl-render"):
        assert excluded not in top
    assert not any(n.endswith(".pyc") or "__pycache__" in n for n in names)


def test_installs_enables_and_renders_in_a_fresh_profile(linux_zip, tmp_path):
    profile = tmp_path / "profile"
    profile.mkdir()
    installed = blender_python(INSTALL, linux_zip, profile=profile)
    assert installed.returncode == 0, installed.stdout + installed.stderr
    assert (profile / "extensions" / "user_default" / "vpl_render" / "blender_manifest.toml").is_file()

    output = tmp_path / "render.exr"
    rendered = blender_python(RENDER, MODULE, output, profile=profile)
    assert rendered.returncode == 0, rendered.stdout + rendered.stderr
    assert f"ENGINE_MODULE {MODULE}.engine" in rendered.stdout
    # Enabling installed the embreex wheel bundled in the zip into the profile.
    assert (profile / "extensions" / ".local" / "lib" / "python3.11" / "site-packages" / "embreex").is_dir()
    image = read_exr(output)[""]
    assert image.shape == (8, 8, 4)
    assert image[..., :3].mean() > 0.01
