"""The view layer's light groups -> the core's group indices, as Cycles assigns them.

`ViewLayer.lightgroups` (Blender's own, names in order) are the groups rendered, one
Combined_<name> pass each; `Object.lightgroup` (lights and emissive meshes) and
`World.lightgroup` name an emitter's group. An empty name, or one the view layer does not
list, puts the emitter in no group, as Cycles does: its light is in Combined only.
"""


class LightGroups:
    """The light groups of `view_layer` (None: none); index(name, owner) per emitter."""

    def __init__(self, view_layer, warnings):
        self.names = [group.name for group in view_layer.lightgroups] if view_layer is not None else []
        self._index = {name: i for i, name in enumerate(self.names)}
        self._warnings = warnings
        self._unknown = {}   # group name -> owners

    def index(self, name, owner):
        """The group index of light group `name` set on `owner` (a name, for the warning),
        -1 for none."""
        if not name:
            return -1
        found = self._index.get(name, -1)
        if found < 0:
            self._unknown.setdefault(name, set()).add(owner)
        return found

    def report(self):
        """One warning per light group name the view layer does not have."""
        for name, owners in sorted(self._unknown.items()):
            self._warnings.append(f"light group '{name}' (of {', '.join(sorted(owners))}) is not in the view layer's "
                                  f"light groups: its light is in Combined only")
