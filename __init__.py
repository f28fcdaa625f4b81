"""VPL Render: a Blender render engine for global illumination with virtual point lights.

The extension entry point: registration only. The renderer itself is `vpl_engine/`.
"""
from . import properties, versioning, engine, operators, ui

_MODULES = (properties, versioning, engine, operators, ui)


def register():
    for module in _MODULES:
        module.register()


def unregister():
    for module in reversed(_MODULES):
        module.unregister()
