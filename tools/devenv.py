"""Development-time access to the extension from the `bpy` module (tests, CLI, bench).

The repository root is the extension root; outside Blender's extension system it is
imported under the package name it has when installed, so relative imports work.
"""
import importlib
import importlib.abc
import importlib.util
import sys
from contextlib import contextmanager
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGE = "vpl_render"
# Test and benchmark scenes made by others (scenes/README.md: authors and licences).
SCENES = REPO / "scenes"


class _SharedCore(importlib.abc.MetaPathFinder, importlib.abc.Loader):
    """Serves `vpl_render.vpl_engine[.x]` as the modules `vpl_engine[.x]` that tests, bench and
    tools import from the repo root, so one process holds one copy of the core (one `Scene`
    class, one set of module globals) under both names. Aliasing this way round keeps the
    bare `vpl_engine` free of bpy: the add-on's __init__ imports bpy, the core never does."""
    CORE = "vpl_engine"
    PREFIX = f"{PACKAGE}.{CORE}"

    def find_spec(self, name, path=None, target=None):
        if name == self.PREFIX or name.startswith(self.PREFIX + "."):
            return importlib.util.spec_from_loader(name, self)
        return None

    def create_module(self, spec):
        module = importlib.import_module(self.CORE + spec.name[len(self.PREFIX):])
        spec.loader_state = module.__spec__
        return module

    def exec_module(self, module):
        # The import system set __spec__ to the alias's; relative imports inside the core
        # (some run lazily) check it against __package__, so the module gets its own back.
        module.__spec__ = module.__spec__.loader_state


def load_addon(register=True):
    """Import the repo as package `vpl_render` (once) and register it (idempotent)."""
    module = sys.modules.get(PACKAGE)
    if module is None:
        sys.meta_path.insert(0, _SharedCore())
        spec = importlib.util.spec_from_file_location(
            PACKAGE, REPO / "__init__.py", submodule_search_locations=[str(REPO)])
        module = importlib.util.module_from_spec(spec)
        sys.modules[PACKAGE] = module
        spec.loader.exec_module(module)
    if register and not getattr(module, "_registered", False):
        module.register()
        module._registered = True
    return module


def unload_addon():
    module = sys.modules.get(PACKAGE)
    if module is not None and getattr(module, "_registered", False):
        module.unregister()
        module._registered = False


@contextmanager
def _on_import_path(folder):
    sys.path.insert(0, str(folder))
    try:
        yield
    finally:
        sys.path.remove(str(folder))


def load_scene_script(path):
    """The module of a scene script (a `build(scene)` function, as in examples/), loaded
    with its own folder on the import path so it can import its sibling modules."""
    path = Path(path).resolve()
    spec = importlib.util.spec_from_file_location(f"scene_script_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    with _on_import_path(path.parent):
        spec.loader.exec_module(module)
    return module
