"""A NumPy evaluator of shader node graphs at many shading points at once.

`Evaluator(points).socket(input_socket)` evaluates what feeds an input socket at every
point: floats as (N,), colours and vectors as (N, 3). The formulas are Cycles' (its
svm/ kernel nodes). Points carry what the texture-coordinate nodes read; for the world
(export/world.py) a point is a direction D leaving the scene: Generated and Object are
D, Normal is -D, as in Cycles' background shader setup, and an Environment Texture
without a Vector input looks up D. For a material input baked into a texture
(export/materials.py) a point is a texel of UV space: UV coordinates only, which an
Image Texture without a Vector input reads too.

A node the evaluator does not know raises Unsupported naming it, so the caller can fall
back (the world is then baked by Cycles itself) instead of rendering it wrong.

A graph that needs the surface's Generated coordinates cannot be baked over UV space:
`Program` freezes it (every node setting, socket value and image copied out of Blender)
into a callable the core evaluates at its hits (vpl_engine/bsdf.py), with their UVs and
Generated coordinates, on any thread and without Blender's data. Fresnel and Layer
Weight read the view (Cycles' sd->wi and sd->N), which only the hits have: a graph with
them is a Program too.
"""
from dataclasses import dataclass

import numpy as np

from ..vpl_engine import bsdf
from . import noise
from .materials import linked_source
from .textures import LUMINANCE

COLOR_TYPES = {"RGBA", "VECTOR"}


class Unsupported(Exception):
    """A node (or a node setting) outside what the evaluator knows; str() names it."""


@dataclass
class Points:
    """N shading points: what the Generated, Object, Normal and UV coordinates and the
    Color Attribute read,
    (N,3) each or None where the points have none; camera_ray says whether the rays are
    camera rays (Light Path "Is Camera Ray"). The view, which Fresnel and Layer Weight
    read (bsdf.PROGRAM_ATTRIBUTES): `incoming` (N,3) towards the viewer (Cycles' sd->wi),
    `shading_normal` (N,3) world space on its side (sd->N), `backfacing` (N,) bool."""
    generated: np.ndarray = None
    object: np.ndarray = None
    normal: np.ndarray = None
    uv: np.ndarray = None
    color: np.ndarray = None       # the render colour attribute, linear RGB
    camera_ray: bool = False
    incoming: np.ndarray = None
    shading_normal: np.ndarray = None
    backfacing: np.ndarray = None

    def __len__(self):
        return len(next(a for a in (self.generated, self.object, self.normal, self.uv, self.color, self.incoming)
                        if a is not None))


def _constant(value, socket_type, n):
    """A socket's default value at every point: (N,) or (N,3)."""
    a = np.asarray(value, np.float64)
    if socket_type in COLOR_TYPES:
        return np.broadcast_to(a[:3] if a.ndim else np.full(3, float(a)), (n, 3)).copy()
    return np.full(n, float(a if a.ndim == 0 else a[:3].mean()))


def _convert(value, from_type, to_type):
    """Per-point values between socket types, as Cycles' implicit conversions: a colour
    read as a float is its luminance, a vector its average, a float read as a colour or
    vector repeats in each channel."""
    if to_type in COLOR_TYPES:
        return value if value.ndim == 2 else np.repeat(value[:, None], 3, axis=1)
    if value.ndim == 1:
        return value
    return value @ LUMINANCE.astype(np.float64) if from_type == "RGBA" else value.mean(axis=1)


def _default(socket):
    value = getattr(socket, "default_value", 0.0)
    try:
        return np.array(value[:], np.float64)
    except TypeError:
        return np.float64(value)


def _bilinear(rgba, u, v, closest, wrap_v=False):
    """Image (H, W, C) top-down at texture coordinates (u, v) (v up), wrapped in u,
    clamped in v (or wrapped, an Image Texture's Repeat); texel centres at (i + 0.5) / W
    as Cycles; bilinear as the core's textures, or the closest texel."""
    if not closest:
        return bsdf.bilinear(rgba, u, v, wrap_v)
    h, w = rgba.shape[:2]
    x, y = u * w - 0.5, (1.0 - v) * h - 0.5     # the texel grid, texel centres at integers
    xi = np.floor(x + 0.5).astype(np.int64) % w
    yi = np.floor(y + 0.5).astype(np.int64)
    return rgba[yi % h if wrap_v else np.clip(yi, 0, h - 1), xi]


def _equirectangular_uv(d):
    """Cycles' direction_to_equirectangular (camera/projection.h)."""
    length = np.maximum(np.linalg.norm(d, axis=1), 1e-300)
    u = (np.arctan2(d[:, 1], d[:, 0]) - np.pi) / (-2 * np.pi)
    v = (np.arccos(np.clip(d[:, 2] / length, -1, 1)) - np.pi) / (-np.pi)
    return u, v


def _mirror_ball_uv(d):
    """Cycles' direction_to_mirrorball."""
    d = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
    x, y, z = d[:, 0], d[:, 1] - 1.0, d[:, 2]
    div = 2.0 * np.sqrt(np.maximum(-0.5 * y, 0.0))
    div = np.where(div > 0, div, 1.0)
    return 0.5 * (x / div + 1.0), 0.5 * (z / div + 1.0)


def _blend(kind, fac, a, b):
    """Cycles' svm_mix (color.h) for the blend modes worlds and materials use most."""
    f = fac[:, None]
    if kind == "MIX":
        return (1 - f) * a + f * b
    if kind == "ADD":
        return a + f * b
    if kind == "MULTIPLY":
        return a * ((1 - f) + f * b)
    if kind == "SUBTRACT":
        return a - f * b
    if kind == "SCREEN":
        return 1 - ((1 - f) + f * (1 - b)) * (1 - a)
    if kind == "DIVIDE":
        return np.where(b != 0, (1 - f) * a + f * a / np.where(b != 0, b, 1.0), a)
    if kind == "DIFFERENCE":
        return (1 - f) * a + f * np.abs(a - b)
    if kind == "DARKEN":
        return (1 - f) * a + f * np.minimum(a, b)
    if kind == "LIGHTEN":
        return (1 - f) * a + f * np.maximum(a, b)
    if kind == "OVERLAY":
        return np.where(a < 0.5, a * ((1 - f) + 2 * f * b), 1 - ((1 - f) + 2 * f * (1 - b)) * (1 - a))
    raise Unsupported(f"Mix blend mode {kind}")


def _math(op, a, b, c):
    """Cycles' svm_math (math_util.h) for the common operations."""
    safe_b = np.where(b != 0, b, 1.0)
    table = {
        "ADD": lambda: a + b, "SUBTRACT": lambda: a - b, "MULTIPLY": lambda: a * b,
        "DIVIDE": lambda: np.where(b != 0, a / safe_b, 0.0),
        "MULTIPLY_ADD": lambda: a * b + c,
        "POWER": lambda: np.where((a >= 0) | (np.floor(b) == b),
                                  np.power(np.where(a == 0, 0.0, np.abs(a)), b) * np.where((a < 0) & (np.mod(b, 2) == 1), -1, 1), 0.0),
        "LOGARITHM": lambda: np.where((a > 0) & (b > 0), np.log(np.maximum(a, 1e-300)) / np.log(np.where(b > 0, b, 2.0)), 0.0),
        "SQRT": lambda: np.where(a > 0, np.sqrt(np.maximum(a, 0)), 0.0),
        "ABSOLUTE": lambda: np.abs(a), "MINIMUM": lambda: np.minimum(a, b), "MAXIMUM": lambda: np.maximum(a, b),
        "LESS_THAN": lambda: (a < b).astype(np.float64), "GREATER_THAN": lambda: (a > b).astype(np.float64),
        "SIGN": lambda: np.sign(a), "ROUND": lambda: np.floor(a + 0.5), "FLOOR": lambda: np.floor(a),
        "CEIL": lambda: np.ceil(a), "FRACT": lambda: a - np.floor(a),
        "MODULO": lambda: np.where(b != 0, np.fmod(a, safe_b), 0.0),
        "SINE": lambda: np.sin(a), "COSINE": lambda: np.cos(a), "TANGENT": lambda: np.tan(a),
        "EXPONENT": lambda: np.exp(a),
    }
    if op not in table:
        raise Unsupported(f"Math operation {op}")
    with np.errstate(all="ignore"):
        return table[op]()


class Evaluator:
    """Evaluates node-graph inputs at `points` (Points). `textures.linear_rgba(image)`
    gives images in scene-linear RGBA. `uses_points` turns True once a value depended
    on the points (a constant world needs one pixel); `uses_light_path` once a Light
    Path output was read."""

    def __init__(self, points, textures):
        self.points = points
        self.n = len(points)
        self.textures = textures
        self.uses_points = False
        self.uses_light_path = False
        self.uses_view = False     # a Fresnel or Layer Weight read the view
        self._cache = {}

    def socket(self, socket):
        """Value of an input socket: its link's source, else its own default."""
        source = linked_source(socket)
        if source is None:
            return _constant(_default(socket), socket.type, self.n)
        return _convert(self.output(source), source.type, socket.type)

    def output(self, out):
        key = (out.node.name, out.identifier)
        if key not in self._cache:
            handler = _HANDLERS.get(out.node.bl_idname)
            if handler is None:
                raise Unsupported(out.node.bl_label or out.node.bl_idname)
            self._cache[key] = handler(self, out.node, out)
        return self._cache[key]

    def input(self, node, name):
        return self.socket(node.inputs[name])

    # ------------------------------------------------------------ coordinates
    def generated(self):
        return self._attribute("generated", "Generated coordinates")

    def object_coordinates(self):
        return self._attribute("object", "Object coordinates")

    def normal(self):
        return self._attribute("normal", "Normal coordinates")

    def uv(self):
        return self._attribute("uv", "UV coordinates")

    def color(self):
        return self._attribute("color", "Color Attribute")

    def view(self):
        """(cosine of the incoming direction to the shading normal (N,), backfacing (N,))."""
        incoming = self._attribute("incoming", "the view direction")
        normal = self._attribute("shading_normal", "the view direction")
        self.uses_view = True
        return np.sum(incoming * normal, axis=1), self._attribute("backfacing", "the view direction")

    def _attribute(self, name, what):
        value = getattr(self.points, name)
        if value is None:
            raise Unsupported(f"{what} (not known where this input is evaluated)")
        self.uses_points = True
        return value


def _value(ev, node, out):
    return _constant(_default(node.outputs[0]), "VALUE", ev.n)


def _rgb(ev, node, out):
    return _constant(_default(node.outputs[0]), "RGBA", ev.n)


def _tex_coord(ev, node, out):
    if out.name == "Generated":
        return ev.generated()
    if out.name == "Object":
        p = ev.object_coordinates()
        if node.object is not None:
            inverse = np.linalg.inv(np.array(node.object.matrix_world, np.float64))
            p = p @ inverse[:3, :3].T + inverse[:3, 3]
        return p
    if out.name == "Normal":
        return ev.normal()
    if out.name == "UV":
        return ev.uv()
    raise Unsupported(f"Texture Coordinate output {out.name}")


def _uv_map(ev, node, out):
    if node.uv_map:
        raise Unsupported(f"UV Map '{node.uv_map}' (only the active render UV map)")
    return ev.uv()


def _mapping(ev, node, out):
    v = ev.input(node, "Vector")
    kind = node.vector_type
    location = ev.input(node, "Location") if kind in ("POINT", "TEXTURE") else 0.0
    rotation = ev.input(node, "Rotation")
    scale = ev.input(node, "Scale")
    if np.ptp(rotation, axis=0).max() > 0:
        raise Unsupported("Mapping with a varying rotation")
    r = _euler_xyz(rotation[0])
    with np.errstate(divide="ignore", invalid="ignore"):
        safe_div = lambda a, b: np.where(b != 0, a / np.where(b != 0, b, 1.0), 0.0)   # noqa: E731
        if kind == "POINT":
            return (v * scale) @ r.T + location
        if kind == "TEXTURE":
            return safe_div((v - location) @ r, scale)
        if kind == "VECTOR":
            return (v * scale) @ r.T
        w = safe_div(v, scale) @ r.T
        return w / np.maximum(np.linalg.norm(w, axis=1, keepdims=True), 1e-300)


def _euler_xyz(angles):
    """Rotation matrix of Blender's XYZ Euler angles: Rz Ry Rx."""
    (cx, cy, cz), (sx, sy, sz) = np.cos(angles), np.sin(angles)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def _environment(ev, node, out):
    if node.image is None:
        # Cycles renders a missing image magenta.
        return _constant([1.0, 0.0, 1.0], "RGBA", ev.n) if out.name == "Color" else np.ones(ev.n)
    d = ev.input(node, "Vector") if node.inputs["Vector"].is_linked else ev.generated()
    u, v = _equirectangular_uv(d) if node.projection == "EQUIRECTANGULAR" else _mirror_ball_uv(d)
    rgba = _bilinear(ev.textures.linear_rgba(node.image), u, v, node.interpolation == "Closest")
    return rgba[:, :3].astype(np.float64) if out.name == "Color" else rgba[:, 3].astype(np.float64)


def _image(ev, node, out):
    if node.projection != "FLAT":
        raise Unsupported(f"Image Texture projection {node.projection}")
    if node.extension != "REPEAT":
        raise Unsupported(f"Image Texture extension {node.extension.title()}")
    if node.image is None:
        return _constant([1.0, 0.0, 1.0], "RGBA", ev.n) if out.name == "Color" else np.ones(ev.n)
    uvw = ev.input(node, "Vector") if node.inputs["Vector"].is_linked else ev.uv()
    rgba = _bilinear(ev.textures.linear_rgba(node.image), uvw[:, 0], uvw[:, 1], node.interpolation == "Closest",
                     wrap_v=True)
    return rgba[:, :3].astype(np.float64) if out.name == "Color" else rgba[:, 3].astype(np.float64)


def _gradient(ev, node, out):
    p = ev.input(node, "Vector") if node.inputs["Vector"].is_linked else ev.generated()
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    kind = node.gradient_type
    if kind == "LINEAR":
        t = x
    elif kind == "QUADRATIC":
        t = np.maximum(x, 0.0) ** 2
    elif kind == "EASING":
        r = np.clip(x, 0.0, 1.0)
        t = 3 * r * r - 2 * r * r * r
    elif kind == "DIAGONAL":
        t = 0.5 * (x + y)
    elif kind == "RADIAL":
        t = np.arctan2(y, x) / (2 * np.pi) + 0.5
    else:
        r = np.maximum(0.999999 - np.sqrt(x * x + y * y + z * z), 0.0)
        t = r * r if kind == "QUADRATIC_SPHERE" else r
    t = np.clip(t, 0.0, 1.0)
    return np.repeat(t[:, None], 3, axis=1) if out.name == "Color" else t


def _mix(ev, node, out):
    kind = node.data_type
    fac_socket = node.inputs[0]
    if kind == "VECTOR" and node.factor_mode == "NON_UNIFORM":
        raise Unsupported("Mix (vector) with a non-uniform factor")
    fac = ev.socket(fac_socket)
    if node.clamp_factor:
        fac = np.clip(fac, 0.0, 1.0)
    names = {"FLOAT": ("A", "B", 2, 3), "VECTOR": ("A", "B", 4, 5), "RGBA": ("A", "B", 6, 7)}[kind]
    a = ev.socket(node.inputs[names[2]])
    b = ev.socket(node.inputs[names[3]])
    if kind == "FLOAT":
        return (1 - fac) * a + fac * b
    if kind == "VECTOR":
        return (1 - fac[:, None]) * a + fac[:, None] * b
    result = _blend(node.blend_type, fac, a, b)
    return np.clip(result, 0.0, 1.0) if node.clamp_result else result


def _mix_rgb(ev, node, out):
    fac = np.clip(ev.input(node, "Fac"), 0.0, 1.0)
    result = _blend(node.blend_type, fac, ev.input(node, "Color1"), ev.input(node, "Color2"))
    return np.clip(result, 0.0, 1.0) if node.use_clamp else result


def _math_node(ev, node, out):
    a, b, c = (ev.socket(s) for s in node.inputs[:3])
    result = _math(node.operation, a, b, c)
    return np.clip(result, 0.0, 1.0) if node.use_clamp else result


def _vector_math(ev, node, out):
    a, b, c = (ev.socket(node.inputs[i]) for i in range(3))
    scale = ev.socket(node.inputs[3])
    op = node.operation
    length = lambda x: np.linalg.norm(x, axis=1)   # noqa: E731
    vector = {
        "ADD": lambda: a + b, "SUBTRACT": lambda: a - b, "MULTIPLY": lambda: a * b,
        "DIVIDE": lambda: np.where(b != 0, a / np.where(b != 0, b, 1.0), 0.0),
        "MULTIPLY_ADD": lambda: a * b + c, "SCALE": lambda: a * scale[:, None],
        "NORMALIZE": lambda: a / np.where(length(a) > 0, length(a), 1.0)[:, None],
        "ABSOLUTE": lambda: np.abs(a), "MINIMUM": lambda: np.minimum(a, b), "MAXIMUM": lambda: np.maximum(a, b),
        "CROSS_PRODUCT": lambda: np.cross(a, b),
    }
    scalar = {"DOT_PRODUCT": lambda: np.sum(a * b, axis=1), "LENGTH": lambda: length(a),
              "DISTANCE": lambda: length(a - b)}
    if op in vector:
        return vector[op]() if out.name == "Vector" else np.zeros(ev.n)
    if op in scalar:
        return scalar[op]() if out.name == "Value" else np.zeros((ev.n, 3))
    raise Unsupported(f"Vector Math operation {op}")


def _separate(ev, node, out):
    if node.bl_idname == "ShaderNodeSeparateColor" and node.mode != "RGB":
        raise Unsupported(f"Separate Color mode {node.mode}")
    v = ev.socket(node.inputs[0])
    return v[:, [o.identifier for o in node.outputs].index(out.identifier)]


def _combine(ev, node, out):
    if node.bl_idname == "ShaderNodeCombineColor" and node.mode != "RGB":
        raise Unsupported(f"Combine Color mode {node.mode}")
    return np.stack([ev.socket(s) for s in node.inputs[:3]], axis=1)


def _color_ramp(ev, node, out):
    ramp = node.color_ramp
    if ramp.color_mode != "RGB" or ramp.interpolation not in ("LINEAR", "CONSTANT", "EASE"):
        raise Unsupported(f"Color Ramp ({ramp.color_mode}, {ramp.interpolation})")
    t = np.clip(ev.input(node, "Fac"), 0.0, 1.0)
    stops = sorted(((e.position, tuple(e.color)) for e in ramp.elements), key=lambda s: s[0])
    pos = np.array([s[0] for s in stops])
    col = np.array([s[1] for s in stops], np.float64)
    right = np.clip(np.searchsorted(pos, t, side="right"), 1, max(len(pos) - 1, 1))
    left = right - 1
    if len(pos) == 1:
        value = np.broadcast_to(col[0], (ev.n, 4))
    else:
        span = np.where(pos[right] > pos[left], pos[right] - pos[left], 1.0)
        f = np.clip((t - pos[left]) / span, 0.0, 1.0)
        f = np.where(t < pos[0], 0.0, np.where(t > pos[-1], 1.0, f))
        if ramp.interpolation == "CONSTANT":
            f = np.where(t >= pos[right], 1.0, 0.0)
        elif ramp.interpolation == "EASE":
            f = f * f * (3 - 2 * f)
        value = (1 - f)[:, None] * col[left] + f[:, None] * col[right]
    return value[:, :3] if out.name == "Color" else value[:, 3]


def _invert(ev, node, out):
    fac = ev.input(node, "Fac")[:, None]
    c = ev.input(node, "Color")
    return (1 - fac) * c + fac * (1 - c)


def _gamma(ev, node, out):
    c = ev.input(node, "Color")
    g = ev.input(node, "Gamma")[:, None]
    return np.where(c > 0, np.power(np.maximum(c, 0), g), c)


def _bright_contrast(ev, node, out):
    c = ev.input(node, "Color")
    bright = ev.input(node, "Bright")[:, None]
    contrast = ev.input(node, "Contrast")[:, None]
    a = 1 + contrast
    b = bright - contrast * 0.5
    return np.maximum(a * c + b, 0.0)


def _checker(ev, node, out):
    """Cycles' svm_checker."""
    p = ev.input(node, "Vector") if node.inputs["Vector"].is_linked else ev.generated()
    p = (p * ev.input(node, "Scale")[:, None] + 0.000001) * 0.999999
    i = np.abs(np.floor(p).astype(np.int64)) % 2
    fac = ((i[:, 0] == i[:, 1]) == i[:, 2].astype(bool)).astype(np.float64)
    if out.name == "Fac":
        return fac
    return np.where(fac[:, None] == 1.0, ev.input(node, "Color1"), ev.input(node, "Color2"))


def _rgb_to_hsv(c):
    cmax, cmin = c.max(axis=1), c.min(axis=1)
    delta = cmax - cmin
    s = np.where(cmax != 0, delta / np.where(cmax != 0, cmax, 1.0), 0.0)
    safe = np.where(delta != 0, delta, 1.0)
    r, g, b = ((cmax[:, None] - c) / safe[:, None]).T
    h = np.where(c[:, 0] == cmax, b - g, np.where(c[:, 1] == cmax, 2.0 + r - b, 4.0 + g - r)) / 6.0
    h = np.where(h < 0, h + 1.0, h)
    return np.stack([np.where(s != 0, h, 0.0), s, cmax], axis=1)


def _hsv_to_rgb(hsv):
    h, s, v = hsv.T
    h = np.where(h == 1.0, 0.0, h) * 6.0
    i = np.floor(h)
    f = h - i
    p, q, t = v * (1 - s), v * (1 - s * f), v * (1 - s * (1 - f))
    choices = [np.stack(c, axis=1) for c in ((v, t, p), (q, v, p), (p, v, t), (p, q, v), (t, p, v), (v, p, q))]
    rgb = np.select([i[:, None] == k for k in range(5)], choices[:5], choices[5])
    return np.where((s != 0)[:, None], rgb, v[:, None])


def _hue_saturation(ev, node, out):
    """Cycles' svm_node_hsv."""
    color = ev.input(node, "Color")
    hsv = _rgb_to_hsv(color)
    hsv[:, 0] = np.mod(hsv[:, 0] + ev.input(node, "Hue") + 0.5, 1.0)
    hsv[:, 1] = np.clip(hsv[:, 1] * ev.input(node, "Saturation"), 0.0, 1.0)
    hsv[:, 2] = hsv[:, 2] * ev.input(node, "Value")
    fac = ev.input(node, "Fac")[:, None]
    return np.maximum(fac * _hsv_to_rgb(hsv) + (1 - fac) * color, 0.0)


def _map_range(ev, node, out):
    """Cycles' svm_node_map_range for floats."""
    if node.data_type != "FLOAT":
        raise Unsupported(f"Map Range of {node.data_type.lower()}s")
    value = ev.socket(node.inputs[0])
    from_min, from_max, to_min, to_max = (ev.socket(node.inputs[i]) for i in range(1, 5))
    span = from_max - from_min
    f = np.where(span != 0, (value - from_min) / np.where(span != 0, span, 1.0), 0.0)
    kind = node.interpolation_type
    if kind == "STEPPED":
        steps = ev.socket(node.inputs[5])
        f = np.where(steps > 0, np.floor(f * (steps + 1)) / np.where(steps > 0, steps, 1.0), 0.0)
    elif kind in ("SMOOTHSTEP", "SMOOTHERSTEP"):
        f = np.clip(f, 0.0, 1.0)
        f = f * f * (3 - 2 * f) if kind == "SMOOTHSTEP" else f * f * f * (f * (f * 6 - 15) + 10)
    result = to_min + f * (to_max - to_min)
    if node.clamp and kind in ("LINEAR", "STEPPED"):
        result = np.clip(result, np.minimum(to_min, to_max), np.maximum(to_min, to_max))
    return result


def _rgb_curves(ev, node, out):
    """RGB Curves through a 1024-entry table of Blender's own curve evaluation (C, then
    R, G, B of each channel), mixed by Fac."""
    x, (combined, *channels) = _curve_tables(node)
    color = ev.input(node, "Color")
    out_color = np.empty_like(color)
    for c, table in enumerate(channels):
        after_c = np.interp(np.clip(color[:, c], 0, 1), x, combined)
        out_color[:, c] = np.interp(np.clip(after_c, 0, 1), x, table)
    fac = ev.input(node, "Fac")[:, None]
    return fac * out_color + (1 - fac) * color


def _curve_tables(node):
    """(x (1024,), [C, R, G, B] tables) of an RGB Curves node (a frozen one keeps its own)."""
    if hasattr(node, "curve_tables"):
        return node.curve_tables
    mapping = node.mapping
    mapping.initialize()
    x = np.linspace(0.0, 1.0, 1024)
    return x, [np.array([mapping.evaluate(mapping.curves[k], float(t)) for t in x]) for k in (3, 0, 1, 2)]


def _noise(ev, node, out):
    """Cycles' Noise Texture, 3D fBM (export/noise.py)."""
    if node.noise_dimensions != "3D" or node.noise_type != "FBM":
        raise Unsupported(f"Noise Texture ({node.noise_dimensions}, {node.noise_type.replace('_', ' ').lower()})")
    p = ev.input(node, "Vector") if node.inputs["Vector"].is_linked else ev.generated()
    value, color = noise.noise_texture(p, ev.input(node, "Scale"), ev.input(node, "Detail"),
                                       ev.input(node, "Roughness"), ev.input(node, "Lacunarity"),
                                       ev.input(node, "Distortion"), node.normalize)
    return color if out.name == "Color" else value


def _voronoi(ev, node, out):
    """Cycles' Voronoi Texture, 3D F1 (export/noise.py)."""
    if node.voronoi_dimensions != "3D" or node.feature != "F1" or node.distance not in noise.VORONOI_METRICS:
        raise Unsupported(f"Voronoi Texture ({node.voronoi_dimensions}, {node.feature}, {node.distance.lower()})")
    if out.name not in ("Distance", "Color"):
        raise Unsupported(f"Voronoi Texture {out.name} output")
    p = ev.input(node, "Vector") if node.inputs["Vector"].is_linked else ev.generated()
    distance, color = noise.voronoi_texture(
        p, ev.input(node, "Scale"), ev.input(node, "Detail"), ev.input(node, "Roughness"),
        ev.input(node, "Lacunarity"), ev.input(node, "Randomness"), node.distance, node.normalize)
    return distance if out.name == "Distance" else color


def _wave(ev, node, out):
    """Cycles' Wave Texture (export/noise.py)."""
    p = ev.input(node, "Vector") if node.inputs["Vector"].is_linked else ev.generated()
    fac = noise.wave_texture(p * ev.input(node, "Scale")[:, None], node.wave_type, node.bands_direction,
                             node.rings_direction, node.wave_profile, ev.input(node, "Distortion"),
                             ev.input(node, "Detail"), ev.input(node, "Detail Scale"),
                             ev.input(node, "Detail Roughness"), ev.input(node, "Phase Offset"))
    return np.repeat(fac[:, None], 3, axis=1) if out.name == "Color" else fac


def _color_attribute(ev, node, out):
    """The render colour attribute (whatever layer the node names: the one exported)."""
    if out.name != "Color":
        raise Unsupported("Color Attribute alpha")
    return ev.color()


def _view_cosine(ev, node):
    if node.inputs["Normal"].is_linked:
        raise Unsupported(f"{node.bl_label} with a Normal input")
    return ev.view()


def _fresnel_cos(cos, eta):
    """Cycles' fresnel_dielectric_cos: the dielectric Fresnel of |cos| (1 under total
    internal reflection)."""
    return bsdf.fresnel_dielectric(np.abs(cos), eta)[0]


def _fresnel(ev, node, out):
    """Cycles' svm_node_fresnel: the IOR inverted on back faces."""
    cos, backfacing = _view_cosine(ev, node)
    eta = np.maximum(ev.input(node, "IOR"), 1e-5)
    return _fresnel_cos(cos, np.where(backfacing, 1.0 / eta, eta))


def _layer_weight(ev, node, out):
    """Cycles' svm_node_layer_weight: Fresnel of the IOR 1 / (1 - blend) (inverted on
    back faces), or Facing 1 - |cos|^e, e = 2 blend below 0.5, 0.5 / (1 - blend) above."""
    cos, backfacing = _view_cosine(ev, node)
    blend = ev.input(node, "Blend")
    if out.name == "Fresnel":
        eta = np.maximum(1.0 - blend, 1e-5)
        return _fresnel_cos(cos, np.where(backfacing, eta, 1.0 / eta))
    clamped = np.clip(blend, 0.0, 1.0 - 1e-5)
    exponent = np.where(clamped < 0.5, 2.0 * clamped, 0.5 / (1.0 - clamped))
    facing = np.abs(cos)
    return 1.0 - np.where(blend != 0.5, np.power(facing, exponent), facing)


def view_probe(n):
    """The view attributes of `n` probe points whose incoming directions are
    cosine-distributed about the normal +z (stratified), front-facing: their mean of a
    view-dependent value is its cosine-weighted average over the view, 2 int f(mu) mu dmu."""
    mu = np.sqrt((np.arange(n) + 0.5) / n)
    phi = np.random.default_rng(1).random(n) * 2 * np.pi
    sin = np.sqrt(1 - mu * mu)
    return {"incoming": np.stack([sin * np.cos(phi), sin * np.sin(phi), mu], axis=1),
            "shading_normal": np.tile([0.0, 0.0, 1.0], (n, 1)), "backfacing": np.zeros(n, bool)}


def _light_path(ev, node, out):
    ev.uses_light_path = True
    if out.name == "Is Camera Ray":
        return np.full(ev.n, 1.0 if ev.points.camera_ray else 0.0)
    raise Unsupported(f"Light Path output {out.name}")


_HANDLERS = {
    "ShaderNodeValue": _value, "ShaderNodeRGB": _rgb, "ShaderNodeTexCoord": _tex_coord,
    "ShaderNodeMapping": _mapping, "ShaderNodeTexEnvironment": _environment, "ShaderNodeTexImage": _image,
    "ShaderNodeTexGradient": _gradient, "ShaderNodeMix": _mix, "ShaderNodeMixRGB": _mix_rgb,
    "ShaderNodeMath": _math_node, "ShaderNodeVectorMath": _vector_math,
    "ShaderNodeSeparateXYZ": _separate, "ShaderNodeSeparateColor": _separate,
    "ShaderNodeCombineXYZ": _combine, "ShaderNodeCombineColor": _combine,
    "ShaderNodeValToRGB": _color_ramp, "ShaderNodeInvert": _invert, "ShaderNodeGamma": _gamma,
    "ShaderNodeBrightContrast": _bright_contrast, "ShaderNodeLightPath": _light_path,
    "ShaderNodeUVMap": _uv_map, "ShaderNodeTexChecker": _checker, "ShaderNodeHueSaturation": _hue_saturation,
    "ShaderNodeMapRange": _map_range, "ShaderNodeRGBCurve": _rgb_curves, "ShaderNodeVertexColor": _color_attribute,
    "ShaderNodeTexNoise": _noise, "ShaderNodeTexVoronoi": _voronoi,
    "ShaderNodeTexWave": _wave, "ShaderNodeFresnel": _fresnel, "ShaderNodeLayerWeight": _layer_weight,
}


# ---------------------------------------------------------------- frozen graphs
class _Frozen:
    """A frozen node, socket or link: plain attributes, compared by identity (as Blender's
    sockets are by linked_source)."""

    def __init__(self, **attributes):
        self.__dict__.update(attributes)


class _Sockets(list):
    """A node's frozen sockets, found by index, identifier or name as Blender's."""

    def __getitem__(self, key):
        if isinstance(key, str):
            for socket in self:   # Blender finds sockets by identifier, then by name
                if socket.identifier == key:
                    return socket
            for socket in self:
                if socket.name == key:
                    return socket
            raise KeyError(key)
        return list.__getitem__(self, key)


class _Images:
    """The Evaluator's `textures` for frozen graphs: images carry their own pixels."""

    @staticmethod
    def linear_rgba(image):
        return image.rgba


_SIMPLE_PROPERTIES = {"BOOLEAN", "INT", "FLOAT", "STRING", "ENUM"}


def freeze(out, textures):
    """A copy of the graph upstream of output socket `out` (its frozen twin returned) in
    plain Python objects with the attributes the handlers read: no Blender data left."""
    nodes, sockets = {}, {}

    def socket_of(socket, node):
        key = socket.as_pointer()
        if key not in sockets:
            value = getattr(socket, "default_value", None)
            if value is not None and not isinstance(value, (int, float, str)):
                value = tuple(value)
            sockets[key] = _Frozen(name=socket.name, identifier=socket.identifier, type=socket.type,
                                           default_value=value, is_linked=False, links=[], node=node)
        return sockets[key]

    def node_of(node):
        key = node.as_pointer()
        if key in nodes:
            return nodes[key]
        frozen = nodes[key] = _Frozen(bl_idname=node.bl_idname, bl_label=node.bl_label, name=node.name,
                                              mute=node.mute)
        for prop in node.bl_rna.properties:
            if prop.type in _SIMPLE_PROPERTIES and prop.identifier != "rna_type":
                value = getattr(node, prop.identifier)
                setattr(frozen, prop.identifier, value if isinstance(value, (int, float, str, bool)) else tuple(value))
        image = getattr(node, "image", None)
        frozen.image = None if image is None else _Frozen(rgba=textures.linear_rgba(image), size=tuple(image.size))
        obj = getattr(node, "object", None)
        frozen.object = None if obj is None else _Frozen(matrix_world=np.array(obj.matrix_world, np.float64))
        ramp = getattr(node, "color_ramp", None)
        if ramp is not None:
            frozen.color_ramp = _Frozen(
                color_mode=ramp.color_mode, interpolation=ramp.interpolation,
                elements=[_Frozen(position=e.position, color=tuple(e.color)) for e in ramp.elements])
        if node.bl_idname == "ShaderNodeRGBCurve":
            frozen.curve_tables = _curve_tables(node)
        frozen.inputs = _Sockets(socket_of(socket, frozen) for socket in node.inputs)
        frozen.outputs = _Sockets(socket_of(socket, frozen) for socket in node.outputs)
        frozen.internal_links = [_Frozen(from_socket=socket_of(link.from_socket, frozen),
                                                 to_socket=socket_of(link.to_socket, frozen))
                                 for link in node.internal_links]
        for socket, twin in zip(node.inputs, frozen.inputs):
            twin.is_linked = socket.is_linked
            twin.links = [_Frozen(is_muted=link.is_muted, is_valid=link.is_valid,
                                          from_socket=socket_of(link.from_socket, node_of(link.from_node)))
                          for link in socket.links]
        return frozen

    return socket_of(out, node_of(out.node))


class Program:
    """A material input's node graph, frozen, evaluated at surface points: called with
    uv (N,2) and the points' attributes (vpl_engine.bsdf.PROGRAM_ATTRIBUTES: Generated
    and Object coordinates, the colour attribute, the view) it gives (N,3) values (a
    float input repeated in each channel). `pixels`-free stand-in of a
    vpl_engine.scene.Texture in Materials.textures. probe() checks it, once: `mean` (3,)
    is then its average over the probe points, for the uses that cannot vary per point,
    and `reads_view` whether it depends on the view (Fresnel, Layer Weight)."""

    def __init__(self, out, textures, want, name):
        self.name = name
        self._root = freeze(out, textures)
        self._want = want
        self.mean = None
        self.reads_view = False

    def __call__(self, uv, attributes):
        return self._run(uv, attributes)[0]

    def probe(self, uv, attributes):
        """Evaluate at probe points (Unsupported if the graph needs more), keeping `mean`
        and `reads_view`."""
        value, ev = self._run(uv, attributes)
        self.mean, self.reads_view = value.mean(axis=0), ev.uses_view

    def _run(self, uv, attributes):
        uv = np.asarray(uv, np.float64)
        uvw = np.concatenate([uv[:, :2], np.zeros((len(uv), 1))], axis=1)
        ev = Evaluator(Points(uv=uvw, **{name: attributes.get(name) for name in bsdf.PROGRAM_ATTRIBUTES}), _Images)
        value = ev.output(self._root)
        if self._want == "color":
            return _convert(value, self._root.type, "RGBA"), ev
        return np.repeat(_convert(value, self._root.type, "VALUE")[:, None], 3, axis=1), ev
