"""What changed in a scene between two renders of one Session (Session.update's input).

The exporter knows what Blender changed (depsgraph.updates) and says it with a Changes;
the session rebuilds only what depends on it (docs/DESIGN.md 5).
"""
from dataclasses import dataclass


@dataclass(frozen=True)
class Changes:
    """`geometry`: names (Scene.object_names) of the objects whose triangles changed:
    edited, moved, added or removed. The other fields say whether that part of the scene
    changed at all. `everything` (a scene never seen) implies all of them."""
    geometry: frozenset = frozenset()
    materials: bool = False
    lights: bool = False
    camera: bool = False
    world: bool = False
    everything: bool = False

    @classmethod
    def all(cls):
        return cls(everything=True)

    def __or__(self, other):
        """The changes of both edits, one after the other."""
        return Changes(self.geometry | other.geometry, self.materials or other.materials, self.lights or other.lights,
                       self.camera or other.camera, self.world or other.world, self.everything or other.everything)

    @property
    def besides_camera(self):
        """Whether anything but the camera changed (what a kept VPL set depends on)."""
        return bool(self.geometry) or self.materials or self.lights or self.world or self.everything

    @property
    def none(self):
        return not (self.geometry or self.materials or self.lights or self.camera or self.world or self.everything)
