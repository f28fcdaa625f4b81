"""Blender materials -> vpl_engine.scene.Materials entries.

The surface shader reached from the active Material Output (target All or Cycles) is
reduced to the core's BSDF (vpl_engine/bsdf.py): Lambert diffuse + one GGX lobe (tint x a
Fresnel that is Schlick's, the exact dielectric one or F82-tint per merged closure, with
Cycles' Multiscatter GGX energy preservation) + a dielectric lobe of weight
`transmission` (smooth or rough GGX by the roughness; it holds its own exact Fresnel
reflection, and tints what it refracts by `transmission_tint`) + emission.

Supported closures: Principled BSDF, Diffuse BSDF, Glossy BSDF (Cycles' Glossy is GGX with
a colour tint and no Fresnel: tint = colour, f0 = 1; Multiscatter GGX with Fss = the
colour), Glass BSDF (the dielectric lobe:
Cycles tints its reflection and refraction by the colour; here the reflection by the
colour's largest channel, the refraction by the colour; so Multiscatter GGX's
multi-bounce tint, the colour in Cycles, is colour / largest channel here: the same when
a channel is 1), Emission, Transparent BSDF, and Mix Shader / Add Shader of those, through
reroutes and muted nodes. Inputs may be
constant, an RGB / Value node, or an Image Texture through the UVs (Base Color / Color,
Roughness, Metallic per texel; elsewhere its average). Any other node graph on an input
is evaluated over UV space into a texture when it needs nothing but UVs (export/nodes.py:
checkers, gradients, colour ramps, mixes, maths ... of the UVs and of images) and then
used like an image; on Base Color / Color, Roughness, Metallic, a Bump's height and a
Normal Map's colour, one that also needs the Generated or Object coordinates or the
Color Attribute is frozen into a nodes.Program the core evaluates at its hits
(docs/ALGORITHMS.md 15), as is one with Fresnel or Layer Weight, which read the view
there; on other inputs those become their cosine-weighted average over the view (named);
anything else on an input used per texel is baked by Cycles over the object's UVs
(material_bake.py; the material then has a row per object), and without UVs, or
elsewhere, named and rendered as the socket's value.

Mix Shader: a constant factor merges the two closures into one (below). A factor that
varies, an image or a node graph baked over UVs or a program (Fresnel, Layer Weight, a
noise mask ...), makes the material a mix of two Materials rows of their own (mix_first,
mix_second, after its row; nested Mixes too, up to MAX_MIX_DEPTH levels) that the core
merges per point by the same rules (bsdf.params_at); the material's own row is their
constant merge at the factor's mean, which stands in for what cannot vary per point:
emission (named where the two differ), alpha (a material with transparency is merged at
the mean, named) and the shading normal (the strongest closure's, as for constant mixes).
Mix(Transparent, surface) by an image is a cut-out (below).

Alpha (vpl_engine/cutouts.py, docs/ALGORITHMS.md 13): Transparent BSDFs add up to the
weight `transparent` of the mixture, the material's alpha is 1 - transparent, and the rest
of the mixture, divided by alpha, is what a ray meets where it stops. Principled's Alpha
is such a mix; an Image Texture on it, or on the factor of a Mix Shader whose first
shader is a Transparent BSDF, gives the alpha per texel (`alpha_texture`; the texture's
Alpha output, or its Color as a value), the surface then being the other shader whole.
Shading normals (surface.py, docs/ALGORITHMS.md 14): the Normal input of Principled,
Diffuse, Glossy and Glass may take a Normal Map of an Image Texture in any of its spaces
(`normal_texture`, its Strength, `normal_space`), a Bump of an Image Texture's or a node
graph's height (`bump_texture`, Strength, Distance, Invert), or a Bump over such a
Normal Map; anything else there is named and rendered flat. A Displacement node on the
Material Output is the bump Cycles' Bump Only displacement makes of it
(`bump_object_space` for its Object space). Mixed closures keep the normal of the one
with the most weight. The material's Bump Map Correction is `bump_correction`.

Principled (v2, as Cycles' svm_node_principled_bsdf): diffuse = base (1 - metallic)(1 -
transmission). The GGX lobe holds two of its closures. The metal (weight metallic):
F0 = base colour, Schlick's Fresnel, minus F82-tint's b c (1 - c)^6 where Specular Tint is
not white (b of Cycles' fresnel_f82tint_B, `specular_f82`). The dielectric specular
(weight (1 - metallic)(1 - transmission), none where its IOR is 1: IOR 1 or Specular IOR
Level 0, as Cycles): F0 = ((ior - 1)/(ior + 1))^2 * 2 * Specular IOR Level * Specular
Tint (level 0.5 = the IOR's own F0), its Fresnel mix(F0, 1, S) with S the exact
dielectric Fresnel of eta remapped to [0, 1] (Cycles' generalised Schlick with exponent
-eta; eta the IOR of the level's F0, Cycles' ior_from_F0, the IOR itself at level 0.5):
`specular_dielectric` = its weight x (1 - F0), `specular_ior` = eta. f0 =
lerp(dielectric F0, base, metallic) as their weighted sum, tint = the sum of their
weights. transmission = (1 - metallic) * Transmission Weight, refracting sqrt(base
colour) (Cycles' transmission tint; from the average of a base texture), reflecting
untinted with the IOR's Fresnel (Specular Tint and Level do not change it here).
`diffuse_scale` = 1 - transmission weight (the core multiplies (1 - metallic) itself when
it re-evaluates a textured material per texel).
As Cycles' closure_layering_weight, the diffuse is dimmed by the directional albedo of
the dielectric specular layer above it, seen from the camera side (bsdf.layer): the
layer's F0 x Specular Tint (layer_f0) and the IOR of that F0 (layer_ior; the IOR itself
at level 0.5; no layer at level 0, where Cycles has no specular closure), Multiscatter
GGX or not (layer_multiscatter). Mixed closures average the layer parameters weighted by
the luminance of the diffuse under each layer; layer_weight is that diffuse's share of
the whole diffuse (a Diffuse BSDF mixed in is not dimmed).
Cycles' default Multiscatter GGX adds back the energy single scattering loses at high
roughness, per closure from its single-scattering Fresnel Fss (Cycles' values: the
dielectric's mix(F0, 1, s) of its fresnel_dielectric_Fss fit, the metal's
fresnel_f82_Fss, the Glossy's colour): `specular_multiscatter` is the Fss of the GGX
lobe's Multiscatter share, the closures' Fss averaged by their albedo (weight x Fss; 0
for GGX and Beckmann closures, which render as GGX). The glass lobe likewise
(`multiscatter` = 1 for Principled and Glass BSDF with distribution Multiscatter GGX).
The four `specular_*` entries are Materials fields like the others.

Combining closures is linear in the lobe weights: Closure holds the sums that add
(bsdf.LOBE_SUMS, and emission, alpha and the Principled parameters of textures), and
bsdf.lobe_fields turns them into the BSDF, the one place of these rules, which the
core's per-point Mix uses too. Diffuse albedo, emission and the
glass weight add exactly. Two GGX lobes with the same roughness also add exactly:
sum_i w_i tint_i Schlick(f0_i) = tint Schlick(f0) with tint = sum_i w_i tint_i and
tint f0 = sum_i w_i tint_i f0_i, and their dielectric and F82 terms add (one IOR for the
dielectric edges: their weighted mean); the Multiscatter factor is exact for one closure
and, mixed, takes the albedo-weighted mean Fss. Different roughnesses cannot be one GGX lobe: the
roughness is averaged with the lobe weights (luminance of w_i tint_i), which keeps the
reflected energy but not the highlight shape; the glass lobe shares that roughness.
Glass lobes add their weights and their refracted colours (transmission_tint = sum of
refracted colours / sum of weights), and `multiscatter` is the share of the glass weight
with Multiscatter GGX: the compensation is linear in it (bsdf._multiscatter_scale), so a
Mix of a GGX and a Multiscatter GGX glass of equal parameters is exact.

Anything else renders as a neutral diffuse 0.8 (an unsupported closure) or as 0.8 grey /
the socket's own value (an input linked to an unsupported node), and is named once in a
warning.
"""
from dataclasses import dataclass, field, replace

import numpy as np

from ..vpl_engine import bsdf, scene as vscene
from .textures import LUMINANCE, TextureTable

NEUTRAL = (0.8, 0.8, 0.8)
# Cycles' surface for objects without a material: diffuse 0.8 (no specular lobe).
DEFAULT_MATERIAL = dict(name="(no material)", diffuse=NEUTRAL, specular_tint=(0, 0, 0), diffuse_scale=1.0)
_EPS = 1e-8


def luminance(c):
    return float(np.dot(np.asarray(c, np.float32), LUMINANCE))


def dielectric_fss(eta):
    """Cycles' fit of the cosine-weighted mean of the dielectric Fresnel, 2 int_0^1 F mu dmu
    (fresnel_dielectric_Fss, eta >= 1)."""
    return (eta - 1.0) / (4.08567 + 1.00071 * eta)


def f82_tint_b(f0, tint):
    """Cycles' F82-tint factor b (fresnel_f82tint_B): F0 + (1 - F0)(1 - c)^5 - b c (1 - c)^6
    is Schlick's value times `tint` at c = 1/7 (~82 degrees); 0 for a white tint."""
    f0, tint = np.asarray(f0, np.float64), np.asarray(tint, np.float64)
    f = 6.0 / 7.0
    f5 = f ** 5
    return (f0 + (1 - f0) * f5) * (7.0 / (f5 * f)) * (1 - tint)


@dataclass
class Closure:
    """Lobe weights of a (partial) shader tree; every field adds linearly under Mix / Add."""
    diffuse: np.ndarray = field(default_factory=lambda: np.zeros(3))
    spec_tint: np.ndarray = field(default_factory=lambda: np.zeros(3))        # sum w tint
    spec_tint_f0: np.ndarray = field(default_factory=lambda: np.zeros(3))     # sum w tint f0
    rough_sum: float = 0.0       # sum (lobe weight * roughness) over glossy and glass lobes
    rough_weight: float = 0.0
    glass_weight: float = 0.0    # sum w of the glass lobes (their reflection)
    glass: np.ndarray = field(default_factory=lambda: np.zeros(3))            # sum w refracted colour
    glass_multiscatter: float = 0.0   # sum w of the glass lobes with Multiscatter GGX
    ior_sum: float = 0.0         # sum (weight * ior) over closures with an IOR
    ior_weight: float = 0.0
    emission: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # Principled parameters kept for per-texel re-evaluation of a base colour texture.
    metallic: float = 0.0
    dielectric_f0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    diffuse_scale: float = 0.0
    # Sums weighted by the luminance of the diffuse under a specular layer (see entry()).
    layer_weight: float = 0.0
    layer_f0: np.ndarray = field(default_factory=lambda: np.zeros(3))
    layer_ior: float = 0.0
    layer_multiscatter: float = 0.0
    # The GGX lobe's Fresnel beyond Schlick's and its Multiscatter GGX (bsdf.py):
    spec_dielectric: np.ndarray = field(default_factory=lambda: np.zeros(3))  # sum w (1 - f0) of dielectric lobes
    spec_ior_sum: float = 0.0          # sum w eta over dielectric lobes
    spec_ior_weight: float = 0.0
    spec_f82: np.ndarray = field(default_factory=lambda: np.zeros(3))         # sum w b of F82-tint lobes
    spec_fss: np.ndarray = field(default_factory=lambda: np.zeros(3))         # sum w Fss^2 of Multiscatter lobes
    spec_fss_weight: np.ndarray = field(default_factory=lambda: np.zeros(3))  # sum w Fss of all GGX lobes
    # Weight of Transparent BSDFs: the material's alpha is 1 - transparent (cutouts.py).
    transparent: float = 0.0
    textures: dict = field(default_factory=dict)   # kind -> (texture index, weight)
    # Shading-normal settings of the normal / bump textures (normal_strength, bump_strength,
    # bump_distance): the strongest closure's, as its texture.
    shading: dict = field(default_factory=dict)
    # (factor texture index, first, second): a Mix Shader by a factor that varies, which
    # the core merges per point (bsdf.params_at); the fields above are then its constant
    # merge at the factor's mean. Scaling and adding act on both shaders, so the mix stays
    # exact: w mix(f, a, b) + c = mix(f, w a + c, w b + c).
    mix: tuple = None

    def scaled(self, w):
        out = Closure()
        for name in _LINEAR:
            setattr(out, name, getattr(self, name) * w)
        out.textures = {k: (i, wt * w) for k, (i, wt) in self.textures.items()}
        out.shading = dict(self.shading)
        if self.mix is not None:
            index, first, second = self.mix
            out.mix = (index, first.scaled(w), second.scaled(w))
        return out

    def __add__(self, other):
        out = self.merged(other)
        if self.mix is not None:
            index, first, second = self.mix
            out.mix = (index, first + other, second + other)
        elif other.mix is not None:
            index, first, second = other.mix
            out.mix = (index, self + first, self + second)
        return out

    def merged(self, other):
        """The sum of both closures' constant fields and textures (no Mix of their own)."""
        out = Closure()
        for name in _LINEAR:
            setattr(out, name, getattr(self, name) + getattr(other, name))
        out.textures = dict(self.textures)
        out.shading = dict(self.shading)
        for kind, (index, weight) in other.textures.items():
            if kind not in out.textures or weight > out.textures[kind][1]:
                out.textures[kind] = (index, weight)
                out.shading.update({k: other.shading[k] for k in _SHADING.get(kind, ()) if k in other.shading})
        return out

    def mix_depth(self):
        return 0 if self.mix is None else 1 + max(self.mix[1].mix_depth(), self.mix[2].mix_depth())

    def limited(self, depth):
        """This closure with its Mixes below `depth` levels replaced by their constant merge."""
        if self.mix is None:
            return self
        index, first, second = self.mix
        return replace(self, mix=None if depth <= 0 else (index, first.limited(depth - 1), second.limited(depth - 1)))

    def entry(self, name):
        """The Materials.build dict of this closure; with a Mix, its two shaders' dicts in
        `mix_parts` (MaterialTable gives them rows of their own)."""
        alpha = float(np.clip(1.0 - self.transparent, 0.0, 1.0))
        if self.transparent > 0 and alpha > _EPS:
            # Where a ray stops (probability alpha) it meets the rest of the mixture, whole.
            opaque = self.scaled(1.0 / alpha)
            opaque.transparent = 0.0
            entry = opaque.entry(name)
            entry["alpha"] = alpha
            return entry
        lobes = bsdf.lobe_fields({name: getattr(self, name) for name in bsdf.LOBE_SUMS})
        f0 = lobes["spec_f0"]
        # The core re-evaluates textured materials as f0 = lerp(dielectric_f0, base, metallic)
        # with the untextured base = diffuse / (diffuse_scale (1 - metallic)): pick the
        # dielectric_f0 that gives back this f0 there, so mixed-in glossy lobes keep theirs.
        m = self.metallic
        dielectric_f0 = self.dielectric_f0
        if m < 1 - _EPS:
            base = self.diffuse / max(self.diffuse_scale * (1 - m), _EPS)
            dielectric_f0 = np.clip((f0 - m * base) / (1 - m), 0.0, 1.0)
        plain = lambda value: tuple(value) if np.ndim(value) else float(value)   # noqa: E731
        entry = {bsdf.MATERIAL_FIELDS.get(key, key): plain(value) for key, value in lobes.items()}
        entry.update({field_name: plain(getattr(self, key)) for key, field_name in bsdf.MIX_WEIGHTS.items()})
        entry.update(name=name, emission=tuple(self.emission), metallic=m, dielectric_f0=tuple(dielectric_f0),
                     diffuse_scale=self.diffuse_scale)
        for kind, (index, _) in self.textures.items():
            entry[f"{kind}_texture"] = index
        entry.update(self.shading)
        if self.transparent > 0:
            entry["alpha"] = 0.0
        if self.mix is not None:
            index, first, second = self.mix
            for kind in ("base", "roughness", "metallic"):   # the core merges the shaders' own instead
                entry.pop(f"{kind}_texture", None)
            entry.update(mix_texture=index, mix_parts=(first.entry(f"{name}: Mix Shader's first"),
                                                       second.entry(f"{name}: Mix Shader's second")))
        return entry


# The settings that go with a texture kind (Closure.shading).
_SHADING = {"normal": ("normal_strength", "normal_space"),
            "bump": ("bump_strength", "bump_distance", "bump_object_space")}
_LINEAR = bsdf.LOBE_SUMS + ("emission", "metallic", "dielectric_f0", "diffuse_scale", "transparent")
# Mix Shaders by varying factors nested deeper than this are merged at their mean factor.
MAX_MIX_DEPTH = 4


def neutral_closure():
    return Closure(diffuse=np.array(NEUTRAL), diffuse_scale=1.0)


@dataclass
class ConvertedMaterial:
    """One material's conversion, replayable in a later export: its Materials.build entry
    with the texture fields as positions in `textures` (the (image key, use) pairs it
    indexed, in order) and its warning notes as (table, what). `per_surface`: an input
    is baked by Cycles on the object (material_bake.py), so each object has its own."""
    entry: dict
    textures: list
    notes: list
    per_surface: bool = False


def material_key(material):
    """Identity of a material across exports (its original datablock); 0 for None."""
    return 0 if material is None else (material.original or material).as_pointer()


class MaterialTable:
    """Global material slots of one export: `index(material, surface)` -> row of `build()`.

    Materials are keyed by their original datablock, so every object using one shares a row,
    but for a material with an input Cycles bakes on the object (`surface`, a
    material_bake.Surface): its row and conversion are keyed (material key, object key).
    None (empty slot or no material) is Cycles' default surface: diffuse 0.8. `converted`
    (material key or such pair -> ConvertedMaterial) may be kept between exports: a
    material found there is not converted again (`conversions` counts the ones that
    were); the caller removes what changed. `textures` may likewise share an ImageCache.
    `cycles_bakes` counts this export's bakes: run now, or read from the disk cache.
    """

    def __init__(self, warnings, textures=None, converted=None):
        self.warnings = warnings
        self.textures = textures if textures is not None else TextureTable(warnings)
        self.converted = {} if converted is None else converted
        self.conversions = 0
        self._entries = []
        self._index = {}
        self._notes = {"unsupported": {}, "ignored": {}, "approximated": {}, "baked": {}}   # what -> material names
        self._recording = None
        self._surface = self._material = None   # of the material being converted
        self._per_surface = False
        self.cycles_bakes = {"run": 0, "cached": 0}

    def index(self, material, surface=None):
        key = material_key(material)
        if material is not None and surface is not None and self._conversion(key, material, surface).per_surface:
            key = (key, surface.key)
        if key not in self._index:
            self._index[key] = self._append(DEFAULT_MATERIAL if material is None
                                            else self._replay(key, material, surface))
        return self._index[key]

    def _append(self, entry):
        """The row of `entry`, appended, with the rows of its Mix's shaders after it."""
        row = len(self._entries)
        parts = entry.get("mix_parts")
        entry = {k: v for k, v in entry.items() if k != "mix_parts"}
        self._entries.append(entry)
        if parts is not None:
            entry["mix_first"], entry["mix_second"] = self._append(parts[0]), self._append(parts[1])
        return row

    def keys(self):
        """The conversion keys of this export's rows (of a per-object row, also its material's)."""
        return list(self._index) + [key[0] for key in self._index if isinstance(key, tuple)]

    def build(self):
        for what, table in (("unsupported shader nodes rendered as neutral diffuse 0.8", self._notes["unsupported"]),
                            ("ignored material features", self._notes["ignored"]),
                            ("approximated", self._notes["approximated"]),
                            ("material inputs baked by Cycles into textures", self._notes["baked"])):
            if table:
                parts = [f"{k} (in {', '.join(repr(n) for n in sorted(v))})" for k, v in sorted(table.items())]
                self.warnings.append(f"{what}: {'; '.join(parts)}")
        if any(self.cycles_bakes.values()):
            self.warnings.append(f"Cycles bakes of material inputs: {self.cycles_bakes['run']} run now, "
                                 f"{self.cycles_bakes['cached']} from the bake cache")
        return vscene.Materials.build(self._entries, self.textures.textures)

    def _conversion(self, key, material, surface):
        """The ConvertedMaterial under `key`, converted now (on `surface`) if it is not
        there. A material converted first under its own key that turns out per object is
        kept under its (material key, object key) too."""
        converted = self.converted.get(key)
        if converted is None:
            converted = self.converted[key] = self._convert_recorded(material, surface)
            if converted.per_surface and surface is not None and not isinstance(key, tuple):
                self.converted[(key, surface.key)] = converted
        return converted

    def _replay(self, key, material, surface):
        """The entry of `material` in this export, converted now or earlier."""
        converted = self._conversion(key, material, surface)
        indices = [self.textures.register(image, use) for image, use in converted.textures]
        # Read each export, not kept with the conversion: it is no shading input.
        entry = _textures_through(dict(converted.entry, pass_index=material.pass_index), indices.__getitem__)
        for table, what in converted.notes:
            self._notes[table].setdefault(what, set()).add(entry["name"])
        return entry

    def _convert_recorded(self, material, surface):
        self.conversions += 1
        self.textures.touched, self._recording = [], []
        self._surface, self._material, self._per_surface = surface, material, False
        try:
            entry = self._convert(material)
            textures = list(dict.fromkeys(self.textures.touched))
            notes = self._recording
        finally:
            self.textures.touched = self._recording = self._surface = self._material = None
        position = {self.textures.register(image, use): i for i, (image, use) in enumerate(textures)}
        return ConvertedMaterial(_textures_through(entry, position.__getitem__), textures, notes, self._per_surface)

    # -- conversion --------------------------------------------------------------------

    def _note(self, table, what):
        self._recording.append((table, what))

    def _convert(self, material):
        tree = material.node_tree
        if tree is None:
            c = material.diffuse_color
            return dict(DEFAULT_MATERIAL, name=material.name, diffuse=(c[0], c[1], c[2]))
        output = tree.get_output_node("CYCLES")
        if output is None or not output.inputs["Surface"].is_linked:
            # Cycles renders a material without a surface shader black.
            return dict(DEFAULT_MATERIAL, name=material.name, diffuse=(0, 0, 0))
        closure = self._shader(linked_source(output.inputs["Surface"]), depth=0)
        if closure.mix is not None and (closure.transparent > 0 or "alpha" in closure.textures):
            # A cut-out's alpha is one per point whatever the mix: the mixture stays constant.
            self._note("approximated", "Mix Shader factor in a material with transparency (its average)")
            closure = closure.limited(0)
        surface_bump = "bump" in closure.textures
        closure = self._with_displacement(closure, material, output.inputs["Displacement"])
        entry = closure.entry(material.name)
        # Cycles' default is on; it dims only a BSDF's normal that differs from the smooth
        # one (bsdf.bump_shadowing), and a displacement's bump replaces the smooth normal.
        correction = getattr(getattr(material, "cycles", None), "use_bump_map_correction", True)
        displaced = "bump" in closure.textures and not surface_bump
        entry["bump_correction"] = int(bool(correction) and not displaced)
        return entry

    def _shader(self, source, depth):
        """The Closure produced by output socket `source` (None = no shader: black)."""
        if source is None:
            return Closure()
        node = source.node
        if depth > 64:
            self._note("unsupported", "shader tree nested too deep")
            return neutral_closure()
        kind = node.bl_idname
        if kind == "ShaderNodeMixShader":
            factor = self._value(node.inputs[0], want="value", texel=True, program=True)
            first = linked_source(node.inputs[1])
            if (isinstance(factor, _Tex) and not bsdf.is_program(self.textures.textures[factor.index])
                    and first is not None and first.node.bl_idname == "ShaderNodeBsdfTransparent"):
                # Mix(alpha, Transparent, surface): a cut-out, the alpha per texel.
                closure = self._shader(linked_source(node.inputs[2]), depth + 1)
                closure.textures["alpha"] = (factor.index, 1.0)
                return closure
            a = self._shader(first, depth + 1)
            b = self._shader(linked_source(node.inputs[2]), depth + 1)
            if isinstance(factor, _Tex):
                return self._mixed(factor.index, a, b, linked_source(node.inputs[0]))
            fac = float(np.clip(factor, 0.0, 1.0))
            return a.scaled(1.0 - fac) + b.scaled(fac)
        if kind == "ShaderNodeAddShader":
            return self._bounded(self._shader(linked_source(node.inputs[0]), depth + 1)
                                 + self._shader(linked_source(node.inputs[1]), depth + 1))
        if kind == "ShaderNodeBsdfPrincipled":
            return self._principled(node)
        if kind == "ShaderNodeBsdfDiffuse":
            color, tex = self._color(node.inputs["Color"], per_texel=True, program=True)
            if self._scalar(node.inputs["Roughness"]) > 0:
                self._note("ignored", "Diffuse BSDF roughness (rendered Lambertian)")
            closure = Closure(diffuse=color, diffuse_scale=1.0)
            if tex is not None:
                closure.textures["base"] = (tex, 1.0)
            return self._with_normal(closure, node.inputs["Normal"])
        if kind in {"ShaderNodeBsdfGlossy", "ShaderNodeBsdfAnisotropic"}:   # Glossy's idname since 4.0
            color, _ = self._color(node.inputs["Color"])
            rough = self._scalar(node.inputs["Roughness"])
            self._check_anisotropy(node, "Anisotropy")
            weight = luminance(color)
            # Cycles' Multiscatter GGX Glossy: Fss = its colour (a constant Fresnel).
            return self._with_normal(Closure(spec_tint=color, spec_tint_f0=color, rough_sum=weight * rough,
                                             rough_weight=weight, spec_fss=color * color * _multiscatter(node),
                                             spec_fss_weight=color), node.inputs["Normal"])
        if kind == "ShaderNodeBsdfGlass":
            color, _ = self._color(node.inputs["Color"])
            rough = self._scalar(node.inputs["Roughness"])
            ior = self._scalar(node.inputs["IOR"])
            weight = luminance(color)
            glass_weight = float(np.max(color))
            closure = Closure(glass_weight=glass_weight, glass=color,
                              glass_multiscatter=glass_weight * _multiscatter(node), rough_sum=weight * rough,
                              rough_weight=weight, ior_sum=ior, ior_weight=1.0)
            return self._with_normal(closure, node.inputs["Normal"])
        if kind == "ShaderNodeBsdfTransparent":
            color, _ = self._color(node.inputs["Color"])
            if np.any(np.abs(color - 1.0) > 1e-6):
                self._note("approximated", "Transparent BSDF colour (rendered white)")
            return Closure(transparent=1.0)
        if kind == "ShaderNodeEmission":
            color, _ = self._color(node.inputs["Color"])
            return Closure(emission=color * self._scalar(node.inputs["Strength"]))
        self._note("unsupported", node.bl_label)
        return neutral_closure()

    def _mixed(self, index, a, b, source):
        """Mix Shader of closures a and b by the factor texture `index` (an image or a
        program, from output socket `source`), merged per point by the core; its constant
        merge at the factor's mean stands in for what cannot vary per point (emission)."""
        mean = float(np.clip(self.textures.mean(index)[0], 0.0, 1.0))
        out = a.scaled(1.0 - mean).merged(b.scaled(mean))
        out.mix = (index, a, b)
        if np.any(np.abs(a.emission - b.emission) > _EPS):
            view = getattr(self.textures.textures[index], "reads_view", False)
            self._note("approximated", f"emission mixed by {source.node.bl_label} "
                                       f"(its average{' over the view' if view else ''}, {mean:.3g})")
        return self._bounded(out)

    def _bounded(self, closure):
        """`closure` with Mixes nested at most MAX_MIX_DEPTH deep (their rows double per level)."""
        if closure.mix_depth() <= MAX_MIX_DEPTH:
            return closure
        self._note("approximated", f"Mix Shader factors nested more than {MAX_MIX_DEPTH} deep (their average)")
        return closure.limited(MAX_MIX_DEPTH)

    def _principled(self, node):
        inputs = node.inputs
        base, base_tex = self._color(inputs["Base Color"], per_texel=True, program=True)
        metallic, metallic_tex = self._scalar_tex(inputs["Metallic"], program=True)
        rough, rough_tex = self._scalar_tex(inputs["Roughness"], program=True)
        ior = max(self._scalar(inputs["IOR"]), 1.0)
        level = self._scalar(inputs["Specular IOR Level"])
        spec_tint, _ = self._color(inputs["Specular Tint"])
        transmission = float(np.clip(self._scalar(inputs["Transmission Weight"]), 0, 1))
        metallic = float(np.clip(metallic, 0, 1))
        emission, _ = self._color(inputs["Emission Color"])
        emission = emission * self._scalar(inputs["Emission Strength"])
        for name, label in (("Coat Weight", "Principled coat"), ("Sheen Weight", "Principled sheen"),
                            ("Subsurface Weight", "Principled subsurface (rendered diffuse)"),
                            ("Thin Film Thickness", "Principled thin film")):
            if self._scalar(inputs[name]) > 0:
                self._note("ignored", label)
        if "Diffuse Roughness" in inputs and self._scalar(inputs["Diffuse Roughness"]) > 0:
            self._note("ignored", "Principled diffuse roughness (rendered Lambertian)")
        self._check_anisotropy(node, "Anisotropic")
        if inputs["Coat Normal"].is_linked and self._scalar(inputs["Coat Weight"]) > 0:
            self._note("ignored", "Principled coat normal")
        # Three lobes: metal (weight m, f0 = base), dielectric specular over the diffuse
        # (weight (1-m)(1-t)) and glass (weight (1-m)t, reflecting through its own Fresnel).
        # Blender's Specular IOR Level 0.5 leaves the IOR's F0 unchanged.
        level_f0 = ((ior - 1) / (ior + 1)) ** 2 * 2 * max(level, 0.0)
        f0 = np.clip(level_f0 * spec_tint, 0.0, 1.0)
        multiscatter = _multiscatter(node)
        # The dielectric specular exists where its IOR is not 1 (Cycles: eta != 1): F =
        # mix(f0, 1, the remapped exact Fresnel of eta), the IOR of its F0 (Cycles'
        # ior_from_F0, F0 clamped to 0.99), the IOR itself at level 0.5.
        w_metal, w_glass = metallic, (1 - metallic) * transmission
        w_dielectric = (1 - metallic) * (1 - transmission) if level_f0 > 0 else 0.0
        sqrt_f0 = np.sqrt(min(level_f0, 0.99))
        eta = ior if level == 0.5 else (1 + sqrt_f0) / (1 - sqrt_f0)
        dielectric_f0 = f0 * (1 - transmission)   # what lerp(dielectric_f0, base, m) needs
        metal_f0 = np.clip(base, 0.0, 1.0)
        b = f82_tint_b(metal_f0, np.minimum(spec_tint, 1.0))
        # Multiscatter GGX's single-scattering Fresnel per lobe (Cycles'
        # bsdf_microfacet_setup_fresnel_generalized_schlick, fresnel_f82_Fss).
        s = float(np.clip((dielectric_fss(eta) - level_f0) / max(1 - level_f0, _EPS), 0.0, 1.0)) if level_f0 > 0 else 0.0
        fss_dielectric = f0 + (1 - f0) * s
        fss_metal = metal_f0 + (1 - metal_f0) / 21 - b / 126
        fss_weight = w_metal * fss_metal + w_dielectric * fss_dielectric
        closure = Closure(
            diffuse=base * (1 - metallic) * (1 - transmission), spec_tint=np.full(3, w_metal + w_dielectric),
            spec_tint_f0=w_metal * metal_f0 + w_dielectric * f0,
            rough_sum=rough, rough_weight=1.0, glass_weight=w_glass, glass=w_glass * np.sqrt(np.clip(base, 0, 1)),
            glass_multiscatter=w_glass * multiscatter,
            ior_sum=ior, ior_weight=1.0, emission=emission, metallic=metallic, dielectric_f0=dielectric_f0,
            diffuse_scale=1 - transmission, spec_dielectric=w_dielectric * (1 - f0),
            spec_ior_sum=w_dielectric * eta, spec_ior_weight=w_dielectric, spec_f82=w_metal * b,
            spec_fss=multiscatter * (w_metal * fss_metal ** 2 + w_dielectric * fss_dielectric ** 2),
            spec_fss_weight=fss_weight)
        if level_f0 > 0:
            layer_ior = eta
            under = luminance(closure.diffuse)
            closure.layer_weight, closure.layer_f0 = under, under * f0
            closure.layer_ior, closure.layer_multiscatter = under * layer_ior, under * _multiscatter(node)
        for kind, tex in (("base", base_tex), ("metallic", metallic_tex), ("roughness", rough_tex)):
            if tex is not None:
                closure.textures[kind] = (tex, 1.0)
        closure = self._with_normal(closure, inputs["Normal"])
        alpha, alpha_tex = self._scalar_tex(inputs["Alpha"])
        if alpha_tex is not None:
            closure.textures["alpha"] = (alpha_tex, 1.0)
        elif alpha < 1:
            alpha = max(alpha, 0.0)
            closure = closure.scaled(alpha) + Closure(transparent=1.0 - alpha)
        return closure

    def _with_normal(self, closure, socket):
        """`closure` with the shading normal of a BSDF's Normal input: a Normal Map of an
        image, a Bump of an image's height, or a Bump over such a Normal Map."""
        source = _mapped_normal(socket)
        if source is None:
            return closure
        node = source.node
        if node.bl_idname == "ShaderNodeBump":
            height = self._normal_input(node.inputs["Height"], "Bump height")
            if isinstance(height, _Tex):
                distance = self._scalar(node.inputs["Distance"]) * (-1.0 if node.invert else 1.0)
                closure.textures["bump"] = (height.index, 1.0)
                closure.shading.update(bump_strength=float(np.clip(self._scalar(node.inputs["Strength"]), 0, 1)),
                                       bump_distance=distance)
            elif height is not None and node.inputs["Height"].is_linked:
                self._note("unsupported", "Bump height not from an image texture (flat)")
            under = _mapped_normal(node.inputs["Normal"])
            if under is None:
                return closure
            node = under.node
        if node.bl_idname == "ShaderNodeNormalMap":
            if node.space not in vscene.NORMAL_SPACES:
                self._note("unsupported", f"Normal Map in {node.space.lower().replace('_', ' ')} space (flat)")
                return closure
            if node.space == "TANGENT" and node.uv_map:
                self._note("approximated", f"Normal Map of UV map '{node.uv_map}' (the active render UV map used)")
            color = self._normal_input(node.inputs["Color"], "Normal Map colour", want="color")
            if isinstance(color, _Tex):
                closure.textures["normal"] = (color.index, 1.0)
                closure.shading.update(normal_strength=max(self._scalar(node.inputs["Strength"]), 0.0),
                                       normal_space=vscene.NORMAL_SPACES.index(node.space))
            elif color is not None and node.inputs["Color"].is_linked:
                self._note("unsupported", "Normal Map colour not from an image texture (flat)")
            return closure
        self._note("unsupported", f"{node.bl_label} as a normal (flat)")
        return closure

    def _normal_input(self, socket, what, want="value"):
        """The input of a shading normal (a height, a normal map's colour) as _value gives
        it, except a texture that reads the view, None (named): the core maps the normal
        before it knows the view."""
        value = self._value(socket, want=want, texel=True, program=True)
        if isinstance(value, _Tex) and getattr(self.textures.textures[value.index], "reads_view", False):
            self._note("unsupported", f"{what} that depends on the view (flat)")
            return None
        return value

    def _with_displacement(self, closure, material, socket):
        """`closure` with the shading normal of the Material Output's Displacement: with
        Cycles' Bump Only method (the default) a Displacement node of Height h and Scale s
        moves the surface by (h - Midlevel) s along the normal (of the object's space, in
        Object space), which Cycles' shaders see as a Bump of that height, distance 1
        (shader_graph.cpp bump_from_displacement): the Midlevel, a constant, does not
        change the normal. It replaces the mesh's normal, so a Normal Map on the BSDF
        (strength 1) overrides it, as here; a Bump on the BSDF would bump it again. True
        displacement (the other methods) is rendered as that bump, the surface unmoved."""
        source = linked_source(socket)
        if source is None:
            return closure
        node = source.node
        if material.displacement_method != "BUMP":
            self._note("approximated", "true displacement (rendered as Bump Only: the surface is not moved)")
        if node.bl_idname != "ShaderNodeDisplacement" or linked_source(node.inputs["Normal"]) is not None:
            what = node.bl_label if node.bl_idname != "ShaderNodeDisplacement" else "Displacement of another normal"
            self._note("unsupported", f"{what} on the Material Output's Displacement (flat)")
            return closure
        if "normal" in closure.textures:
            return closure
        if "bump" in closure.textures:
            self._note("unsupported", "a Bump over the displacement's bump (the Bump alone rendered)")
            return closure
        height = self._normal_input(node.inputs["Height"], "displacement height")
        if isinstance(height, _Tex):
            closure.textures["bump"] = (height.index, 1.0)
            closure.shading.update(bump_strength=1.0, bump_distance=self._scalar(node.inputs["Scale"]),
                                   bump_object_space=int(node.space == "OBJECT"))
        elif height is not None and node.inputs["Height"].is_linked:
            self._note("unsupported", "displacement height not from an image texture (flat)")
        return closure

    def _program(self, source, want):
        """A _Tex of the node graph behind `source` frozen into a nodes.Program the core
        evaluates at its hits with their UVs, Generated and Object coordinates and colour
        attribute, or None (the graph needs more). Its average over probe points, where it
        is tried, stands in where one value must."""
        from .nodes import Program, Unsupported, view_probe
        rng = np.random.default_rng(0)
        probe = {"generated": rng.random((4096, 3)), "object": rng.random((4096, 3)) * 2 - 1,
                 "color": rng.random((4096, 3))}
        probe.update(view_probe(4096))   # front-facing views about the normal: the mean is the view average
        program = Program(source, self.textures, want, f"{source.node.bl_label} in '{source.id_data.name}'")
        try:
            program.probe(rng.random((4096, 2)), probe)
        except Unsupported:
            return None
        key = ("program", source.id_data.as_pointer(), source.node.name, source.identifier, want)
        return _Tex(self.textures.add_program(key, program, "color" if want == "color" else "value"))

    def _check_anisotropy(self, node, name):
        if self._scalar(node.inputs[name]) != 0:
            self._note("ignored", "anisotropy")

    # -- inputs ------------------------------------------------------------------------

    def _color(self, socket, per_texel=False, program=False):
        """(rgb (3,), texture index or None). A texture is returned only for `per_texel`
        inputs; elsewhere its average stands in. `program`: the core may evaluate the
        input's node graph at its hits (base colour, roughness, metallic)."""
        value = self._value(socket, want="color", texel=per_texel, program=program)
        if isinstance(value, _Tex):
            return self.textures.mean(value.index)[:3].astype(np.float64), value.index
        return value, None

    def _scalar(self, socket):
        value = self._value(socket, want="value", texel=False)
        return float(value)

    def _scalar_tex(self, socket, program=False):
        value = self._value(socket, want="value", texel=True, program=program)
        if isinstance(value, _Tex):
            return float(self.textures.mean(value.index)[0]), value.index
        return float(value), None

    def _value(self, socket, want, texel, program=False):
        """Constant (rgb array for want='color', float for 'value') or a _Tex."""
        source = linked_source(socket)
        if source is None:
            return convert_value(socket_default(socket), want)
        node = source.node
        kind = node.bl_idname
        if kind in {"ShaderNodeRGB", "ShaderNodeValue"}:
            return convert_value(socket_default(source), want)
        if (kind in {"ShaderNodeFresnel", "ShaderNodeLayerWeight"} and not (texel and program)
                and not any(s.is_linked for s in node.inputs)):
            # View-dependent, on an input that holds one value per material (or texel):
            # its average over the view. Where the core evaluates programs, one reads the view.
            value = _view_average(source, self.textures)
            self._note("approximated", f"{node.bl_label} {source.name} (its average over the view, {value:.3g})")
            return convert_value(value, want)
        if kind == "ShaderNodeTexImage" and node.projection == "FLAT":
            vector = linked_source(node.inputs["Vector"])
            if vector is not None and not _is_uv_source(vector):
                baked = self._baked(source, want, texel, program)
                if baked is not None:
                    return baked
                self._note("approximated", f"texture coordinates from {vector.node.bl_label} (UVs used)")
            use = "alpha" if source.name == "Alpha" else ("color" if want == "color" else "value")
            index = self.textures.index(node.image, use)
            if texel:
                return _Tex(index)
            self._note("approximated", "image texture on an input without per-texel support (average used)")
            return convert_value(self.textures.mean(index), want)
        baked = self._baked(source, want, texel, program)
        if baked is not None:
            return baked
        return np.array(NEUTRAL) if want == "color" else float(convert_value(socket_default(socket), want))

    def _baked(self, source, want, texel, program=False):
        """The node graph behind output socket `source` evaluated over UV space into a
        texture (export/nodes.py): a constant when it does not depend on the UVs, a _Tex
        (per texel) or its average otherwise; None, with the unsupported node named, when
        it needs more than UVs. As fine as the largest image in the graph (256 to 2048
        texels), else BAKE_TEXELS; wrapped outside [0, 1] like every texture."""
        from .nodes import Evaluator, Points, Unsupported
        size = _bake_size(source.node)
        c = (np.arange(size) + 0.5) / size
        u, v = np.meshgrid(c, c[::-1])          # rows top-down, v = 1 at the top
        uv = np.stack([u.ravel(), v.ravel(), np.zeros(size * size)], axis=1)
        evaluator = Evaluator(Points(uv=uv), self.textures)
        try:
            value = evaluator.output(source)
        except Unsupported as unsupported:
            made = self._program(source, want) if texel and program else None
            if made is None and texel:
                made = self._cycles_baked(source, want, size, str(unsupported))
            elif made is None:
                self._note("unsupported", str(unsupported))
            return made
        if not evaluator.uses_points:
            rgb = value if value.ndim == 2 else np.repeat(value[:, None], 3, axis=1)
            return rgb[0].copy() if want == "color" else float(self._values(source, rgb, want)[0, 0])
        key = ("baked", source.id_data.as_pointer(), source.node.name, source.identifier, want)
        return self._texture(source, value, size, want, texel, key,
                             f"{source.node.bl_label} in '{source.id_data.name}'")

    def _cycles_baked(self, source, want, size, unsupported):
        """A _Tex of the input behind `source` baked by Cycles (material_bake.py): over UV
        space when the graph reads nothing else, else on the object being converted, the
        material then converted per object; None, with the node named, when it cannot be
        (no UV map, the bake failed)."""
        from . import material_bake
        try:
            bake = material_bake.Bake(source, self._material, self._surface, size)
        except material_bake.BakeError as error:
            self._per_surface = True
            self._note("unsupported", f"{unsupported} (not baked by Cycles: {error})")
            return None
        self._per_surface |= not bake.over_uv_space
        where = "over UV space" if bake.over_uv_space else f"on '{self._surface.name}'"
        key = ("cycles", bake.digest, want)   # objects alike share the texture
        index = self.textures.computed(key, "color" if want == "color" else "value")
        if index is None:
            try:
                rgb, ran = bake.run()
            except material_bake.BakeError as error:
                self._note("unsupported", f"{unsupported} (not baked by Cycles: {error})")
                return None
            self.cycles_bakes["run" if ran else "cached"] += 1
            index = self._texture(source, rgb.reshape(-1, 3), size, want, True, key,
                                  f"{source.node.bl_label} in '{self._material.name}' {where}").index
        self._note("baked", f"{unsupported} {where} ({size}x{size})")
        return _Tex(index)

    @staticmethod
    def _values(source, rgb, want):
        """(N,3) colours of output `source` as the input reads them: for a value, Blender's
        conversion of the socket's type (luminance of a colour, mean of a vector)."""
        if want == "color":
            return rgb
        scalar = rgb @ LUMINANCE.astype(np.float64) if source.type == "RGBA" else rgb.mean(axis=1)
        return np.repeat(scalar[:, None], 3, axis=1)

    def _texture(self, source, value, size, want, texel, key, name):
        """`value` ((N,) or (N,3) of output `source` over size x size texels, rows
        top-down) as a texture kept under `key`: a _Tex, or its average off per-texel inputs."""
        rgb = self._values(source, value if value.ndim == 2 else np.repeat(value[:, None], 3, axis=1), want)
        rgba = np.concatenate([rgb, np.ones((len(rgb), 1))], axis=1).astype(np.float32).reshape(size, size, 4)
        index = self.textures.add_baked(key, rgba, "color" if want == "color" else "value", name)
        if texel:
            return _Tex(index)
        self._note("approximated", f"{source.node.bl_label} on an input without per-texel support (average used)")
        return convert_value(self.textures.mean(index), want)


def _textures_through(entry, index_of):
    """A copy of a material entry with its texture fields (and its Mix shaders') mapped by `index_of`."""
    out = {k: index_of(v) if k.endswith("_texture") else v for k, v in entry.items()}
    if "mix_parts" in out:
        out["mix_parts"] = tuple(_textures_through(part, index_of) for part in out["mix_parts"])
    return out


def _multiscatter(node):
    """1 if the Principled / Glass BSDF has Cycles' energy-preserving GGX (its default), else 0."""
    return 1.0 if node.distribution == "MULTI_GGX" else 0.0


@dataclass
class _Tex:
    index: int


def _view_average(source, textures):
    """Cosine-weighted average over the view directions, 2 int_0^1 f(mu) mu dmu, of output
    socket `source` of a Fresnel or Layer Weight node (unlinked inputs), by the node
    evaluator's Cycles formulas (svm/fresnel.h)."""
    from .nodes import Evaluator, Points, view_probe
    return float(Evaluator(Points(**view_probe(4096)), textures).output(source).mean())


# Texels per side of a baked input without images in its graph.
BAKE_TEXELS = 512


def _bake_size(node):
    """Texels per side for baking the graph ending at `node`: its largest image's side."""
    side = _largest_image(node, set())
    return int(np.clip(side, 256, 2048)) if side else BAKE_TEXELS


def _largest_image(node, seen):
    if node.name in seen:
        return 0
    seen.add(node.name)
    image = getattr(node, "image", None)
    side = max(image.size) if image is not None else 0
    for socket in node.inputs:
        upstream = linked_source(socket)
        if upstream is not None:
            side = max(side, _largest_image(upstream.node, seen))
    return side


def linked_source(socket):
    """The output socket feeding `socket`, through reroutes and muted nodes (None if unlinked)."""
    seen = 0
    while socket.is_linked and seen < 256:
        link = socket.links[0]
        if link.is_muted or not link.is_valid:
            return None
        out = link.from_socket
        node = out.node
        if node.bl_idname == "NodeReroute":
            socket = node.inputs[0]
        elif node.mute:
            passthrough = [l.from_socket for l in node.internal_links if l.to_socket == out]
            if not passthrough:
                return None
            socket = passthrough[0]
        else:
            return out
        seen += 1
    return None


def _mapped_normal(socket):
    """The output socket feeding a Normal input, None where it is the shading normal
    itself: unlinked, or the Geometry node's Normal (Cycles' sd->N, the input's default)."""
    source = linked_source(socket)
    if source is not None and source.node.bl_idname == "ShaderNodeNewGeometry" and source.name == "Normal":
        return None
    return source


def _is_uv_source(out):
    node = out.node
    return ((node.bl_idname == "ShaderNodeTexCoord" and out.name == "UV")
            or (node.bl_idname == "ShaderNodeUVMap" and not node.uv_map))


def socket_default(socket):
    value = getattr(socket, "default_value", 0.0)
    return np.array(value[:3] if len(value) >= 3 else value, np.float64) if hasattr(value, "__len__") else float(value)


def convert_value(value, want):
    """Blender's implicit socket conversions: float <-> colour (luminance). A one-channel
    value (an image's alpha or value average) is a float."""
    value = np.asarray(value, np.float64)
    if value.size == 1:
        value = value.reshape(())
    if want == "color":
        return np.full(3, float(value)) if value.ndim == 0 else value[:3].copy()
    return float(value) if value.ndim == 0 else float(np.dot(value[:3], LUMINANCE))
