"""Benchmark scenes: a spec names a .blend or an examples/*.py build script, optionally with
a resolution (`path@WxH`); `load()` turns it into a fresh bpy scene.

Importing this module does not import bpy: the orchestrator (run.py) only needs specs and
hashes, the render subprocess (job.py) calls load().
"""
from dataclasses import dataclass
import hashlib
from pathlib import Path

from tools.devenv import REPO, SCENES, load_addon, load_scene_script

# Every default scene is at least MIN_WIDTH pixels wide (issue #20); the Cornell boxes square.
MIN_WIDTH = 320
CORNELL = [f"{SCENES}/mcguire_cornellbox/CornellBox-{name}_setup.blend@320x320"
           for name in ("Original", "Glossy-Floor", "Sphere")]
DEFAULT_SCENES = CORNELL + [
    f"{SCENES}/bitterli_veach_mi/scene.blend@360x240",
    f"{REPO}/examples/door_ajar.py@320x240",
    f"{REPO}/examples/glossy_kitchen.py@320x240",
    f"{REPO}/examples/area_lights_room.py@320x240",
]
QUICK_SCENES = [CORNELL[0], f"{REPO}/examples/door_ajar.py@320x240"]
# The subset of the defaults benchmark (run.py --defaults --subset) when the whole set does
# not fit: the two kinds of scene the 0.5 target names, and the direct-light room.
DEFAULTS_SUBSET = [CORNELL[0], f"{REPO}/examples/door_ajar.py@320x240", f"{REPO}/examples/area_lights_room.py@320x240"]


@dataclass(frozen=True)
class SceneSpec:
    path: Path
    width: int
    height: int

    @property
    def name(self):
        stem = self.path.stem.replace("_setup", "")
        return self.path.parent.name if stem == "scene" else stem

    def scaled(self, factor):
        return SceneSpec(self.path, max(8, round(self.width * factor)), max(8, round(self.height * factor)))

    def file_hash(self):
        """Content hash of the scene file (and, for a build script, of the sibling
        scene_parts.py it may import): references are cached under it."""
        digest = hashlib.sha256(self.path.read_bytes())
        parts = self.path.parent / "scene_parts.py"
        if self.path.suffix == ".py" and parts.is_file():
            digest.update(parts.read_bytes())
        return digest.hexdigest()[:16]


def parse_spec(text, default_width=256):
    """'path[@WxH]' -> SceneSpec. Without a size the width is `default_width` and the height
    follows the scene's own aspect ratio, known only after loading: height 0 means that."""
    path, _, size = text.partition("@")
    path = Path(path).expanduser()
    if not path.is_absolute():
        path = (Path.cwd() / path).resolve()
    if not path.is_file() or path.suffix not in (".blend", ".py"):
        raise ValueError(f"scene '{text}': expected an existing .blend or .py build script")
    if size:
        width, _, height = size.lower().partition("x")
        return SceneSpec(path, int(width), int(height))
    return SceneSpec(path, default_width, 0)


def resolve(spec):
    """A spec with height 0 gets the height from the scene's own aspect ratio (loads it
    into this process's bpy)."""
    if spec.height:
        return spec
    scene = load(spec.path, spec.width, 0, with_addon=False)
    return SceneSpec(spec.path, spec.width, scene.render.resolution_y)


def load(path, width, height, with_addon=True):
    """Open `path` into a fresh Blender state (a .blend as is; a .py by calling its
    build(scene) on an empty factory scene), register the extension (unless told not to:
    Cycles runs need nothing of ours), set the resolution (height 0 keeps the file's
    aspect ratio). Returns the scene."""
    import bpy

    path = Path(path)
    if path.suffix == ".blend":
        bpy.ops.wm.open_mainfile(filepath=str(path))
        scene = bpy.context.scene
    else:
        bpy.ops.wm.read_homefile(use_empty=True, use_factory_startup=True)
        module = load_scene_script(path)
        scene = bpy.context.scene
        module.build(scene)
    if with_addon:
        load_addon()
    render = scene.render
    if height == 0:
        height = max(1, round(width * render.resolution_y / render.resolution_x))
    render.resolution_x, render.resolution_y = width, height
    render.resolution_percentage = 100
    render.pixel_aspect_x = render.pixel_aspect_y = 1
    render.use_border = False
    return scene
