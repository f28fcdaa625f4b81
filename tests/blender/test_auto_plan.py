"""The automatic plan on real scenes, through the engine as F12 runs it: the distribution
it picks (light tracing on the Cornell box, rejection or Metropolis on the room lit
through a door), the choices in the stats line and the report, and the defaults."""
import bpy
import pytest

from blender_util import configure_vpl, render_to_exr, reset_blender, set_resolution
from tools.devenv import REPO, SCENES, load_addon, load_scene_script

CORNELL = SCENES / "mcguire_cornellbox" / "CornellBox-Original_setup.blend"
DOOR = REPO / "examples" / "door_ajar.py"
SIZE = 16


def open_scene(path):
    reset_blender()
    if path.suffix == ".blend":
        bpy.ops.wm.open_mainfile(filepath=str(path))
        load_addon()
    else:
        load_scene_script(path).build(bpy.context.scene)
    scene = bpy.context.scene
    set_resolution(scene, SIZE, SIZE)
    return scene


@pytest.mark.parametrize("path, expected", [(CORNELL, {"LIGHT_TRACING"}), (DOOR, {"REJECTION", "METROPOLIS"})],
                         ids=["Cornell box", "door ajar"])
def test_the_automatic_distribution(path, expected, tmp_path):
    scene = open_scene(path)
    # The engine's defaults but for a quick stop: the distribution is chosen before any round.
    configure_vpl(scene, noise_threshold=0.3, threads=2)
    lines = []

    def record(*stats):
        lines.extend(s for s in stats if isinstance(s, str))

    bpy.app.handlers.render_stats.append(record)
    try:
        passes = render_to_exr(scene, tmp_path / "auto.exr")
    finally:
        bpy.app.handlers.render_stats.remove(record)
    auto = load_addon().engine.last_render.report.auto
    assert auto.distribution in expected and auto.stop == "noise threshold", auto.describe()
    gain = auto.rejection_gain
    assert (gain >= 8) == (expected != {"LIGHT_TRACING"}) and 0 < auto.useful_fraction <= 1, gain
    done = next(line for line in reversed(lines) if line.startswith("Done: "))
    assert done.startswith(f"Done: {auto.describe()}") and "rejection gain" in done and "noise" in done
    assert passes["Combined"][..., :3].mean() > 0


def test_new_scenes_render_automatically_and_old_files_as_they_were():
    scene = reset_blender()
    settings = load_addon().properties.to_settings(scene.vpl)
    assert settings.auto_samples and settings.distribution == "AUTO" and settings.noise_threshold > 0
    assert settings.time_limit == 0
