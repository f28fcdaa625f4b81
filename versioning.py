"""Settings that survive versions: `scene.vpl` of older files brought up to date on load.

A scene stores the version of the settings it was saved with (`scene.vpl.settings_version`;
files from before versioning are version 0, new scenes store SETTINGS_VERSION when saved).
On file load, as Cycles' `do_versions`, and on appending a scene, every scene stored at
an older version goes through the MIGRATIONS after its version, in order, and is then
stamped with SETTINGS_VERSION.

A setting that no longer exists stays in the file as an ID property of the group
(`scene.vpl.get("old_name")`): migrations work on those stored values, so settings a
file never stored keep their (current) defaults. Values the current settings cannot
hold are clamped to the range, or reset to the default, with a warning on the console.
"""
from dataclasses import dataclass, field
import math

import bpy
from bpy.app.handlers import persistent

from .vpl_engine.settings import FIELDS

VERSION_PROPERTY = "settings_version"


@dataclass(frozen=True)
class EnumItems:
    """The items an enum setting had before a version: files store an item's index."""
    old_items: tuple
    renames: dict = field(default_factory=dict)     # old identifier -> new identifier


@dataclass(frozen=True)
class Migration:
    """How the settings of one version differ from those of the version before; applied
    in this order: renames, enum items, conversions (which see the new names), then the
    previous defaults."""
    renames: dict = field(default_factory=dict)      # old setting name -> new name
    enums: dict = field(default_factory=dict)        # setting -> EnumItems
    conversions: dict = field(default_factory=dict)  # setting -> function(old value) -> new value
    # setting -> the value files of the version before render with: set where such a file
    # stored none (a new setting, or one whose default changed), so they render as before.
    previous_defaults: dict = field(default_factory=dict)


# version -> what changed with it: the project's real history only. Users' preset files
# (operators.PRESET_SUBDIR) name settings too and are not migrated: after a rename an old
# one stops at the renamed setting with Blender's "Failed to execute the preset" report.
MIGRATIONS = {
    1: Migration(),   # the first versioned settings: version 0 files need no change
    # Automatic samples and distribution: older files keep their counts and light tracing.
    2: Migration(enums={"distribution": EnumItems(("LIGHT_TRACING", "REJECTION", "METROPOLIS"))},
                 previous_defaults={"auto_samples": False, "distribution": "LIGHT_TRACING"}),
}
SETTINGS_VERSION = max(MIGRATIONS)


def _warn(scene, message):
    print(f"VPL Render: scene '{scene.name}': {message}")


def _setting_value(name, value):
    """(the value setting `name` takes for a stored `value`, what was wrong or None);
    None for the value means the default."""
    spec = FIELDS[name]
    if spec.choices:
        # Enum settings store the item's index; an enum migration gives the identifier.
        if _is_index(value, spec.choices):
            return spec.choices[value], None
        if value in spec.choices:
            return value, None
        return None, f"unknown value {value!r}, set to the default {spec.default}"
    kind = type(spec.default)
    if not isinstance(value, (int, float)) or (isinstance(value, float) and math.isnan(value)):
        return None, f"{value!r} is not a number, set to the default {spec.default}"
    if kind is bool:
        return bool(value), None
    number = round(value) if kind is int else float(value)
    clamped = number
    if spec.minimum is not None:
        clamped = max(clamped, spec.minimum)
    if spec.maximum is not None:
        clamped = min(clamped, spec.maximum)
    if clamped != number:
        return clamped, f"{value!r} is outside {spec.minimum} - {spec.maximum}, clamped to {clamped}"
    return clamped, None


def _is_index(value, items):
    return isinstance(value, int) and not isinstance(value, bool) and 0 <= value < len(items)


def _migrated(scene, stored, version):
    """The stored values {name: value} after the migrations from `version` on."""
    for step in sorted(v for v in MIGRATIONS if version < v <= SETTINGS_VERSION):
        migration = MIGRATIONS[step]
        for old, new in migration.renames.items():
            if old in stored:
                stored[new] = stored.pop(old)
        for name, enum in migration.enums.items():
            if name in stored:
                value = stored[name]
                value = enum.old_items[value] if _is_index(value, enum.old_items) else str(value)
                stored[name] = enum.renames.get(value, value)
        for name, convert in migration.conversions.items():
            if name in stored:
                try:
                    stored[name] = convert(stored[name])
                except (TypeError, ValueError):
                    _warn(scene, f"setting '{name}': cannot convert {stored.pop(name)!r}, set to the default")
        for name, value in migration.previous_defaults.items():
            stored.setdefault(name, value)
    return stored


def migrate(scene):
    """Bring `scene.vpl` from its stored settings version to SETTINGS_VERSION."""
    if scene.library is not None:   # read-only here: migrated when its own file is opened
        return
    props = scene.vpl
    stored = {key: props[key] for key in props.keys()}
    if not stored:
        return   # nothing stored is all defaults, current by definition (stamped on save)
    version = stored.pop(VERSION_PROPERTY, 0)
    if not isinstance(version, int) or isinstance(version, bool):
        _warn(scene, f"unreadable settings version {version!r}, taken as 0")
        version = 0
    if version == SETTINGS_VERSION:
        return
    if version > SETTINGS_VERSION:
        _warn(scene, f"settings version {version} is newer than this VPL Render's ({SETTINGS_VERSION}): "
                     "left as saved")
        return
    old_names = set(stored)
    stored = _migrated(scene, stored, version)
    for name in old_names - set(stored):   # renamed, or back to the default
        del props[name]
    for name in FIELDS.keys() & stored.keys():
        value, problem = _setting_value(name, stored[name])
        if problem:
            _warn(scene, f"setting '{name}': {problem}")
        if value is None:
            props.property_unset(name)
        else:
            setattr(props, name, value)
    setattr(props, VERSION_PROPERTY, SETTINGS_VERSION)


@persistent
def do_versions(_filepath):
    for scene in bpy.data.scenes:
        migrate(scene)


@persistent
def migrate_appended_scenes(import_context):
    for item in import_context.import_items:
        if item.id_type == 'SCENE' and item.id is not None:
            migrate(item.id)


@persistent
def stamp_new_scenes(_filepath):
    """Scenes made in this session hold current settings: say so in the file, so that a
    later load does not take them for version 0."""
    for scene in bpy.data.scenes:
        if scene.library is None and scene.vpl.get(VERSION_PROPERTY) is None:
            setattr(scene.vpl, VERSION_PROPERTY, SETTINGS_VERSION)


def _handlers():
    """(handler list, function); appending has a handler from Blender 4.3 on."""
    handlers = bpy.app.handlers
    pairs = [(handlers.load_post, do_versions), (handlers.save_pre, stamp_new_scenes)]
    if hasattr(handlers, "blend_import_post"):
        pairs.append((handlers.blend_import_post, migrate_appended_scenes))
    return pairs


def register():
    for handlers, function in _handlers():
        if function not in handlers:
            handlers.append(function)


def unregister():
    for handlers, function in _handlers():
        if function in handlers:
            handlers.remove(function)
