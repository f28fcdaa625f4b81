"""Blender lights -> vpl_engine.scene.Lights, in Cycles' units (docs/BLENDER.md 1).

Emitted colour = light colour x energy x 2^exposure (x blackbody colour when "use
temperature" is on) x the constant Emission of a light node tree.
- Point / spot: intensity I = P / (4 pi) W/sr, `shadow_soft_size` = sphere radius.
  `use_soft_falloff` (Blender 4.1+, default on; absent before: a sphere) -> the core's
  point_soft_falloff: Cycles then renders a disk facing the lit point instead of the
  sphere (irradiance about I cos / (d^2 + r^2) instead of I cos / d^2).
  Spot: cos_half = cos(spot_size / 2); Cycles' light.cpp passes
  spot_smooth = 1 / ((1 - cos_half) * spot_blend) to smoothstep((cos - cos_half) * spot_smooth);
  0 stands for blend 0 (hard edge).
- Area: one-sided (emits along the light's -Z), radiance P / (pi A) with A the area after
  object scale (rectangle size_x * size_y, ellipse pi/4 size_x * size_y); without
  "normalize" Cycles does not divide by the area: radiance P / pi.
- Sun: irradiance = strength, `angle` is the angular diameter.
- The light object's Ray Visibility > Camera (`visible_camera`, off by default for lights
  in Blender 5.0) -> *_visible_camera: Cycles' primary rays skip such lights; mirrors
  and glass still show them.
"""
import math

import numpy as np

from ..vpl_engine import scene as vscene


class LightList:
    """Lights of one export: `add()` each light instance, `build()` -> vscene.Lights."""

    def __init__(self, warnings):
        self._warnings = warnings
        self._notes = {}   # what -> light names
        self._points, self._areas, self._suns = [], [], []
        self._names = {"point": [], "area": [], "sun": []}

    def add(self, light, matrix, name, visible_camera=True, group=-1):
        """Add Blender Light datablock `light` with world matrix (4,4) ndarray;
        `visible_camera` is its object's camera ray visibility, `group` its light group
        index (-1: none)."""
        color = self._emitted_color(light, name)
        kind = light.type
        if kind in {"POINT", "SPOT"}:
            self._add_point(light, matrix, color, name, visible_camera, group)
        elif kind == "AREA":
            # `cycles` is the Cycles add-on's: absent when it is disabled.
            if not getattr(getattr(light, "cycles", None), "is_portal", False):
                self._add_area(light, matrix, color, name, visible_camera, group)
        elif kind == "SUN":
            self._suns.append((_unit(matrix[:3, 2]), color * light.energy, 0.5 * light.angle, group))
            self._names["sun"].append(name)
        else:
            self._note(f"light type {kind}", name)

    def _add_point(self, light, matrix, color, name, visible_camera, group):
        intensity = color * light.energy / (4 * math.pi)
        radius = max(light.shadow_soft_size, 0.0)
        direction, cos_half, smooth = np.array([0.0, 0.0, -1.0]), -1.0, 0.0
        if light.type == "SPOT":
            direction = _unit(-matrix[:3, 2])
            cos_half = math.cos(0.5 * light.spot_size)
            blend = light.spot_blend
            smooth = 1.0 / ((1.0 - cos_half) * blend) if blend > 0 and cos_half < 1 else 0.0
            if light.use_square:
                self._note("square spot lights (rendered round)", name)
            scale = np.linalg.norm(matrix[:3, :3], axis=0)
            if not np.allclose(scale, scale[0], rtol=1e-4):
                self._note("non-uniform spot light scale (cone not squashed)", name)
        soft = bool(getattr(light, "use_soft_falloff", False))
        self._points.append((matrix[:3, 3].copy(), intensity, radius, direction, cos_half, smooth, soft,
                             bool(visible_camera), group))
        self._names["point"].append(name)

    def _add_area(self, light, matrix, color, name, visible_camera, group):
        shape = light.shape
        size_x = light.size
        size_y = light.size if shape in {"SQUARE", "DISK"} else light.size_y
        u = matrix[:3, 0] * (0.5 * size_x)
        v = matrix[:3, 1] * (0.5 * size_y)
        ellipse = shape in {"DISK", "ELLIPSE"}
        area = (math.pi if ellipse else 4.0) * np.linalg.norm(u) * np.linalg.norm(v)
        if area <= 0:
            return
        normal = _unit(-matrix[:3, 2]) if np.linalg.norm(matrix[:3, 2]) > 0 else -_unit(np.cross(u, v))
        normalize = getattr(light, "normalize", True)
        radiance = color * light.energy / (math.pi * (area if normalize else 1.0))
        if light.spread < math.pi - 1e-4:
            self._note("area light spread (rendered 180 degrees)", name)
        self._areas.append((matrix[:3, 3].copy(), u, v, normal, ellipse, radiance, bool(visible_camera), group))
        self._names["area"].append(name)

    def _emitted_color(self, light, name):
        color = np.array(light.color[:3], np.float64) * 2.0 ** getattr(light, "exposure", 0.0)
        if getattr(light, "use_temperature", False):
            color = color * np.array(light.temperature_color[:3], np.float64)
        if light.node_tree is not None and light.use_nodes:
            color = color * self._node_emission(light, name)
        return color

    def _node_emission(self, light, name):
        """Colour x strength of a constant Emission node feeding the light output, else 1."""
        output = light.node_tree.get_output_node("CYCLES")
        if output is None or not output.inputs["Surface"].is_linked:
            return np.ones(3)
        node = output.inputs["Surface"].links[0].from_node
        if node.bl_idname == "ShaderNodeEmission" and not any(s.is_linked for s in node.inputs):
            return np.array(node.inputs["Color"].default_value[:3]) * node.inputs["Strength"].default_value
        self._note("light node trees other than a constant Emission (ignored)", name)
        return np.ones(3)

    def _note(self, what, name):
        self._notes.setdefault(what, set()).add(name)

    def build(self):
        """The Lights arrays; `names` lists points, then areas, then suns."""
        for what, names in sorted(self._notes.items()):
            self._warnings.append(f"{what}: {', '.join(sorted(names))}")
        def column(rows, i, tail):
            return np.array([r[i] for r in rows], np.float64).reshape((len(rows),) + tail)

        def flags(rows, i):
            return np.array([r[i] for r in rows], bool)

        def groups(rows, i):
            return np.array([r[i] for r in rows], np.int32)
        p, a, s = self._points, self._areas, self._suns
        return vscene.Lights(
            point_position=column(p, 0, (3,)), point_intensity=column(p, 1, (3,)), point_radius=column(p, 2, ()),
            point_direction=column(p, 3, (3,)), point_cos_half=column(p, 4, ()), point_spot_smooth=column(p, 5, ()),
            point_soft_falloff=flags(p, 6), point_visible_camera=flags(p, 7),
            area_center=column(a, 0, (3,)), area_u=column(a, 1, (3,)), area_v=column(a, 2, (3,)),
            area_normal=column(a, 3, (3,)), area_ellipse=flags(a, 4), area_visible_camera=flags(a, 6),
            area_radiance=column(a, 5, (3,)), sun_direction=column(s, 0, (3,)), sun_irradiance=column(s, 1, (3,)),
            sun_half_angle=column(s, 2, ()), point_group=groups(p, 8), area_group=groups(a, 7), sun_group=groups(s, 3),
            names=self._names["point"] + self._names["area"] + self._names["sun"])


def _unit(v):
    v = np.asarray(v, np.float64)
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.array([0.0, 0.0, -1.0])
