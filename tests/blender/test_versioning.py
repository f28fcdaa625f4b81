"""Settings that survive versions: old .blend files are migrated on load (versioning.py).

The project has renamed no setting yet, so the rename, enum and rescale cases register a
migration for the test only (a version 2 on top of the real table) and save a real .blend
as that older VPL Render would have: the old values as raw ID properties of `scene.vpl`."""
import subprocess

import bpy
import pytest

from blender_util import read_exr, reset_blender, set_resolution
from tools.cli import CORNELL_BOX, run_script
from tools.devenv import REPO, load_addon, unload_addon
from vpl_engine.settings import FIELDS

VERSION = "settings_version"


@pytest.fixture
def versioning():
    return load_addon().versioning


@pytest.fixture
def version_2(versioning, monkeypatch):
    """Registers `migration` as version 2, the current one, for this test."""
    def register(migration):
        monkeypatch.setitem(versioning.MIGRATIONS, 2, migration)
        monkeypatch.setattr(versioning, "SETTINGS_VERSION", 2)
    return register


def store(scene, version, **values):
    """`scene.vpl` holding `values` as raw ID properties, as VPL Render at settings
    `version` saved them (0: no version stored, as before versioning)."""
    for name, value in values.items():
        scene.vpl[name] = value
    if version:
        scene.vpl[VERSION] = version
    return scene


def save_and_open(versioning, path):
    """Save the open file as it is (the save handler would stamp unversioned scenes as
    current) and open it again: -> {scene name: scene}."""
    bpy.app.handlers.save_pre.remove(versioning.stamp_new_scenes)
    try:
        bpy.ops.wm.save_as_mainfile(filepath=str(path))
    finally:
        bpy.app.handlers.save_pre.append(versioning.stamp_new_scenes)
    bpy.ops.wm.open_mainfile(filepath=str(path))
    return {scene.name: scene for scene in bpy.data.scenes}


def stored(scene):
    return {key: scene.vpl[key] for key in scene.vpl.keys()}


def another_value(name):
    """A valid value of setting `name` other than its default."""
    spec = FIELDS[name]
    if spec.choices:
        return spec.choices[(spec.choices.index(spec.default) + 1) % len(spec.choices)]
    if isinstance(spec.default, bool):
        return not spec.default
    if isinstance(spec.default, int):
        return spec.default + 1 if spec.default < spec.maximum else spec.default - 1
    return (spec.default + spec.maximum) / 2


# ---------------------------------------------------------------------- the version itself
def test_new_scenes_have_the_current_version_and_saved_files_store_it(versioning, tmp_path):
    scene = reset_blender()
    assert scene.vpl.settings_version == versioning.SETTINGS_VERSION == max(versioning.MIGRATIONS)
    # Not a render setting (Settings are FIELDS), not drawn, not animatable.
    assert VERSION not in FIELDS
    rna = scene.vpl.bl_rna.properties[VERSION]
    assert rna.is_hidden and not rna.is_animatable
    bpy.data.scenes.new("Made Later")
    path = tmp_path / "new.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    assert {s.name: s.vpl.get(VERSION) for s in bpy.data.scenes} == {
        "Scene": versioning.SETTINGS_VERSION, "Made Later": versioning.SETTINGS_VERSION}


def test_the_version_handlers_come_and_go_with_the_add_on(versioning):
    handlers = bpy.app.handlers
    pairs = [(handlers.load_post, versioning.do_versions), (handlers.save_pre, versioning.stamp_new_scenes),
             (handlers.blend_import_post, versioning.migrate_appended_scenes)]
    try:
        unload_addon()
        assert not any(function in handler_list for handler_list, function in pairs)
    finally:
        load_addon()
    assert all(handler_list.count(function) == 1 for handler_list, function in pairs)


# ---------------------------------------------------------------------- the real history
def test_a_file_without_a_version_loads_with_every_setting_as_saved(versioning, tmp_path):
    scene = reset_blender()
    for name in FIELDS:
        setattr(scene.vpl, name, another_value(name))
    # An enum is stored as its index: in a file of that time, in the item list of that time.
    scene.vpl["distribution"] = versioning.MIGRATIONS[2].enums["distribution"].old_items.index("METROPOLIS")
    saved = dict({name: getattr(scene.vpl, name) for name in FIELDS}, distribution="METROPOLIS")
    assert VERSION not in stored(scene)   # saved without the stamp, as before versioning
    scene = save_and_open(versioning, tmp_path / "version0.blend")["Scene"]
    assert {name: getattr(scene.vpl, name) for name in FIELDS} == saved
    assert all(saved[name] != FIELDS[name].default for name in FIELDS)
    assert stored(scene)[VERSION] == versioning.SETTINGS_VERSION


def test_files_from_before_automatic_samples_render_their_counts_with_their_distribution(versioning, tmp_path):
    """Version 2 made automatic samples and the automatic distribution the defaults: a
    version 1 file keeps its counts, and its distribution (light tracing, the old default,
    where it stored none; its stored item otherwise, from the old item list)."""
    scene = reset_blender()
    store(scene, 1, aa_samples=8)
    other = bpy.data.scenes.new("Rejection")
    store(other, 1, distribution=1)   # REJECTION in version 1's items, LIGHT_TRACING in today's
    scenes = save_and_open(versioning, tmp_path / "version1.blend")
    first, second = scenes["Scene"].vpl, scenes["Rejection"].vpl
    assert (first.auto_samples, first.distribution, first.aa_samples) == (False, "LIGHT_TRACING", 8)
    assert (second.auto_samples, second.distribution) == (False, "REJECTION")
    new = bpy.data.scenes.new("New").vpl
    assert new.auto_samples and new.distribution == "AUTO"


def test_out_of_range_and_unreadable_old_values_are_clamped_or_reset_with_a_warning(versioning, tmp_path, capsys):
    store(reset_blender(), 0, aa_samples=100_000, filter_width=-3.0, max_bounces="eight", distribution=7,
          num_vpls=2048.6, use_local=1)
    scene = save_and_open(versioning, tmp_path / "bad.blend")["Scene"]
    vpl = scene.vpl
    assert (vpl.aa_samples, vpl.filter_width, vpl.num_vpls, vpl.use_local) == (4096, pytest.approx(0.01), 2049, True)
    assert vpl.max_bounces == FIELDS["max_bounces"].default and "max_bounces" not in stored(scene)
    assert vpl.distribution == FIELDS["distribution"].default and "distribution" not in stored(scene)
    load_addon().properties.to_settings(vpl)   # the engine takes them (SettingsError otherwise)
    warnings = [line for line in capsys.readouterr().out.splitlines() if line.startswith("VPL Render: ")]
    assert len(warnings) == 4
    for name, words in (("aa_samples", "clamped to 4096"), ("filter_width", "clamped to 0.01"),
                        ("max_bounces", "set to the default 4"), ("distribution", "unknown value '7'")):
        assert any(f"scene 'Scene': setting '{name}'" in line and words in line for line in warnings), name


def test_a_file_from_a_newer_version_is_left_as_saved(versioning, tmp_path, capsys):
    store(reset_blender(), versioning.SETTINGS_VERSION + 5, aa_samples=100_000, future_setting=3)
    scene = save_and_open(versioning, tmp_path / "newer.blend")["Scene"]
    assert stored(scene) == {"aa_samples": 100_000, "future_setting": 3, VERSION: versioning.SETTINGS_VERSION + 5}
    assert f"settings version {versioning.SETTINGS_VERSION + 5} is newer" in capsys.readouterr().out


# ---------------------------------------------------------------------- a migration registered for the test
def test_a_renamed_setting_is_read_from_its_old_name(versioning, version_2, tmp_path):
    version_2(versioning.Migration(renames={"old_clamp": "clamp"}))
    store(reset_blender(), 1, old_clamp=0.37, aa_samples=8)
    scene = save_and_open(versioning, tmp_path / "rename.blend")["Scene"]
    assert scene.vpl.clamp == pytest.approx(0.37, rel=1e-6)
    assert stored(scene).keys() == {"clamp", "aa_samples", VERSION} and scene.vpl.aa_samples == 8
    assert scene.vpl.settings_version == 2
    # Saved again, the file is current: loading it changes nothing.
    scene = save_and_open(versioning, tmp_path / "rename.blend")["Scene"]
    assert stored(scene) == {"clamp": pytest.approx(0.37, rel=1e-6), "aa_samples": 8, VERSION: 2}


def test_a_file_at_the_current_version_is_not_migrated(versioning, version_2, tmp_path):
    version_2(versioning.Migration(renames={"old_clamp": "clamp"}, conversions={"aa_samples": lambda n: 2 * n}))
    store(reset_blender(), 2, old_clamp=0.37, aa_samples=8)
    scene = save_and_open(versioning, tmp_path / "current.blend")["Scene"]
    assert stored(scene) == {"old_clamp": pytest.approx(0.37), "aa_samples": 8, VERSION: 2}


def test_renamed_enum_items_are_read_from_the_old_item_list(versioning, version_2, tmp_path, capsys):
    # Files store an enum's item index: in the old list COMPENSATION came first.
    version_2(versioning.Migration(enums={"local_method": versioning.EnumItems(
        old_items=("COMPENSATION", "TILES"), renames={"COMPENSATION": "KOLLIG_KELLER"})}))
    store(reset_blender(), 1, local_method=0)
    for name, index in (("Tiles", 1), ("Garbage", 9)):
        store(bpy.data.scenes.new(name), 1, local_method=index)
    scenes = save_and_open(versioning, tmp_path / "enum.blend")
    assert {name: scene.vpl.local_method for name, scene in scenes.items()} == {
        "Scene": "KOLLIG_KELLER", "Tiles": "TILES", "Garbage": "TILES"}
    assert "scene 'Garbage': setting 'local_method': unknown value '9'" in capsys.readouterr().out


def test_a_rescaled_setting_is_converted_then_clamped_to_its_range(versioning, version_2, tmp_path, capsys):
    # As if `clamp` had been a tenth of what it is now.
    version_2(versioning.Migration(conversions={"clamp": lambda old: old * 10}))
    store(reset_blender(), 1, clamp=0.5)
    store(bpy.data.scenes.new("Strong"), 1, clamp=20.0)
    store(bpy.data.scenes.new("Unset"), 1, aa_samples=2)
    scenes = save_and_open(versioning, tmp_path / "rescale.blend")
    assert scenes["Scene"].vpl.clamp == pytest.approx(5.0)
    assert scenes["Strong"].vpl.clamp == pytest.approx(100.0)   # 200 is above the range
    assert "clamp" not in stored(scenes["Unset"])   # not stored: the current default stays
    assert "scene 'Strong': setting 'clamp': 200.0 is outside 0.0 - 100.0, clamped to 100.0" in capsys.readouterr().out


def test_an_appended_scene_is_migrated(versioning, version_2, tmp_path):
    version_2(versioning.Migration(renames={"old_clamp": "clamp"}))
    store(reset_blender(), 1, old_clamp=0.37).name = "Old"
    path = tmp_path / "library.blend"
    save_and_open(versioning, path)
    reset_blender()
    bpy.ops.wm.append(directory=f"{path}/Scene/", filename="Old")
    old = bpy.data.scenes["Old"]
    assert old.vpl.clamp == pytest.approx(0.37, rel=1e-6) and "old_clamp" not in stored(old)
    assert old.vpl.settings_version == 2


# ---------------------------------------------------------------------- the command line
def test_vpl_render_migrates_the_file_it_renders(versioning, tmp_path):
    """./vpl-render opens the file with wm.open_mainfile: the load handler runs there too.
    A filter width of 50 (outside the range) would stop the render with a SettingsError."""
    scene = reset_blender()
    run_script(CORNELL_BOX, scene)
    set_resolution(scene, 8, 8)
    store(scene, 0, filter_width=50.0)
    path = tmp_path / "old.blend"
    save_and_open(versioning, path)
    result = subprocess.run([str(REPO / "vpl-render"), str(path), "-o", str(tmp_path / "frame_#"), "-F", "OPEN_EXR",
                             "-x", "1", "-f", "1", "--", "aa_samples=1", "num_vpls=16", "vpl_passes=1", "max_bounces=1"],
                            cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    assert "setting 'filter_width': 50.0 is outside 0.01 - 10.0, clamped to 10.0" in result.stdout
    assert read_exr(tmp_path / "frame_1.exr")[""].shape == (8, 8, 4)
