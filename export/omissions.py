"""What a scene holds that the core does not render, named once per export.

The exporter asks about every mesh object (particle hair), every mesh and light object
(ray visibility, holdout, shadow catcher, light linking: Cycles' object settings the core
does not honour), every material it uses (a shader on the Material Output's Volume
socket) and the world (the World Output's Volume socket); `Omissions.warnings()` turns what was found into one warning line per
kind, naming the objects / materials / worlds, alongside the exporter's warnings for
object types it skips (hair curves, point clouds, volume objects).

Hair is a particle system of type Hair drawn as strands (Render As: Path) whose
particle system modifier is enabled for the depsgraph's mode; hair rendered as objects
or collections reaches the depsgraph as instances and renders. A volume shader counts
when the socket is linked to a node (through reroutes and muted nodes, as the surface).
A material with a volume and no surface shader is transparent in Cycles: the exporter
leaves out the faces that use one (the whole object when all its materials are such).

`LightsInGlass` finds the lamps and emissive objects inside a closed object of smooth
glass (a bulb): the core's shadow rays stop at smooth glass, so they light what is
outside it only by bounce light, where Cycles' caustics light it directly.
"""
import bpy
import numpy as np

from ..vpl_engine.bsdf import ALPHA_DELTA
from .materials import linked_source

# Kind -> the warning's text before the names, in the order the warnings are listed.
_WHAT = {
    "hair": "particle hair is not rendered (the emitting mesh renders without it)",
    "volume": "volume shaders are not rendered (the surface renders without them; faces whose material has "
              "only a volume are left out, their surface being transparent)",
    "world volume": "world volume shaders are not rendered (the world's background renders without it)",
    "visibility": "ray visibility is ignored (rendered as seen by every ray; only a light's Camera visibility "
                  "is honoured)",
    "holdout": "holdout is ignored (rendered as an ordinary object)",
    "shadow catcher": "shadow catcher is ignored (rendered as an ordinary object)",
    "light linking": "light and shadow linking are ignored (every light lights and shadows everything)",
}
# Object > Visibility > Ray Visibility flags the core does not honour (a light's Camera it does;
# Volume Scatter does not matter without volumes).
_RAY_VISIBILITY = ("visible_camera", "visible_diffuse", "visible_glossy", "visible_transmission", "visible_shadow")


class Omissions:
    """The unrendered parts found in one export; each object / material asked about once."""

    def __init__(self):
        self._found = {kind: set() for kind in _WHAT}
        self._objects = set()   # pointers of the original objects asked about
        self._materials = {}  # material pointer -> material()'s answer

    def add_object(self, obj, original, show_particles, render_mode):
        """Evaluated mesh or light object `obj` (its original datablock `original`; whether
        the depsgraph shows its particles; a render or a viewport depsgraph), asked about
        once per object: particle hair, and the settings the core ignores."""
        key = original.as_pointer()
        if key in self._objects:
            return
        self._objects.add(key)
        name = f"'{original.name}'"
        if obj.type == "MESH" and show_particles and self._has_hair(obj, render_mode):
            self._found["hair"].add(name)
        flags = _RAY_VISIBILITY[1:] if obj.type == "LIGHT" else _RAY_VISIBILITY
        if not all(getattr(obj, flag, True) for flag in flags):
            self._found["visibility"].add(name)
        if obj.type == "MESH" and obj.is_holdout:   # (lights say they are shadow catchers: meaningless)
            self._found["holdout"].add(name)
        if obj.type == "MESH" and obj.is_shadow_catcher:
            self._found["shadow catcher"].add(name)
        linking = getattr(obj, "light_linking", None)
        if linking is not None and (linking.receiver_collection is not None or linking.blocker_collection is not None):
            self._found["light linking"].add(name)

    @staticmethod
    def _has_hair(obj, render_mode):
        """Particle hair drawn as strands, its particle system modifier enabled for the mode."""
        if not obj.particle_systems:
            return False
        for modifier in obj.modifiers:
            if modifier.type != "PARTICLE_SYSTEM":
                continue
            if not (modifier.show_render if render_mode else modifier.show_viewport):
                continue
            settings = modifier.particle_system.settings
            if settings is not None and settings.type == "HAIR" and settings.render_type == "PATH":
                return True
        return False

    def material(self, material):
        """A volume shader on `material`'s active Material Output: None (none, or no
        material), "volume" (beside a surface shader) or "volume only" (no surface
        shader: Cycles' surface is then transparent)."""
        if material is None:
            return None
        key = (material.original or material).as_pointer()
        if key not in self._materials:
            answer = None
            output = _output(material.node_tree)
            if _linked(output, "Volume"):
                answer = "volume" if _linked(output, "Surface") else "volume only"
                self._found["volume"].add(f"'{material.name}'")
            self._materials[key] = answer
        return self._materials[key]

    def world(self, world):
        if world is None:
            return
        tree = world.node_tree
        if bpy.app.version < (5, 0, 0) and not world.use_nodes:
            return
        if _linked(_output(tree), "Volume"):
            self._found["world volume"].add(f"'{world.name}'")

    def warnings(self):
        """One line per kind found: '<what>: 'name', 'name'' (names sorted)."""
        return [f"{_WHAT[kind]}: {', '.join(sorted(names))}" for kind, names in self._found.items() if names]


def _output(tree):
    """The output node Cycles uses (target All or Cycles), or None."""
    return None if tree is None else tree.get_output_node("CYCLES")


def _linked(output, name):
    socket = None if output is None else output.inputs.get(name)
    return socket is not None and linked_source(socket) is not None


# Directions of the parity rays (not along the axes, so that they rarely graze an edge
# of an axis-aligned mesh) and how many must find the point inside.
_RAYS = np.array([(1, 0.0137, 0.0071), (-1, 0.0093, -0.0119), (0.0111, 1, 0.0063), (-0.0087, -1, 0.0131),
                  (0.0059, -0.0127, 1), (-0.0101, 0.0077, -1)], np.float64)
_RAYS /= np.linalg.norm(_RAYS, axis=1, keepdims=True)
_INSIDE_VOTES = 4
# Glass triangles tested per NumPy batch (each batch is (triangles, rays) pairs).
_BATCH = 1 << 16


class LightsInGlass:
    """`warnings(scene)`: the warning naming each point, spot or area light, and each
    emissive object, inside a closed object of smooth glass (vpl_engine.Scene `scene`).
    Shadow rays stop at smooth glass, so the core lights what is outside the glass from
    such an emitter only by bounce light, where Cycles' caustics light it directly. The answer is kept
    while the glass triangles and the emitters are those of the previous call (an edit
    elsewhere in the scene does not test them again)."""

    def __init__(self):
        self._key, self._found = None, []

    def warnings(self, scene):
        gathered = _glass_and_emitters(scene)
        if gathered is None:
            self._key, self._found = None, []
            return []
        points, names, corners, objects = gathered
        key = (points.tobytes(), corners.tobytes(), objects.tobytes(), tuple(names),
               tuple(scene.object_names[i] for i in np.unique(objects)))
        if key != self._key:
            self._key, self._found = key, _enclosed(points, names, corners, objects, scene.object_names)
        return smooth_glass_warnings(self._found)


def _glass_and_emitters(scene):
    """(emitter points (E,3) float64, their names, corners (G,3,3) float32 and object
    indices (G,) of the smooth glass triangles), or None without glass or emitters."""
    materials = scene.materials
    if not len(scene.triangles) or not len(materials):
        return None
    smooth = ((materials.transmission > 0) & (np.square(materials.roughness) < ALPHA_DELTA)
              & (materials.roughness_texture < 0))
    glass = smooth[scene.triangle_material]
    if not glass.any():
        return None
    lights = scene.lights
    points = [lights.point_position.astype(np.float64), lights.area_center.astype(np.float64)]
    names = list(lights.names[:lights.num_points + lights.num_areas])
    emissive = np.any(materials.emission > 0, axis=1) & ~smooth
    lit = emissive[scene.triangle_material]
    if lit.any():   # one point per emissive object: the mean of its emitting triangles' centres
        owner = scene.triangle_object[lit]
        centres = scene.vertices[scene.triangles[lit]].astype(np.float64).mean(axis=1)
        counts = np.bincount(owner)
        sums = np.stack([np.bincount(owner, centres[:, k], minlength=len(counts)) for k in range(3)], axis=1)
        emitters = np.flatnonzero(counts)
        points.append(sums[emitters] / counts[emitters, None])
        names += [scene.object_names[i] for i in emitters]
    points = np.concatenate(points).reshape(-1, 3)
    if not len(points):
        return None
    return points, names, scene.vertices[scene.triangles[glass]], scene.triangle_object[glass]


def _enclosed(points, names, corners, objects, object_names):
    """[(emitter name, glass object name)] of the emitters inside a glass object."""
    found = []
    for obj in np.unique(objects):
        mine = corners[objects == obj].astype(np.float64)
        lo, hi = mine.reshape(-1, 3).min(axis=0), mine.reshape(-1, 3).max(axis=0)
        near = np.flatnonzero(np.all((points >= lo) & (points <= hi), axis=1)
                              & (np.array(names, object) != object_names[obj]))
        if len(near):
            found += [(names[i], object_names[obj]) for i in near[_inside(points[near], mine)]]
    return found


def smooth_glass_warnings(found):
    """The warning line of _enclosed's answer (none if it is empty)."""
    if not found:
        return []
    pairs = ", ".join(f"'{light}' in '{glass}'" for light, glass in sorted(set(found)))
    return [f"lights inside smooth glass light what is outside it only by bounce light (shadow rays stop at "
            f"smooth glass; rough glass lets their light through): {pairs}"]


def _inside(points, corners):
    """(P,) bool: whether most parity rays from each point cross the triangles (T,3,3)
    an odd number of times.

    Moller-Trumbore with the ray direction d fixed: u, v and t of a triangle are affine
    in the ray origin o (u = (d x e2).(o - a) / det, v = (e1 x d).(o - a) / det,
    t = (e1 x e2).(o - a) / det), so all points are tested at once by matrix products."""
    crossings = np.zeros((len(_RAYS), len(points)), np.int64)
    for start in range(0, len(corners), _BATCH):
        a, b, c = (corners[start:start + _BATCH, k] for k in range(3))
        e1, e2 = b - a, c - a
        normal = np.cross(e1, e2)
        for r, d in enumerate(_RAYS):
            pu = np.cross(d, e2)
            det = np.einsum("tj,tj->t", pu, e1)
            usable = np.abs(det) > 1e-300
            inv = np.where(usable, 1.0 / np.where(usable, det, 1.0), 0.0)[:, None]
            pu, pv, pt = pu * inv, np.cross(e1, d) * inv, normal * inv
            u = points @ pu.T - np.einsum("tj,tj->t", pu, a)
            v = points @ pv.T - np.einsum("tj,tj->t", pv, a)
            t = points @ pt.T - np.einsum("tj,tj->t", pt, a)
            hit = usable & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
            crossings[r] += hit.sum(axis=1)
    return np.sum(crossings % 2 == 1, axis=0) >= _INSIDE_VOTES
