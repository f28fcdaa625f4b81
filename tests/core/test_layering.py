"""The layers of docs/DESIGN.md 1, read from the source: the core (vpl_engine/) never imports
Blender's modules, and Embree is reached through vpl_engine/accel.py only."""
import ast

from tools.devenv import REPO

CORE = REPO / "vpl_engine"
BLENDER_MODULES = {"bpy", "mathutils", "gpu", "bmesh"}
EMBREE, EMBREE_MODULE = "embreex", CORE / "accel.py"


def imports(path):
    """(line, top-level module) of each absolute import in the file, at any depth (lazy
    imports in functions too), including `importlib.import_module("x")` / `__import__("x")`."""
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name.partition(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
            yield node.lineno, node.module.partition(".")[0]
        elif (isinstance(node, ast.Call) and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)
              and getattr(node.func, "id", getattr(node.func, "attr", None)) in ("import_module", "__import__")):
            yield node.lineno, node.args[0].value.partition(".")[0]


def core_imports():
    for path in sorted(CORE.rglob("*.py")):
        for line, module in imports(path):
            yield f"{path.relative_to(REPO)}:{line}", path, module


def test_the_core_never_imports_blender():
    found = [f"{where} imports {module}" for where, _, module in core_imports() if module in BLENDER_MODULES]
    assert not found, "vpl_engine/ must run without Blender:\n" + "\n".join(found)


def test_only_accel_imports_embree():
    found = [where for where, path, module in core_imports() if module == EMBREE and path != EMBREE_MODULE]
    assert not found, f"{EMBREE} outside {EMBREE_MODULE.relative_to(REPO)} (go through its Accel):\n" + "\n".join(found)
    assert EMBREE in {module for _, module in imports(EMBREE_MODULE)}   # the scan does see imports
