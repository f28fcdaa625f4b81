"""Vectorised materials: Lambert + GGX microfacet + dielectric (smooth or rough), summed as given.

The model (per shading point; all functions take N points at once):

    f = diffuse layer(camera side) / pi                     Lambert
      + F(wo.h) M(camera side) D G2 / (4 |n.wo| |n.wi|)      GGX reflection
      + transmission * glass                                dielectric (below)

- The lobes are summed without further weighting: the exporter already weights
  `diffuse`, `spec_tint` and `transmission` (Principled / Diffuse / Glossy / Mix / Add),
  so keeping the energy <= 1 is its job. The glass lobe holds its own (exact dielectric)
  Fresnel reflection, untinted, and tints what it refracts by `transmission_tint`.
- layer: Cycles' Principled dims its diffuse by the directional albedo of the specular
  layer above it (closure_layering_weight), seen from the camera side: wo, or wi on light
  paths (`adjoint`), so f is not reciprocal there. The layer is given apart from the GGX
  lobe (which may also hold a metal's reflection): layer_f0 = F0 x specular tint and
  layer_ior (the IOR of that F0), as Cycles' generalised Schlick Fresnel; its albedo at
  n.w = mu is darkening x mix(f0, 1, s(roughness, mu, ior)) (ggx_albedo's tables), where
  darkening = E_r + Fms (1 - E_r) for Multiscatter GGX (layer_multiscatter; 1 for GGX),
  Fms = Fss E_r_avg / (1 - Fss (1 - E_r_avg)), Fss = mix(f0, 1, s_avg(ior)). The diffuse
  is multiplied by 1 - layer_weight min(1, max over channels of that albedo)
  (layer_weight: the share of the diffuse under a layer).
- D is isotropic GGX with alpha = roughness^2, G2 the height-correlated Smith term.
  The GGX lobe's Fresnel (glossy_fresnel), at c = wo.h, is a sum of the lobes the
  exporter merged into it, each linear in its weights, as Cycles' closures:

      F(c) = spec_tint (f0 + (1 - f0)(1 - c)^5)             Schlick (metals: f0 = base colour; Glossy: f0 = 1)
           + spec_dielectric (S(c, spec_ior) - (1 - c)^5)   the Principled dielectric's edge
           - spec_f82 c (1 - c)^6                           F82-tint (a metal's Specular Tint)

  with f0 = spec_f0 and S(c, eta) = clip((F_dielectric(c, eta) - F0) / (1 - F0), 0, 1)
  the exact dielectric Fresnel remapped from [F0, 1] to [0, 1] (dielectric_edge): a
  Principled dielectric of specular F0 x tint = f0 and IOR eta (of F0, via the Specular
  IOR Level) has spec_dielectric = its weight x (1 - f0), so its F = mix(f0, 1, S), Cycles'
  generalised Schlick with exponent -eta; a metal's F82-tint is Schlick's minus b c (1 - c)^6
  (spec_f82 = weight x b, b from its Specular Tint; 0 when white).
- M: Cycles' Multiscatter GGX energy preservation of the GGX lobe
  (microfacet_ggx_preserve_energy, multiscatter_factor): f times 1 + Fms (1 - E) / E per
  channel, E = E_r(roughness, mu) the albedo of the white single-scattering lobe seen at
  n.w = mu from the camera side and Fms = Fss E_r_avg / (1 - Fss (1 - E_r_avg)) of the
  lobe's single-scattering Fresnel Fss = spec_multiscatter (0: GGX, M = 1). A white lobe
  (F = 1, Fss = 1) then reflects all the light at every roughness. M is a per-point
  constant of the View, so it is taken at wo in both modes: on light paths (`adjoint`)
  wo is the light's side, where Cycles (a camera path) takes the camera's; light paths
  stay energy preserving. The rough glass lobe gets the same energy preservation where
  `multiscatter` is set: f divided by its single-scattering albedo E seen from the
  camera side (ggx_albedo), darkened for coloured tints (_multiscatter_scale).
- Float64 Views (evaluate(), sample(), pdf(): direct light, light paths, local VPLs)
  evaluate F exactly per direction; the gather's float32 View (its plain and its rough
  glass blocks alike) holds the GGX lobe as two terms
  (f0 and Schlick's edge, ggx_factors), so there the dielectric and F82 terms are folded
  into Schlick's edge per point, energy-matched at wo: S(c) ~ k (1 - c)^5 with k =
  s(roughness, mu, eta) / x(roughness, mu), the means of S and of (1 - c)^5 over the lobe
  (ggx_albedo's schlick_s and schlick5; F82's likewise with its f82 table), k at most
  FOLD_LIMIT: the folded lobe reflects what the exact one does within ~1%, per direction
  within ~0.8-1.7x of it (the gather's indirect light only).
- Delta lobes: the GGX lobe becomes a perfect mirror (weight F(n.wo))
  when alpha < ALPHA_DELTA, the glass lobe smooth glass (reflect F, refract
  tint (1 - F)) likewise, or when eta ~ 1. Delta lobes are excluded from evaluate()
  and pdf(); sample() can return them (delta flag), sample_delta() returns only them.
- Rough glass (Walter et al. 2007, "Microfacet Models for Refraction through Rough
  Surfaces"), wi on both sides of the surface:
      reflection   (n.wi > 0)  F(wo.h) D G2 / (4 |n.wo| |n.wi|),         h ~ wo + wi
      refraction   (n.wi < 0)  tint (1 - F(wo.h)) D G2 eta^2 |wo.h| |wi.h| / (|n.wo| |n.wi| |wo + eta wi|^2),
                                                                       h ~ -(wo + eta wi)
  As Cycles, refraction omits the radiance scaling (n_wo / n_wi)^2: this is the radiance
  BTDF times (n_wi / n_wo)^2, a throughput of at most 1 both ways, and smooth glass
  refracts (1 - F). Such a BTDF is not reciprocal, so light paths (wo towards the light)
  use its adjoint, f*(wo, wi) = f(wi, wo): the refraction divided by eta^2 (`adjoint`).
  The factors cancel along closed objects, not through a single surface (a glass panel
  in front of a lamp), where Cycles' choice is the reference. It is sampled as Cycles
  does: a visible normal, then reflection with probability F(wo.h). Cycles' evaluation
  also refracts through half vectors that sampling never refracts through (rough_glass),
  and it evaluates only in light samples: where a connection stands for one (an
  emitter's light, a VPL straight from an emitter) these are included, elsewhere
  (a VPL's light reached by BSDF sampling in Cycles) they are not (`sampled`).
- `ior` is the relative index of refraction seen from the wo side: surface.interaction()
  inverts it on back faces (a ray leaving the glass).
- Mix materials (params_at): a Mix Shader whose factor varies over the surface (an
  image, a node program) is merged at each point from its two materials' parameters by
  lobe_fields' rules, the exporter's for constant factors. A factor that reads the view
  (Fresnel, Layer Weight) takes the hit's wo: the camera side on camera paths and at
  local VPLs. At light-path vertices (VPLs) wo is the light's side, where a camera path
  tracer such as Cycles has the direction towards the camera (each receiver's); the
  BSDF there is a per-point constant at fixed wo, as for the layer and M, so the GGX and
  glass lobes are blended by the factor at the light's angle (their reflection leaves
  near the mirror direction, at that angle to the normal) and the diffuse and its layer
  by the factor's average over the view, which makes the diffuse's reflected flux
  Cycles' exactly (_mixed_sums).
- Mapped normals: evaluate(), evaluate_with_pdf() and sample() given the points' `bump`
  (smooth normals and alpha2) multiply f by Cycles' bump shadowing of the light from wi
  (bump_shadowing: Bump Map Correction on the diffuse); light paths apply it themselves,
  for their arrival direction (distribute/light_tracing.py).

Evaluation goes through View (per-point constants at fixed wo) and ggx_factors (an
elementwise, broadcasting kernel of n.wi and wo.wi): evaluate / pdf / sample use them in
float64, the gather in float32 on whole (points x VPLs) blocks for points without rough
glass (its own path evaluates those with evaluate_points, from the same float32 View and
a GlassView).

Convention (project-wide): f is returned WITHOUT the cosine; wo and wi point away from
the surface; n is the unit shading normal on the wo side.
"""
from dataclasses import dataclass, fields
from functools import lru_cache
import numpy as np

from . import ggx_albedo, sampling

# GGX alpha below which the glossy lobe is a perfect mirror and the glass smooth (roughness ~0.03).
ALPHA_DELTA = 1e-3
# Relative IOR this close to 1 refracts straight through: rough refraction is then a delta lobe.
ETA_DELTA = 1e-3


@dataclass
class BSDFParams:
    """BSDF parameters per shading point, N entries, float32."""
    diffuse: np.ndarray        # (N,3) Lambert albedo
    spec_tint: np.ndarray      # (N,3) colour multiplying the GGX lobe
    spec_f0: np.ndarray        # (N,3) Schlick F0 of the GGX lobe
    alpha: np.ndarray          # (N,) GGX alpha = roughness^2
    transmission: np.ndarray   # (N,) weight of the dielectric lobe (smooth or rough, by alpha)
    ior: np.ndarray            # (N,) relative index of refraction seen from wo's side
    transmission_tint: np.ndarray  # (N,3) colour of what the dielectric lobe refracts
    # (N,) share of the rough glass lobe with Cycles' Multiscatter GGX energy preservation
    # (rough_glass); None = 0, single scattering.
    multiscatter: np.ndarray = None
    # The specular layer over the diffuse (module doc); None = no layer.
    layer_weight: np.ndarray = None        # (N,) share of the diffuse under the layer
    layer_f0: np.ndarray = None            # (N,3)
    layer_ior: np.ndarray = None           # (N,)
    layer_multiscatter: np.ndarray = None  # (N,) share with Multiscatter GGX
    # The GGX lobe's Fresnel beyond Schlick's (module doc); None = 0 (Schlick alone).
    spec_dielectric: np.ndarray = None     # (N,3) edge weight on the exact dielectric Fresnel of spec_ior
    spec_ior: np.ndarray = None            # (N,) that Fresnel's IOR (None = 1.5)
    spec_f82: np.ndarray = None            # (N,3) F82-tint's b (times the lobe weight)
    # (N,3) the single-scattering Fresnel Fss of the GGX lobe's share with Cycles'
    # Multiscatter GGX energy preservation (multiscatter_factor); None = 0, single scattering.
    spec_multiscatter: np.ndarray = None

    def __post_init__(self):
        n = len(self.alpha)
        for name, shape in (("multiscatter", (n,)), ("layer_weight", (n,)), ("layer_f0", (n, 3)), ("layer_ior", (n,)),
                            ("layer_multiscatter", (n,)), ("spec_dielectric", (n, 3)), ("spec_ior", (n,)),
                            ("spec_f82", (n, 3)), ("spec_multiscatter", (n, 3))):
            if getattr(self, name) is None:
                fill = {"layer_ior": 1.0, "spec_ior": 1.5}.get(name, 0.0)
                setattr(self, name, np.full(shape, fill, np.float32))

    def take(self, index) -> "BSDFParams":
        """Entries `index` (integer array, mask or slice)."""
        if isinstance(index, np.ndarray) and index.dtype.kind in "iu":
            # np.take is several times faster than fancy indexing for row gathers.
            return BSDFParams(*(np.take(getattr(self, f.name), index, axis=0) for f in fields(self)))
        return BSDFParams(*(getattr(self, f.name)[index] for f in fields(self)))

    def __len__(self):
        return len(self.alpha)

    @classmethod
    def concatenate(cls, parts) -> "BSDFParams":
        return cls(*(np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))


def _dot(a, b):
    return a[:, 0] * b[:, 0] + a[:, 1] * b[:, 1] + a[:, 2] * b[:, 2]


def _f64(*arrays):
    return tuple(np.asarray(a, np.float64) for a in arrays)


def _mean(c):
    return (c[:, 0] + c[:, 1] + c[:, 2]) * (1.0 / 3.0)


def _normalize(v):
    inv_length = 1.0 / np.maximum(np.sqrt(_dot(v, v)), 1e-300)
    return np.stack([v[:, 0] * inv_length, v[:, 1] * inv_length, v[:, 2] * inv_length], axis=1)


def _sample_texture(texture, uv):
    """Bilinear, wrapped lookup: uv (N,2) with v = 0 at the image bottom -> (N,C) float64."""
    return bilinear(texture.pixels, uv[:, 0], uv[:, 1])


def bilinear(pixels, u, v, wrap_v=True):
    """Bilinear lookup of an image (H, W, C), rows top-down, at texture coordinates (u, v)
    (v up), texel centres at (i + 0.5) / W as Cycles': wrapped in u, and in v unless
    `wrap_v` is False (then clamped)."""
    h, w = pixels.shape[:2]
    x = u * w - 0.5
    y = (1.0 - v) * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    rows = (lambda i: i % h) if wrap_v else (lambda i: np.clip(i, 0, h - 1))   # noqa: E731
    xa, xb = x0 % w, (x0 + 1) % w
    ya, yb = rows(y0), rows(y0 + 1)
    top = pixels[ya, xa] * (1 - fx) + pixels[ya, xb] * fx
    bottom = pixels[yb, xa] * (1 - fx) + pixels[yb, xb] * fx
    return top * (1 - fy) + bottom * fy


# What surface.interaction gives node programs at each hit: name -> (shape per point,
# dtype). Generated and Object coordinates and the colour attribute, interpolated from the
# corners; the view as Cycles' Fresnel and Layer Weight read it: `incoming` (wo, Cycles'
# sd->wi), `shading_normal` (the interpolated normal before normal maps and bump,
# turned to the side the ray came from: sd->N) and `backfacing`.
PROGRAM_ATTRIBUTES = {"generated": ((3,), np.float64), "object": ((3,), np.float64), "color": ((3,), np.float64),
                      "incoming": ((3,), np.float64), "shading_normal": ((3,), np.float64), "backfacing": ((), bool)}


def is_program(texture):
    """Whether an entry of Materials.textures is a node program (export/nodes.py Program:
    called with UVs and point attributes) rather than an image of pixels."""
    return not hasattr(texture, "pixels")


def has_programs(materials):
    """Whether any material reads a node program, which needs the points' attributes."""
    return any(is_program(texture) for texture in materials.textures)


def _texture_values(materials, texture_index, uv, rgb, attributes=None):
    """Texture values for each point (rows where the material has no texture are NaN).
    An entry of materials.textures without pixels is a program the exporter made of a
    node graph (export/nodes.py Program): called with the points' UVs and `attributes`
    (PROGRAM_ATTRIBUTES; zeros for those not given, as the view before it is known)."""
    out = np.full((len(uv), 3 if rgb else 1), np.nan)
    for t in np.unique(texture_index[texture_index >= 0]):
        rows = texture_index == t
        texture = materials.textures[t]
        if not is_program(texture):
            value = _sample_texture(texture, uv[rows])
        else:
            count = int(rows.sum())
            given = {} if attributes is None else attributes
            value = texture(uv[rows], {name: given[name][rows] if name in given else np.zeros((count,) + tail, dtype)
                                       for name, (tail, dtype) in PROGRAM_ATTRIBUTES.items()})
        if rgb:
            out[rows] = value[:, :3] if value.shape[1] >= 3 else value[:, :1]
        else:
            out[rows] = value[:, :1]
    return out


def params_at(materials, material_ids, uv, attributes=None, from_light=False) -> BSDFParams:
    """BSDF parameters of the given materials at texture coordinates uv (and the points'
    `attributes`, which programs in place of textures read: _texture_values).

    A material that is a Mix Shader of two others by a factor that varies (mix_texture:
    an image, or a program such as Fresnel or Layer Weight, which read the view) is
    their merge at each point (_mixed_sums); the others are _own_params. `from_light`:
    the points are light-path vertices, whose wo is the light's side (_mixed_sums).
    """
    params = _own_params(materials, material_ids, uv, attributes)
    if has_mixes(materials):
        ids = np.asarray(material_ids, np.int64)
        rows = np.flatnonzero(materials.mix_texture[ids] >= 0)
        if len(rows):
            mixed = lobe_fields(_mixed_sums(materials, ids[rows], np.asarray(uv, np.float64)[rows],
                                            _attribute_rows(attributes, rows), from_light))
            for name, value in mixed.items():
                if name == "roughness":
                    params.alpha[rows] = np.square(value)
                else:
                    getattr(params, name)[rows] = value
    return params


def has_mixes(materials):
    """Whether any material is a Mix Shader by a varying factor (params_at)."""
    return bool(np.any(materials.mix_texture >= 0))


def _attribute_rows(attributes, rows):
    return None if attributes is None else {name: value[rows] for name, value in attributes.items()}


def _mixed_sums(materials, ids, uv, attributes, from_light=False):
    """Lobe sums at points of Mix materials `ids`: their two materials' (each its own, or
    itself such a mix) blended by the factor texture's channel 0 there, clipped to [0, 1].

    At light-path vertices (`from_light`) wo is the light's side, where Cycles, a camera
    path tracer, has the direction towards the camera: for a VPL each receiver's. A
    factor that reads the view (a program with `reads_view`) then blends the GGX and
    glass sums as at wo, the light's angle, which is the angle of their reflection (it
    leaves near the mirror direction), and the diffuse and its layer by its average over
    the view (_view_averaged): the diffuse's reflected flux is then Cycles' exactly."""
    m = materials
    textures = m.mix_texture[ids]
    factor = np.clip(_texture_values(m, textures, uv, False, attributes)[:, 0], 0.0, 1.0)
    diffuse_factor = factor
    if from_light and attributes is not None:
        reads_view = np.array([getattr(texture, "reads_view", False) for texture in m.textures], bool)
        view = np.flatnonzero(reads_view[textures])
        if len(view):
            diffuse_factor = factor.copy()
            diffuse_factor[view] = _view_averaged(m, textures[view], uv[view], _attribute_rows(attributes, view))
    first = _sums_at(m, m.mix_first[ids], uv, attributes, from_light)
    second = _sums_at(m, m.mix_second[ids], uv, attributes, from_light)
    return mix_lobes(first, second, factor, diffuse_factor)


# Views per point over which a light-path vertex averages a factor that reads the view.
VIEW_SAMPLES = 16


def _view_averaged(materials, textures, uv, attributes):
    """The factor programs `textures` at the points averaged over the view, 2 int f(mu)
    mu dmu: VIEW_SAMPLES incoming directions about the shading normal, stratified in mu^2
    (cosine-distributed) and spread in azimuth by the golden angle."""
    k = np.arange(VIEW_SAMPLES)
    mu = np.sqrt((k + 0.5) / VIEW_SAMPLES)
    phi = k * (np.pi * (3 - np.sqrt(5)))
    sin = np.sqrt(1 - mu * mu)
    local = np.stack([sin * np.cos(phi), sin * np.sin(phi), mu], axis=1)
    n = len(uv)
    repeated = {name: np.repeat(value, VIEW_SAMPLES, axis=0) for name, value in attributes.items()}
    repeated["incoming"] = sampling.to_world(np.tile(local, (n, 1)), repeated["shading_normal"])
    values = _texture_values(materials, np.repeat(textures, VIEW_SAMPLES), np.repeat(uv, VIEW_SAMPLES, axis=0), False,
                             repeated)[:, 0]
    return np.clip(values, 0.0, 1.0).reshape(n, VIEW_SAMPLES).mean(axis=1)


def _sums_at(materials, ids, uv, attributes, from_light=False):
    """Lobe sums of materials `ids` at the points: their own BSDF there with their merge
    weights, or, for a Mix, its blend."""
    own = _own_params(materials, ids, uv, attributes)
    fields_of = {f.name: getattr(own, f.name) for f in fields(own) if f.name != "alpha"}
    fields_of["roughness"] = np.sqrt(own.alpha)
    sums = lobe_sums(fields_of, {name: getattr(materials, field)[ids] for name, field in MIX_WEIGHTS.items()})
    nested = np.flatnonzero(materials.mix_texture[ids] >= 0)
    if len(nested):
        inner = _mixed_sums(materials, ids[nested], uv[nested], _attribute_rows(attributes, nested), from_light)
        for name in LOBE_SUMS:
            sums[name][nested] = inner[name]
    return sums


def _own_params(materials, material_ids, uv, attributes=None) -> BSDFParams:
    """params_at of the material's own fields and textures (a Mix material's are its
    constant merge, which params_at replaces).

    Untextured materials use their precomputed arrays. Textures (channel 0 for the
    scalar ones) replace, as Principled does: roughness, metallic m, and base colour c,
    with diffuse = c * diffuse_scale * (1 - m) and spec_f0 = lerp(dielectric_f0, c, m)
    whenever a base or metallic texture is present (so diffuse_scale excludes the
    metallic factor; without a base texture c is recovered from the untextured diffuse
    and spec_f0). The GGX lobe's Fresnel and multiscattering fields (_GLOSSY_FIELDS) come
    from the Materials arrays of those names (their defaults: Schlick alone, single
    scattering); under a base or metallic texture the dielectric edge weight follows
    1 - metallic, the rest stays the material's. Texture lookups are
    bilinear and wrapped, v = 0 at the image bottom.
    """
    m = materials
    ids = np.asarray(material_ids, np.int64)
    uv = np.asarray(uv, np.float64)
    diffuse = m.diffuse[ids].astype(np.float32)
    spec_f0 = m.specular_f0[ids].astype(np.float32)
    roughness = m.roughness[ids].astype(np.float32)
    base_tex = m.base_texture[ids]
    rough_tex = m.roughness_texture[ids]
    metal_tex = m.metallic_texture[ids]
    if np.any(rough_tex >= 0):
        rows = rough_tex >= 0
        roughness[rows] = np.clip(_texture_values(m, rough_tex, uv, False, attributes)[rows, 0], 0, 1)
    recolour = (base_tex >= 0) | (metal_tex >= 0)
    if np.any(recolour):
        scale = m.diffuse_scale[ids].astype(np.float64)
        metallic = m.metallic[ids].astype(np.float64)
        if np.any(metal_tex >= 0):
            rows = metal_tex >= 0
            metallic[rows] = np.clip(_texture_values(m, metal_tex, uv, False, attributes)[rows, 0], 0, 1)
        # Base colour: the texture, else recovered from the untextured diffuse (or, for
        # a mostly metallic material, from its f0).
        material_metallic = m.metallic[ids].astype(np.float64)[:, None]
        diffuse_weight = scale[:, None] * (1 - material_metallic)
        from_diffuse = m.diffuse[ids] / np.maximum(diffuse_weight, 1e-12)
        from_f0 = (m.specular_f0[ids] - m.dielectric_f0[ids] * (1 - material_metallic)) / np.maximum(material_metallic, 1e-12)
        untextured_base = np.where(diffuse_weight >= material_metallic, from_diffuse, from_f0)
        base = np.where(base_tex[:, None] >= 0, _texture_values(m, base_tex, uv, True, attributes), untextured_base)
        base = np.clip(base, 0, None)
        new_diffuse = base * (scale * (1 - metallic))[:, None]
        new_f0 = m.dielectric_f0[ids] * (1 - metallic)[:, None] + base * metallic[:, None]
        diffuse[recolour] = new_diffuse[recolour]
        spec_f0[recolour] = np.clip(new_f0[recolour], 0, 1)
    spec_tint = m.specular_tint[ids].astype(np.float32)
    glossy = {name: getattr(m, field)[ids].astype(np.float32) for name, field in _GLOSSY_FIELDS.items()}
    if np.any(recolour) and np.any(glossy["spec_dielectric"] > 0):
        # The dielectric lobe's weight goes with 1 - metallic, within the new edge weight.
        share = np.clip((1 - metallic) / np.maximum(1 - m.metallic[ids].astype(np.float64), 1e-12), 0.0, 1.0)
        rescaled = np.minimum(glossy["spec_dielectric"] * share[:, None], spec_tint * (1 - spec_f0))
        glossy["spec_dielectric"][recolour] = np.maximum(rescaled[recolour], 0.0)
    return BSDFParams(diffuse=diffuse, spec_tint=spec_tint, spec_f0=spec_f0,
                      alpha=(roughness * roughness).astype(np.float32),
                      transmission=m.transmission[ids].astype(np.float32), ior=m.ior[ids].astype(np.float32),
                      transmission_tint=m.transmission_tint[ids].astype(np.float32),
                      multiscatter=m.multiscatter[ids].astype(np.float32),
                      layer_weight=m.layer_weight[ids].astype(np.float32), layer_f0=m.layer_f0[ids].astype(np.float32),
                      layer_ior=m.layer_ior[ids].astype(np.float32),
                      layer_multiscatter=m.layer_multiscatter[ids].astype(np.float32), **glossy)


# -- mixing closures -------------------------------------------------------------------
# A mix of closures is linear in their lobe weights: these sums add under Mix and Add
# Shaders (export/materials.py Closure for constant factors, params_at per point for
# varying ones), and lobe_fields is the one place that turns them into a BSDF: diffuse
# and glass weights add (emission too, which the exporter keeps); the GGX lobe's tint
# and its dielectric, F82 and multiscatter terms add, with f0 the tint-weighted mean
# (exact for one roughness); roughness, IOR and the dielectric edges' IOR are means
# weighted by rough_weight (the lobe weights: luminance of w tint), ior_weight and
# spec_ior_weight (the dielectric lobes' weights); the layer parameters are weighted by
# the luminance of the diffuse under the layer (layer_weight its share of the whole
# diffuse); the Multiscatter Fss is the albedo-weighted mean (spec_fss = sum w Fss^2 of
# the Multiscatter closures over spec_fss_weight = sum w Fss of all).
LOBE_SUMS = ("diffuse", "spec_tint", "spec_tint_f0", "rough_sum", "rough_weight", "glass_weight", "glass",
             "glass_multiscatter", "ior_sum", "ior_weight", "layer_weight", "layer_f0", "layer_ior",
             "layer_multiscatter", "spec_dielectric", "spec_ior_sum", "spec_ior_weight", "spec_f82", "spec_fss",
             "spec_fss_weight")
# The sums' weights a BSDF does not hold -> the Materials fields that keep them per
# material, so that lobe_sums can give back a material's sums from its BSDF.
MIX_WEIGHTS = {"rough_weight": "roughness_weight", "ior_weight": "ior_weight",
               "spec_ior_weight": "specular_ior_weight", "spec_fss_weight": "specular_fss_weight"}
# Rec. 709 luminance of scene-linear RGB (Blender's colour -> float, Cycles' rgb_to_gray).
LUMINANCE = np.array([0.2126, 0.7152, 0.0722])
_MIX_EPS = 1e-8


def _times(c, w):
    """Colours c (N,3) times per-point weights w (N,), column by column as _scale, or one
    material's (3,) times a float."""
    c = np.asarray(c)
    return _scale(c, w) if c.ndim == 2 else c * w


def _ratio(num, den, default=0.0):
    """num / den, `default` where den is 0; colours num over per-point den column by column."""
    num, den = np.asarray(num), np.asarray(den)
    if num.ndim == 2 and den.ndim == 1:
        return np.stack([_ratio(num[:, k], den, default) for k in range(3)], axis=1)
    return np.where(den > _MIX_EPS, num / np.maximum(den, _MIX_EPS), default)


def lobe_fields(s) -> dict:
    """The BSDF (BSDFParams' fields, with `roughness` for alpha) of lobe sums `s` ({name
    in LOBE_SUMS: value}): per point, (N,) and (N,3) arrays, or of one material, floats
    and (3,) arrays."""
    tint, glass, layer = np.asarray(s["spec_tint"]), np.asarray(s["glass_weight"]), np.asarray(s["layer_weight"])
    f0 = _ratio(s["spec_tint_f0"], tint)
    under = np.asarray(s["diffuse"]) @ LUMINANCE.astype(tint.dtype)
    return dict(
        diffuse=np.asarray(s["diffuse"]), spec_tint=tint, spec_f0=f0,
        roughness=_ratio(s["rough_sum"], s["rough_weight"], 0.5),
        transmission=np.minimum(glass, 1.0),
        transmission_tint=np.clip(_ratio(s["glass"], glass, 1.0), 0.0, 1.0),
        multiscatter=_ratio(s["glass_multiscatter"], glass), ior=_ratio(s["ior_sum"], s["ior_weight"], 1.5),
        layer_weight=np.where(layer > _MIX_EPS, np.minimum(layer / np.maximum(under, _MIX_EPS), 1.0), 0.0),
        layer_f0=_ratio(s["layer_f0"], layer), layer_ior=_ratio(s["layer_ior"], layer, 1.0),
        layer_multiscatter=_ratio(s["layer_multiscatter"], layer),
        spec_dielectric=np.clip(s["spec_dielectric"], 0.0, tint * (1 - f0)),
        spec_ior=_ratio(s["spec_ior_sum"], s["spec_ior_weight"], 1.5), spec_f82=np.asarray(s["spec_f82"]),
        spec_multiscatter=_ratio(s["spec_fss"], s["spec_fss_weight"]))


def lobe_sums(p, weights) -> dict:
    """The lobe sums of a BSDF `p` (lobe_fields' keys) whose weights the BSDF does not hold
    are `weights` (MIX_WEIGHTS' keys): lobe_fields' inverse where it clips nothing."""
    glass = np.asarray(p["transmission"])
    layer = p["layer_weight"] * (np.asarray(p["diffuse"]) @ LUMINANCE.astype(glass.dtype))
    w = weights
    return dict(
        diffuse=p["diffuse"], spec_tint=p["spec_tint"], spec_tint_f0=p["spec_tint"] * p["spec_f0"],
        rough_sum=p["roughness"] * w["rough_weight"], rough_weight=w["rough_weight"], glass_weight=glass,
        glass=_times(p["transmission_tint"], glass), glass_multiscatter=p["multiscatter"] * glass,
        ior_sum=p["ior"] * w["ior_weight"], ior_weight=w["ior_weight"], layer_weight=layer,
        layer_f0=_times(p["layer_f0"], layer), layer_ior=p["layer_ior"] * layer,
        layer_multiscatter=p["layer_multiscatter"] * layer, spec_dielectric=p["spec_dielectric"],
        spec_ior_sum=p["spec_ior"] * w["spec_ior_weight"], spec_ior_weight=w["spec_ior_weight"],
        spec_f82=p["spec_f82"], spec_fss=p["spec_multiscatter"] * w["spec_fss_weight"],
        spec_fss_weight=w["spec_fss_weight"])


# The sums of the diffuse lobe and of the specular layer over it (the rest: GGX and glass).
_DIFFUSE_SUMS = ("diffuse", "layer_weight", "layer_f0", "layer_ior", "layer_multiscatter")


def mix_lobes(a, b, factor, diffuse_factor=None) -> dict:
    """Lobe sums of Mix Shader(factor, a, b): (1 - factor) a + factor b, per point
    (factor (N,)) or of one material (a float); the diffuse and its layer by
    `diffuse_factor` where given (light-path vertices: _mixed_sums)."""
    out = {}
    for name in LOBE_SUMS:
        x, y = np.asarray(a[name]), np.asarray(b[name])
        f = np.asarray(factor if diffuse_factor is None or name not in _DIFFUSE_SUMS else diffuse_factor)
        f = f.astype(x.dtype) if f.ndim else f
        out[name] = _times(x, 1 - f) + _times(y, f) if x.ndim > f.ndim else (1 - f) * x + f * y
    return out


# BSDFParams' (and lobe_fields') names -> the Materials fields of the same values, where
# they differ.
MATERIAL_FIELDS = {"spec_tint": "specular_tint", "spec_f0": "specular_f0", "spec_dielectric": "specular_dielectric",
                   "spec_ior": "specular_ior", "spec_f82": "specular_f82", "spec_multiscatter": "specular_multiscatter"}
# The GGX lobe's Fresnel and multiscattering fields, which params_at takes from Materials
# as they are (their defaults: Schlick alone, single scattering).
_GLOSSY_FIELDS = {name: MATERIAL_FIELDS[name] for name in ("spec_dielectric", "spec_ior", "spec_f82",
                                                           "spec_multiscatter")}


# Floor on n.wo and on 1 + wo.wi in the GGX terms: keeps them finite, in float32 too, for
# directions at or below the horizon, whose results the callers mask or weight by zero.
TINY = 1e-12


def has_glossy(params) -> np.ndarray:
    """True where the GGX lobe is rough (evaluated, not a mirror) and has weight."""
    return (params.alpha >= ALPHA_DELTA) & any_positive(params.spec_tint)


def has_rough_glass(params) -> np.ndarray:
    """True where the glass lobe is rough (evaluated on both sides of the surface) and has weight."""
    return (params.alpha >= ALPHA_DELTA) & (params.transmission > 0) & (np.abs(params.ior - 1) > ETA_DELTA)


def has_layer(params) -> np.ndarray:
    """True where a specular layer dims the diffuse (module doc)."""
    return params.layer_weight > 0


@lru_cache(maxsize=64)
def _mean_fresnel(ior):
    """Cosine-weighted hemispherical mean of the dielectric Fresnel, 2 int_0^1 F mu dmu."""
    mu = (np.arange(256) + 0.5) / 256
    return float(np.mean(fresnel_dielectric(mu, np.float64(ior))[0] * 2 * mu))


def layer(params, mu, index=None) -> np.ndarray:
    """(N,) float64 factor on the diffuse of each point (or of entries `index` of params)
    for the camera side at n.w = mu (module doc); 1 without a layer."""
    weight = params.layer_weight if index is None else np.take(params.layer_weight, index)
    out = np.ones(len(weight))
    found = np.flatnonzero(weight > 0)
    if len(found) == 0:
        return out
    rows = found if index is None else np.take(index, found)
    ior = np.maximum(np.take(params.layer_ior, rows).astype(np.float64), 1.0)
    e, e_avg, s = ggx_albedo.reflection_albedo(np.sqrt(np.take(params.alpha, rows).astype(np.float64)),
                                               np.take(mu, found), ior)
    f0_ior = np.square((ior - 1) / (ior + 1))
    unique, inverse = np.unique(ior, return_inverse=True)
    mean_fresnel = np.array([_mean_fresnel(float(i)) for i in unique])[inverse]
    s_avg = np.clip((mean_fresnel - f0_ior) / np.maximum(1 - f0_ior, 1e-12), 0.0, 1.0)
    multiscatter = np.take(params.layer_multiscatter, rows).astype(np.float64)
    f0 = np.take(params.layer_f0, rows, axis=0).astype(np.float64)
    albedo = np.zeros(len(rows))
    for k in range(3):
        fms = _multibounce(f0[:, k] + (1 - f0[:, k]) * s_avg, e_avg)
        darkening = 1 + multiscatter * (e + fms * (1 - e) - 1)
        albedo = np.maximum(albedo, darkening * (f0[:, k] + (1 - f0[:, k]) * s))
    out[found] = 1 - np.take(weight, found) * np.minimum(albedo, 1.0)
    return out


# Points of layer_table's mu grid: a lookup between them is within ~1e-3 of layer().
LAYER_TABLE_SIZE = 33
_LAYER_TABLE_CHUNK = 2048


def layer_table(params) -> np.ndarray:
    """(N, LAYER_TABLE_SIZE) float32 layer() at mu = 0 .. 1 evenly, for layer_lookup."""
    n = len(params.alpha)
    mu = np.linspace(0.0, 1.0, LAYER_TABLE_SIZE)
    table = np.empty((n, LAYER_TABLE_SIZE), np.float32)
    # Points a chunk at a time: each is repeated per mu (100k VPLs at once took ~1.7 GB).
    for first in range(0, n, _LAYER_TABLE_CHUNK):
        rows = np.arange(first, min(first + _LAYER_TABLE_CHUNK, n))
        repeated = params.take(np.repeat(rows, LAYER_TABLE_SIZE))
        table[rows] = layer(repeated, np.tile(mu, len(rows))).reshape(len(rows), LAYER_TABLE_SIZE)
    return table


def layer_lookup(table, rows, mu) -> np.ndarray:
    """layer() of points `rows` of layer_table `table` at mu (float32, linear in mu)."""
    f = np.clip(mu, 0.0, 1.0) * np.float32(LAYER_TABLE_SIZE - 1)
    j = np.minimum(f.astype(np.int64), LAYER_TABLE_SIZE - 2)
    f -= j
    flat = table.ravel()
    j += rows * LAYER_TABLE_SIZE
    low = np.take(flat, j)
    return low + f * (np.take(flat, j + 1) - low)


def bump_shadowing(cos_smooth, cos_mapped, smooth_mapped, alpha2):
    """Cycles' bump_shadowing_term (closure/bsdf.h) of a mapped normal N for light arriving
    from wi, from cos_smooth = Ns.wi, cos_mapped = N.wi, smooth_mapped = Ns.N (Ns the
    smooth normal) and alpha2 (surface.bump_alpha2; 0 without Bump Map Correction), in
    their dtype, broadcasting: (every lobe's factor, the diffuse's). Every lobe is 0 where
    wi and N lie on different sides of the smooth surface than they should (light leaking
    to the back of opaque geometry); the diffuse is further dimmed by the GGX shadowing
    G1(alpha2, |Ns.wi|), alpha2 = min(tan^2 d / 8, 1) for the deviation d of N from Ns
    (Conty Estevez et al. 2019, "A Microfacet-Based Shadowing Function to Solve the Bump
    Terminator Problem"). 1 and 1 where N = Ns."""
    lobes = (cos_smooth * smooth_mapped * cos_mapped >= 0).astype(np.result_type(cos_smooth, alpha2))
    cos_i = np.abs(cos_smooth)
    tan2 = 1 / np.maximum(cos_i * cos_i, TINY) - 1
    g1 = 2 / (1 + np.sqrt(1 + alpha2 * np.maximum(tan2, 0)))
    softened = np.where(cos_i < 1e-6, 0, g1)
    return lobes, lobes * np.where(alpha2 > 0, softened, 1).astype(lobes.dtype)


def bump_factors(bump, n, wi):
    """bump_shadowing (N,) of points with `bump` = (smooth normals, alpha2)
    (SurfacePoints.bump) at their normals n for light from wi, float64; (None, None) for
    bump None."""
    if bump is None:
        return None, None
    smooth, alpha2 = _f64(*bump)
    return bump_shadowing(_dot(smooth, wi), _dot(n, wi), _dot(smooth, n), alpha2)


def is_pure_diffuse(params) -> np.ndarray:
    """True where the BSDF has no lobe but the diffuse (no GGX lobe, mirror or glass)."""
    return ~any_positive(params.spec_tint) & (params.transmission <= 0)


def is_delta(params) -> np.ndarray:
    """True where the surface has no non-delta lobe (mirror, smooth glass, or black):
    camera paths continue through it, it holds no VPLs and VPLs do not light it."""
    return ~(any_positive(params.diffuse) | has_glossy(params) | has_rough_glass(params))


def has_delta_lobe(params) -> np.ndarray:
    """True where the surface has a mirror reflection or smooth refraction with weight
    (sample_delta follows it), whatever its other lobes."""
    smooth = params.alpha < ALPHA_DELTA
    return smooth & (any_positive(params.spec_tint) | any_positive(params.spec_dielectric) | (params.transmission > 0))


def any_positive(c):
    """(N,) True where any of the three columns of c is positive (columns compared one by one:
    NumPy reduces (N,3) along its rows slowly)."""
    return (c[:, 0] > 0) | (c[:, 1] > 0) | (c[:, 2] > 0)


# (N,3) x (N,) products and selections column by column: NumPy broadcasts an (N,1) array
# against (N,3) with a length-3 inner loop, several times slower.
def _scale(a, s):
    """a * s[:, None]."""
    return np.stack([a[:, 0] * s, a[:, 1] * s, a[:, 2] * s], axis=1)


def _where_rows(mask, a, b):
    """np.where(mask[:, None], a, b) for (N,3) a and b."""
    return np.stack([np.where(mask, a[:, k], b[:, k]) for k in range(3)], axis=1)


def schlick(f0, cos):
    c = np.clip(1.0 - cos, 0.0, 1.0)
    c5 = (c * c) * (c * c) * c
    return np.stack([f0[:, k] + (1.0 - f0[:, k]) * c5 for k in range(3)], axis=1)


def fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance for relative IOR eta = n_t / n_i -> (F, cos_t);
    F = 1 and cos_t = 0 under total internal reflection."""
    sin2_t = (1.0 - cos_i * cos_i) / (eta * eta)
    tir = sin2_t >= 1.0
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - sin2_t))
    rs = (cos_i - eta * cos_t) / np.maximum(cos_i + eta * cos_t, 1e-300)
    rp = (eta * cos_i - cos_t) / np.maximum(eta * cos_i + cos_t, 1e-300)
    return np.where(tir, 1.0, 0.5 * (rs * rs + rp * rp)), cos_t


def glossy_fresnel(params, cos) -> np.ndarray:
    """(N,3) float64 spec_tint x F(wo.h) of the GGX lobe (module doc) at wo.h = `cos` (N,):
    Schlick's, with the dielectric edge swapped in for spec_dielectric and F82-tint's term,
    at least 0 (Cycles clamps F82-tint's)."""
    cos = np.clip(np.asarray(cos, np.float64), 0.0, 1.0)
    out = schlick(params.spec_f0.astype(np.float64), cos) * params.spec_tint.astype(np.float64)
    exact = _exact_rows(params)
    if len(exact):
        c = cos[exact]
        u = 1.0 - c
        edge = dielectric_edge(c, params.spec_ior[exact].astype(np.float64)) - u ** 5
        f82 = c * u ** 6
        out[exact] += (params.spec_dielectric[exact].astype(np.float64) * edge[:, None]
                       - params.spec_f82[exact].astype(np.float64) * f82[:, None])
        out[exact] = np.maximum(out[exact], 0.0)   # as Cycles' F82-tint
    return out


# n.wo floor of the GGX peak estimate (grazing views).
PEAK_MIN_COS = 0.05


def glossy_peak_ratio(params, normal, wo):
    """(N,) the GGX lobe's f cos at its peak over a white Lambert's cos / pi, about
    F(wo) / (4 alpha^2 n.wo) (D peaks at 1 / (pi alpha^2)); 0 without a rough GGX lobe."""
    cos_o = np.clip(np.sum(normal * wo, axis=1), PEAK_MIN_COS, 1.0)
    fresnel = np.asarray(glossy_fresnel(params, cos_o)) @ LUMINANCE
    alpha = np.maximum(params.alpha.astype(np.float64), ALPHA_DELTA)
    return np.where(has_glossy(params), fresnel / (4.0 * alpha * alpha * cos_o), 0.0)


def dielectric_edge(cos, eta):
    """Cycles' Principled dielectric Fresnel remapped to 0 at normal incidence and 1 at
    grazing: clip((F(cos, eta) - F0) / (1 - F0), 0, 1), F0 = ((eta - 1) / (eta + 1))^2, so
    that mix(f0, 1, edge) is its Fresnel of F0 f0 (ggx_gen_schlick_ior_s's integrand)."""
    eta = np.maximum(eta, 1.0 + 1e-6)
    f0 = np.square((eta - 1.0) / (eta + 1.0))
    fresnel, _ = fresnel_dielectric(cos, eta)
    return np.clip((fresnel - f0) / (1.0 - f0), 0.0, 1.0)


def _exact_rows(params):
    """Points whose GGX lobe has Fresnel terms beyond Schlick's."""
    return np.flatnonzero(any_positive(params.spec_dielectric) | any_positive(np.abs(params.spec_f82)))


def multiscatter_factor(params, mu) -> np.ndarray:
    """(3, N) float64 Cycles' Multiscatter GGX energy preservation of the GGX lobe
    (microfacet_ggx_preserve_energy) seen at n.wo = mu (N,): 1 + Fms (1 - E) / E per
    channel, E = E_r(roughness, mu) the albedo of the white single-scattering lobe and
    Fms = Fss E_r_avg / (1 - Fss (1 - E_r_avg)) the multi-bounce Fresnel of Fss =
    spec_multiscatter (ggx_albedo's tables); 1 where that is 0."""
    fss = params.spec_multiscatter
    out = np.ones((3, len(fss)))
    found = np.flatnonzero(any_positive(fss))
    if len(found):
        roughness = np.sqrt(np.maximum(params.alpha[found].astype(np.float64), ALPHA_DELTA))
        e, e_avg, _ = ggx_albedo.reflection_albedo(roughness, np.take(mu, found), np.full(len(found), 1.5))
        missing = (1.0 - e) / np.maximum(e, 1e-6)
        out[:, found] = 1.0 + _multibounce(fss[found].astype(np.float64).T, e_avg) * missing
    return out


# Largest factor on Schlick's edge by which a folded View stands in for the dielectric
# edge (view(): energy-matched, S_mean / x_mean). Near normal incidence that ratio grows
# without bound while the dielectric edge itself vanishes (F ~ F0): the cap keeps the
# edge's folded value in the lobe's tails within a few times the exact one, at the price
# of up to ~1% of a sharp lobe's F near normal incidence.
FOLD_LIMIT = 16.0


@dataclass
class View:
    """The non-delta lobes of N points seen from fixed directions wo, reduced to per-point
    constants so that f(wo, wi) costs a few operations per direction wi:

        f(wo, wi) = diffuse + spec_base * s + spec_edge * t  (+ the exact terms below),
        (s, t) = ggx_factors(cos_o, alpha2, smith_o, n.wi, wo.wi)

    for wi above the horizon (0 below). The GGX lobe tint F D G2 / (4 n.wo n.wi) is split
    along Schlick's F = f0 + (1 - f0)(1 - wo.h)^5, its per-point factor a^2 / (2 pi n.wo)
    and its Multiscatter GGX factor (multiscatter_factor, at wo) folded into spec_base and
    spec_edge. An exact View (float64: evaluate(), sample()) adds the lobe's dielectric and
    F82 terms per direction (spec_dielectric (S(wo.h) s - t), spec_f82 wo.h (1 - wo.h)^6 s
    subtracted); a folded one (float32: the gather's kernel, whose two GGX factors cannot
    hold them) puts them into spec_edge, energy-matched at wo (module doc). All-zero where
    wo is below the horizon. Colours are channels-first (3, N): the arithmetic on them runs
    along N."""
    diffuse: np.ndarray     # (3,N) albedo / pi
    spec_base: np.ndarray   # (3,N) tint f0 a^2 / (2 pi n.wo); 0 without a rough glossy lobe
    spec_edge: np.ndarray   # (3,N) tint (1 - f0) a^2 / (2 pi n.wo); 0 likewise
    cos_o: np.ndarray       # (N,) n.wo, floored at TINY
    alpha2: np.ndarray      # (N,) a^2, floored at ALPHA_DELTA^2 so the GGX terms stay finite
    smith_o: np.ndarray     # (N,) sqrt(1 + a^2 tan^2 theta_o) = 1 + 2 Lambda(wo)
    glossy: np.ndarray      # (N,) bool: spec_base and spec_edge are non-zero
    # Exact Views only, None where no point has them: (3,N) spec_dielectric and spec_f82
    # times the factors of spec_edge, and (N,) the dielectric edge's IOR.
    spec_dielectric: np.ndarray = None
    spec_f82: np.ndarray = None
    eta: np.ndarray = None

    def take(self, index) -> "View":
        """Entries `index` (integer array)."""
        def pick(a):
            return None if a is None else np.take(a, index, axis=-1)
        return View(*(pick(getattr(self, f.name)) for f in fields(View)))


def view(params, n, wo, dtype=np.float64, layered=True, exact=None) -> View:
    """View constants of `params` at unit normals n for directions wo, in `dtype`; the
    diffuse under a specular layer is dimmed as seen from wo where `layered` (wo on the
    camera side), else left to the caller (wi on the camera side: _value's diffuse_scale).
    `exact` (default: float64 Views) keeps the GGX lobe's dielectric and F82 terms per
    direction, else they are folded into spec_edge."""
    exact = np.dtype(dtype) == np.float64 if exact is None else exact
    cos = _dot(np.asarray(n, dtype), np.asarray(wo, dtype))
    above = cos > 0
    cos_o = np.clip(cos, TINY, 1.0)
    alpha2 = np.square(np.maximum(params.alpha.astype(dtype), ALPHA_DELTA))
    glossy = has_glossy(params) & above
    scale = np.where(glossy, alpha2 / (2 * np.pi * cos_o), 0.0).astype(np.float64)
    # A pure diffuse is lit from wherever its normal faces the light, seen from any side
    # of it (Cycles' diffuse reads only N.wi): a mapped normal may face away from wo.
    lit = np.where(above | is_pure_diffuse(params), 1 / np.pi, 0.0)
    if layered and has_layer(params).any():
        lit = lit * layer(params, cos_o)
    lit = lit.astype(dtype)
    tint = params.spec_tint.astype(np.float64).T
    f0 = params.spec_f0.astype(np.float64).T
    base, edge = tint * f0, tint * (1 - f0)
    dielectric = f82 = eta = None
    rows = np.flatnonzero(glossy)
    if len(rows):
        scale = scale * multiscatter_factor(params, cos_o.astype(np.float64))
        special = np.take(rows, np.flatnonzero(any_positive(params.spec_dielectric[rows])
                                               | any_positive(np.abs(params.spec_f82[rows]))))
        if len(special):
            d, b = params.spec_dielectric.astype(np.float64).T, params.spec_f82.astype(np.float64).T
            if exact:
                dielectric, f82, eta = d, b, params.spec_ior.astype(np.float64)
            else:
                roughness = np.sqrt(params.alpha[special].astype(np.float64))
                mu = cos_o[special].astype(np.float64)
                _, _, s_mean = ggx_albedo.reflection_albedo(roughness, mu, params.spec_ior[special].astype(np.float64))
                x_mean, y_mean = ggx_albedo.edge_albedo(roughness, mu)
                x_mean = np.maximum(x_mean, 1e-30)
                fold = np.minimum(s_mean / x_mean, FOLD_LIMIT) - 1.0
                edge = edge.copy()
                edge[:, special] += d[:, special] * fold - b[:, special] * (y_mean / x_mean)
                # Never below -f0 (f stays >= 0 at grazing), as F82-tint's own clamp.
                edge[:, special] = np.maximum(edge[:, special], -base[:, special])
    cast = lambda a: None if a is None else (a * scale).astype(dtype)
    return View(np.stack([params.diffuse[:, k] * lit for k in range(3)]), cast(base), cast(edge), cos_o, alpha2,
                _smith(alpha2, cos_o), glossy, cast(dielectric), cast(f82), eta)


def _smith(alpha2, cos):
    """sqrt(1 + a^2 tan^2 theta) = 1 + 2 Lambda: the height-correlated Smith term is
    G2 = 1 / (1 + Lambda_o + Lambda_i) = 2 / (S_o + S_i), G1 = 2 / (1 + S)."""
    return np.sqrt(1.0 + alpha2 * (1.0 / np.square(cos) - 1.0))


def _half_vector(cos_o, alpha2, cos_i, wo_wi, q, d):
    """Writes 1 + wo.wi to q and the squared GGX denominator (1 - (n.h)^2 (1 - a^2))^2
    (D = a^2 / (pi that)) to d, at h = (wo + wi) / |wo + wi|, from cosines alone:
    |wo + wi|^2 = 2 (1 + wo.wi) = 4 (wo.h)^2 and n.h = (n.wo + n.wi) / |wo + wi|.
    q may be wo_wi itself."""
    np.add(wo_wi, 1.0, out=q)
    np.maximum(q, TINY, out=q)
    np.add(cos_o, cos_i, out=d)
    np.square(d, out=d)
    d /= q                              # 2 (n.h)^2
    np.minimum(d, 2.0, out=d)           # (n.h)^2 <= 1 keeps the denominator >= a^2
    d *= (1.0 - alpha2) * 0.5
    np.subtract(1.0, d, out=d)
    np.square(d, out=d)


def _factors(alpha2, smith_o, cos_i, q, denom2, s):
    """(s, t) of ggx_factors from _half_vector's q and denom2: s is written to `s`, t to
    denom2's array; cos_i and q are overwritten. Uses n.wi S_i = sqrt(a^2 + (1 - a^2) n.wi^2),
    finite down to n.wi = 0."""
    cos = np.maximum(cos_i, 0.0, out=cos_i)
    np.square(cos, out=s)
    s *= 1.0 - alpha2
    s += alpha2
    np.sqrt(s, out=s)
    s += np.multiply(cos, smith_o, out=cos)
    s *= denom2
    np.reciprocal(s, out=s)
    q *= 0.5
    c = np.sqrt(q, out=q)                   # wo.h
    np.subtract(1.0, c, out=c)
    t = np.square(c, out=denom2)
    np.square(t, out=t)
    t *= c
    t *= s
    return s, t


def ggx_factors(cos_o, alpha2, smith_o, cos_i, wo_wi, out=None):
    """(s, t) of View.

    s = 1 / ((1 - (n.h)^2 (1 - a^2))^2 (S_o + S_i) n.wi) and t = s (1 - wo.h)^5, for
    directions given by n.wi and wo.wi; the per-point constants (View fields) broadcast
    against them, e.g. (N,1) constants with (N,M) directions. In the dtype of the inputs,
    finite for any input, meaningful where n.wi > 0. With `out` = (s, t) arrays of the
    result shape the results go there and cos_i, wo_wi (of that shape too) serve as
    working memory: no temporaries."""
    if out is None:
        shape = np.broadcast_shapes(np.shape(cos_o), np.shape(cos_i), np.shape(wo_wi))
        dtype = np.result_type(cos_i, wo_wi)
        out = np.empty(shape, dtype), np.empty(shape, dtype)
        cos_i, wo_wi = np.array(np.broadcast_to(cos_i, shape)), np.array(np.broadcast_to(wo_wi, shape))
    s, t = out
    _half_vector(cos_o, alpha2, cos_i, wo_wi, wo_wi, t)
    return _factors(alpha2, smith_o, cos_i, wo_wi, t, s)


@dataclass
class _Lobes:
    """Lobe weights at wo and the probabilities with which sample() picks them."""
    above: np.ndarray             # (N,) bool: wo above the horizon (else no non-delta value)
    glossy: np.ndarray            # (N,) bool: the GGX lobe is rough (not a mirror)
    rough_glass: np.ndarray       # (N,) bool: the glass lobe is rough (non-delta) and wo above
    reflect: np.ndarray           # (N,3) delta reflection weight (mirror + smooth glass reflection)
    refract: np.ndarray           # (N,3) delta refraction weight
    cos_t: np.ndarray             # cosine of the refracted direction
    p_diffuse: np.ndarray
    p_glossy: np.ndarray
    p_glass: np.ndarray           # the rough glass lobe (reflection and refraction)
    p_reflect: np.ndarray
    p_refract: np.ndarray
    diffuse: np.ndarray           # (N,3) the diffuse albedo, under the layer seen from wo
    spec_albedo: np.ndarray       # (N,3) the GGX lobe's albedo estimate (its Fresnel at wo)
    fresnel: np.ndarray           # (N,) the glass lobe's dielectric reflectance at wo


def _refraction_scale(eta, adjoint):
    """Refraction's value in `adjoint` mode relative to the camera's (module doc)."""
    return 1.0 / (eta * eta) if adjoint else np.ones_like(eta)


def _lobes(params, n, wo, adjoint=False) -> _Lobes:
    cos = _dot(n, wo)
    cos_o = np.clip(cos, 0.0, 1.0)
    # Picked by the camera's layered diffuse in both modes (so pdf() serves both).
    diffuse = _scale(params.diffuse.astype(np.float64), layer(params, cos_o))
    spec_albedo = np.maximum(glossy_fresnel(params, cos_o), 0.0)
    glossy = has_glossy(params)
    rough_glass = has_rough_glass(params)
    eta = params.ior.astype(np.float64)
    fresnel, cos_t = fresnel_dielectric(cos_o, eta)
    glass = params.transmission.astype(np.float64)
    smooth = np.where(rough_glass, 0.0, glass)
    refracted = 1.0 - fresnel
    glass_tint = params.transmission_tint.astype(np.float64)
    mirror = np.where(params.alpha < ALPHA_DELTA, 1.0, 0.0)
    reflect = np.stack([mirror * spec_albedo[:, k] + smooth * fresnel for k in range(3)], axis=1)
    refract = np.stack([smooth * refracted * glass_tint[:, k] for k in range(3)], axis=1)
    # The rough glass lobe is picked by its smooth counterpart's albedo. The pick
    # probabilities are the camera's in both modes, so pdf() serves both.
    w_glass = np.where(rough_glass, glass * (fresnel + refracted * _mean(glass_tint)), 0.0)
    w = np.stack([_mean(diffuse), np.where(glossy, _mean(spec_albedo), 0.0), w_glass, _mean(reflect), _mean(refract)])
    refract *= _refraction_scale(eta, adjoint)[:, None]
    total = w.sum(axis=0)
    p = w / np.where(total > 0, total, 1.0)
    return _Lobes(cos > 0, glossy, rough_glass & (cos > 0), reflect, refract, cos_t, *p, diffuse, spec_albedo, fresnel)


def _value(v, cos_i, wo_wi, half=None, diffuse_scale=None):
    """f for directions given by n.wi and wo.wi (N,), from View v; `half` reuses
    _half_vector's (q, denom2) (consumed); `diffuse_scale` (N,) multiplies the diffuse
    (the layer seen from wi, for Views not `layered`)."""
    upper = cos_i > 0
    diffuse = v.diffuse if diffuse_scale is None else v.diffuse * diffuse_scale
    if not v.glossy.any():
        return np.stack([np.where(upper, d, 0.0) for d in diffuse], axis=1)
    if half is None:
        half = np.empty_like(cos_i), np.empty_like(cos_i)
        _half_vector(v.cos_o, v.alpha2, cos_i, wo_wi, *half)
    s, t = _factors(v.alpha2, v.smith_o, cos_i.copy(), *half, np.empty_like(cos_i))
    glossy = [b * s + e * t for b, e in zip(v.spec_base, v.spec_edge)]
    if v.spec_dielectric is not None:
        u = np.clip(half[0], 0.0, 1.0)     # 1 - wo.h, as _factors leaves it
        c = 1.0 - u
        swapped = s * dielectric_edge(c, v.eta) - t
        f82 = s * c * np.square(np.square(u) * u)
        # F >= 0, as Cycles' F82-tint clamps it (a dark Specular Tint dips below 0).
        glossy = [np.maximum(g + w * swapped - b * f82, 0.0) for g, w, b in zip(glossy, v.spec_dielectric, v.spec_f82)]
    return np.stack([np.where(upper, d + g, 0.0) for d, g in zip(diffuse, glossy)], axis=1)


def _half_vector_of(v, cos_i, wo_wi):
    half = np.empty_like(cos_i), np.empty_like(cos_i)
    _half_vector(v.cos_o, v.alpha2, cos_i, wo_wi, *half)
    return half


def _density(v, lobes, cos_i, wo_wi, denom2):
    """Non-delta pdf of the diffuse and GGX lobes from View v, _lobes and the squared GGX
    denominator. Visible-normal sampling: pdf(wi) = G1(wo) D(h) / (4 n.wo), also below the
    horizon (sample() produces those directions too, with zero weight) wherever n.h > 0
    and wo.h > 0. _add_rough_glass adds the glass lobe's."""
    pdf = lobes.p_diffuse * np.maximum(cos_i, 0.0) * (1.0 / np.pi)
    if lobes.glossy.any():
        reachable = lobes.glossy & (v.cos_o + cos_i > 0) & (wo_wi > -1.0)
        glossy = v.alpha2 / (2 * np.pi * v.cos_o * (1.0 + v.smith_o) * denom2)
        pdf += np.where(reachable, lobes.p_glossy * glossy, 0.0)
    return np.where(lobes.above, pdf, 0.0)


@dataclass
class _GlassParams:
    """The BSDFParams fields rough_glass reads."""
    ior: np.ndarray
    alpha: np.ndarray
    transmission_tint: np.ndarray
    multiscatter: np.ndarray

    @classmethod
    def take(cls, params, index):
        return cls(*(np.take(getattr(params, f.name), index, axis=0) for f in fields(cls)))


def rough_glass(params, cos_o, cos_i, wo_wi, adjoint=False, sampled=False):
    """The rough glass lobe of points that have one (has_rough_glass, n.wo > 0), for
    directions given by n.wi and wo.wi: (f (M,3) float64 per unit `transmission`, its
    sampling density (M,) once the lobe is picked). The density counts both ways sample()
    reaches wi: reflection about h ~ wo + wi and refraction through h ~ -(wo + eta wi)
    (either may land on the other side of the surface). `sampled` (bool or (M,) bool):
    the value sample() weights with, only the refractions it produces. Points with
    `multiscatter` get the energy preservation of Cycles' Multiscatter GGX
    (_multiscatter_scale) on f, not on the density."""
    eta = params.ior.astype(np.float64)
    alpha2 = np.square(params.alpha.astype(np.float64))
    cos_o = np.maximum(cos_o, TINY)
    smith_o = _smith(alpha2, cos_o)
    abs_i = np.maximum(np.abs(cos_i), TINY)
    g1 = 2.0 / (1.0 + smith_o)
    g2 = _smith_g2(alpha2, smith_o, abs_i)
    reflected = _glass_reflection(eta, alpha2, cos_o, cos_i, wo_wi)
    pdf = np.where(cos_o + cos_i > 0, reflected * g1 / (4.0 * cos_o), 0.0)
    f_reflect = np.where(cos_i > 0, reflected * g2 / (4.0 * cos_o * abs_i), 0.0)
    v2, wo_h, wi_h = _refraction_half_vector(eta, cos_o, cos_i, wo_wi)
    refracted = _glass_refraction(eta, alpha2, cos_o, cos_i, v2, wo_h, wi_h)
    valid = _sampled_refraction(wo_h, wi_h)
    pdf += np.where(valid, refracted, 0.0) * g1 * eta * eta
    lit = (cos_i < 0) & (valid | ~np.asarray(sampled, bool))
    f_refract = np.where(lit, refracted * g2 * _refraction_factor(eta, adjoint) / abs_i, 0.0)
    tint = params.transmission_tint.astype(np.float64)
    f = np.stack([f_reflect + f_refract * tint[:, k] for k in range(3)], axis=1)
    if np.any(params.multiscatter > 0):
        # The camera side is wo, or wi on light paths (which sees 1 / eta across the surface).
        mu, camera_eta = (np.abs(cos_i), np.where(cos_i < 0, 1.0 / eta, eta)) if adjoint else (cos_o, eta)
        e, e_avg = ggx_albedo.glass_albedo(np.sqrt(params.alpha.astype(np.float64)), mu, camera_eta)
        for k, scale in enumerate(_multiscatter_scale(params.multiscatter, tint, e, e_avg)):
            f[:, k] *= scale
    return f, pdf


def _smith_g2(alpha2, smith_o, abs_i):
    return 2.0 / (smith_o + _smith(alpha2, abs_i))


def _ggx(alpha2, cos_h2):
    return alpha2 / (np.pi * np.square(1.0 - np.minimum(cos_h2, 1.0) * (1.0 - alpha2)))


def _glass_reflection(eta, alpha2, cos_o, cos_i, wo_wi):
    """F(wo.h) D(h) of the reflection about h ~ wo + wi: |wo + wi|^2 = 2q, wo.h = sqrt(q / 2)."""
    q = np.maximum(1.0 + wo_wi, TINY)
    fresnel, _ = fresnel_dielectric(np.sqrt(0.5 * q), eta)
    return fresnel * _ggx(alpha2, np.square(cos_o + cos_i) / (2.0 * q))


def _refraction_half_vector(eta, cos_o, cos_i, wo_wi):
    """(|v|^2, wo.h, wi.h) of the refraction through h: v = wo + eta wi, h = +-v / |v|
    with n.h > 0, and (wo.h + eta wi.h)^2 = |v|^2."""
    v2 = np.maximum(1.0 + eta * eta + 2.0 * eta * wo_wi, TINY)
    side = np.where(cos_o + eta * cos_i >= 0, 1.0, -1.0) / np.sqrt(v2)
    return v2, side * (1.0 + eta * wo_wi), side * (wo_wi + eta)


def _sampled_refraction(wo_h, wi_h):
    """Sampling reaches only valid refractions (wo and wi on opposite sides of h), as in
    Cycles, whose evaluation takes the others too (a TODO in its bsdf_microfacet.h):
    rough glass is brighter in its light samples (~12% at roughness 0.9), and so it is
    here where a connection stands for a light sample (not `sampled`)."""
    return (wo_h > 0) & (wi_h < 0)


def _glass_refraction(eta, alpha2, cos_o, cos_i, v2, wo_h, wi_h):
    """(1 - F(wo.h)) D(h) |wo.h wi.h| / (n.wo |v|^2) of that refraction."""
    fresnel, _ = fresnel_dielectric(np.clip(np.abs(wo_h), 0.0, 1.0), eta)
    return (1.0 - fresnel) * _ggx(alpha2, np.square(cos_o + eta * cos_i) / v2) * np.abs(wo_h * wi_h) / (cos_o * v2)


def _refraction_factor(eta, adjoint):
    """eta^2 of the refraction's f, times its _refraction_scale."""
    return eta * eta * _refraction_scale(eta, adjoint)


def _multiscatter_scale(multiscatter, tint, e, e_avg):
    """Cycles' Multiscatter GGX energy preservation of the glass lobe (its
    microfacet_ggx_preserve_energy): f times 1 + Fms (1 - E) / E per channel, at the albedo
    E of the single-scattering lobe (ggx_albedo) seen from the camera side, at n.w = mu
    with the relative IOR eta seen from there. White, that is 1 / E; a coloured Fss darkens
    by multi-bounce tinting, Fms = Fss E_avg / (1 - Fss (1 - E_avg)). Cycles' glass closure
    takes Fss = its transmission tint and applies the factor to the whole closure; here
    Fss = transmission_tint (`tint`, float64) and the (untinted) reflection is scaled too
    (for a black tint Cycles takes the reflection's mean Fresnel; here Fss = 0 leaves the
    lobe uncompensated).
    `multiscatter` blends the factor with 1 (a mix of compensated and uncompensated glass
    lobes; 1 where it is 0)."""
    missing = multiscatter * (1.0 - e) / e
    return [1.0 + missing * _multibounce(tint[..., k], e_avg) for k in range(3)]


def _multibounce(fss, e_avg):
    """Cycles' multi-bounce tint Fms = Fss E_avg / (1 - Fss (1 - E_avg)) (_multiscatter_scale, layer)."""
    return fss * e_avg / (1.0 - fss * (1.0 - e_avg))


@dataclass
class GlassView:
    """The rough glass lobe of points first: of a set reduced to per-point constants at
    fixed wo (as View), so that glass_value computes only each pair's own terms (the
    gather's rough glass blocks). float64; (N,) unless said."""
    first: int
    eta: np.ndarray
    alpha2: np.ndarray
    cos_o: np.ndarray               # floored at TINY
    smith_o: np.ndarray
    weight: np.ndarray              # transmission where the lobe applies (n.wo > 0), else 0
    tint: np.ndarray                # (N,3) transmission tint
    adjoint: bool
    bare: bool                      # no point has a diffuse or glossy lobe besides
    # Multiscatter (None without): seen from wo, the factors (N,3); seen from wi
    # (adjoint), the albedo E along ggx_albedo's mu grid for wi on each side (2N, mu
    # grid; rows 2i: n.wi > 0, 2i + 1: n.wi < 0) and multiscatter x Fms per side and
    # channel (2N,3).
    camera_scale: np.ndarray = None
    albedo_curves: np.ndarray = None
    channel_scale: np.ndarray = None


def glass_view(params, n, wo, adjoint, first=0) -> GlassView:
    """GlassView of points with `params` at unit normals n seen from wo, `adjoint` as
    rough_glass's; `first` is where they start in the caller's set."""
    cos = _dot(np.asarray(n, np.float64), np.asarray(wo, np.float64))
    eta = params.ior.astype(np.float64)
    alpha2 = np.square(params.alpha.astype(np.float64))
    cos_o = np.clip(cos, TINY, 1.0)
    weight = np.where(has_rough_glass(params) & (cos > 0), params.transmission, 0.0)
    tint = params.transmission_tint.astype(np.float64)
    bare = not np.any(any_positive(params.diffuse) | has_glossy(params))
    g = GlassView(first, eta, alpha2, cos_o, _smith(alpha2, cos_o), weight, tint, adjoint, bare)
    multiscatter = params.multiscatter.astype(np.float64)
    if not np.any(multiscatter > 0):
        return g
    roughness = np.sqrt(params.alpha.astype(np.float64))
    if not adjoint:
        e, e_avg = ggx_albedo.glass_albedo(roughness, cos_o, eta)
        g.camera_scale = np.stack(_multiscatter_scale(multiscatter, tint, e, e_avg), axis=1)
        return g
    curves, e_avg = ggx_albedo.glass_albedo_curves(np.repeat(roughness, 2), np.stack([eta, 1.0 / eta], axis=1).ravel())
    g.albedo_curves = curves
    g.channel_scale = np.repeat(multiscatter, 2)[:, None] * _multibounce(np.repeat(tint, 2, axis=0), e_avg[:, None])
    return g


def glass_value(g, index, cos_i, wo_wi, sampled=False) -> np.ndarray:
    """transmission x rough_glass()'s f of entries `index` of GlassView g (counted from
    g.first) at pairs given by n.wi and wo.wi, (M,3) float64: each pair only its
    reflection or refraction, only where it is not 0 (a gather block's glass VPLs
    refract towards half of their receivers through half vectors sampling never takes)."""
    f = np.zeros((len(index), 3))
    below = cos_i < 0
    pairs = np.flatnonzero((np.take(g.weight, index) > 0) & (cos_i != 0))
    for side in (False, True):
        at = np.take(pairs, np.flatnonzero(np.take(below, pairs) == side))
        points = np.take(index, at)
        eta, cos_o, c, ww = np.take(g.eta, points), np.take(g.cos_o, points), np.take(cos_i, at), np.take(wo_wi, at)
        if side:
            v2, wo_h, wi_h = _refraction_half_vector(eta, cos_o, c, ww)
            lit = np.flatnonzero(_sampled_refraction(wo_h, wi_h) | ~np.asarray(_take_flag(sampled, at), bool))
            if len(lit) < len(at):
                kept = (np.take(a, lit) for a in (at, points, eta, cos_o, c, ww, v2, wo_h, wi_h))
                at, points, eta, cos_o, c, ww, v2, wo_h, wi_h = kept
        if len(at) == 0:
            continue
        alpha2 = np.take(g.alpha2, points)
        abs_i = np.maximum(np.abs(c), TINY)
        scale = np.take(g.weight, points) * _smith_g2(alpha2, np.take(g.smith_o, points), abs_i) / abs_i
        if side:
            scale *= _glass_refraction(eta, alpha2, cos_o, c, v2, wo_h, wi_h) * _refraction_factor(eta, g.adjoint)
            value = np.take(g.tint, points, axis=0) * scale[:, None]
        else:
            scale *= _glass_reflection(eta, alpha2, cos_o, c, ww) / (4.0 * cos_o)
            value = np.repeat(scale[:, None], 3, axis=1)
        if g.camera_scale is not None:
            value *= np.take(g.camera_scale, points, axis=0)
        elif g.albedo_curves is not None:
            rows = 2 * points + side
            missing = 1.0 / ggx_albedo.curve_lookup(g.albedo_curves, rows, abs_i) - 1.0
            value *= 1.0 + missing[:, None] * np.take(g.channel_scale, rows, axis=0)
        f[at] = value
    return f


def _add_rough_glass(params, rows, cos_o, cos_i, wo_wi, f=None, pdf=None, p_glass=None, adjoint=False, sampled=False):
    """Adds the rough glass lobe of points `rows` to f (weighted by transmission) and to
    pdf (weighted by its pick probability p_glass)."""
    if len(rows) == 0:
        return
    value, density = rough_glass(_GlassParams.take(params, rows), cos_o[rows], cos_i[rows], wo_wi[rows], adjoint,
                                 _take_flag(sampled, rows))
    if f is not None:
        f[rows] += value * params.transmission[rows, None].astype(np.float64)
    if pdf is not None:
        pdf[rows] += p_glass[rows] * density


def _take_flag(flag, rows):
    """Entries `rows` of a per-point flag that may be one bool for all points."""
    return flag if np.ndim(flag) == 0 else np.asarray(flag)[rows]


def _glass_rows(params, cos_o):
    return np.flatnonzero(has_rough_glass(params) & (cos_o > 0))


def evaluate(params, n, wo, wi, adjoint=False, sampled=False, bump=None) -> np.ndarray:
    """f(wo, wi) without the cosine, non-delta lobes only, (N,3) float64; `adjoint` when
    wo points towards the light (a VPL's incoming direction); `sampled` (bool or (N,)) for
    estimators that divide by pdf() and for connections that Cycles makes by BSDF
    sampling: only the refractions sample() produces (rough_glass). `bump`: the points'
    (smooth normals, alpha2) (SurfacePoints.bump) for bump_shadowing from wi (camera
    side), or None."""
    n, wo, wi = _f64(n, wo, wi)
    cos_o, cos_i, wo_wi = _dot(n, wo), _dot(n, wi), _dot(wo, wi)
    lobes, diffuse = bump_factors(bump, n, wi)
    f = _value(view(params, n, wo, layered=not adjoint), cos_i, wo_wi,
               diffuse_scale=_diffuse_scale(params, cos_i, adjoint, diffuse))
    _add_rough_glass(params, _glass_rows(params, cos_o), cos_o, cos_i, wo_wi, f=f, adjoint=adjoint, sampled=sampled)
    return _scale(f, lobes) if lobes is not None else f


def _diffuse_scale(params, cos_i, adjoint, bump_diffuse=None):
    """_value's diffuse_scale: the layer seen from wi on light paths, times bump_shadowing's
    diffuse factor where given; None where neither applies."""
    scale = layer(params, np.maximum(cos_i, 0.0)) if adjoint and has_layer(params).any() else None
    if bump_diffuse is None:
        return scale
    return bump_diffuse if scale is None else scale * bump_diffuse


def evaluate_points(params, v, index, cos_i, wo_wi, adjoint=False, sampled=False, glass=None,
                    shadowing=None) -> np.ndarray:
    """evaluate() at pairs whose points are entries `index` of params and of their View v
    (computed once per point, seen from the points' wo, `layered` unless `adjoint`), given
    the pairs' n.wi and wo.wi: a View per pair costs more than the rest of the evaluation
    (the gather's rough glass blocks); `glass`, the GlassView of the entries from
    glass.first on (or None: no rough glass among them); `sampled` as evaluate's, per pair
    if an array; `shadowing`, bump_shadowing's (lobes, diffuse) factors per pair, or None."""
    lobes, diffuse = (None, None) if shadowing is None else shadowing
    all_glass = glass is not None and len(index) > 0 and index.min() >= glass.first
    if all_glass and glass.bare:
        f = glass_value(glass, index - glass.first, cos_i, wo_wi, sampled)
        return f if lobes is None else _scale(f, lobes)
    glossy = np.take(v.glossy, index)
    taken = v.take(index) if glossy.any() else View(np.take(v.diffuse, index, axis=1), *[None] * 5, glossy)
    cos_i = np.asarray(cos_i, np.float64)
    scale = layer(params, np.maximum(cos_i, 0.0), index) if adjoint else None
    if diffuse is not None:
        scale = diffuse if scale is None else scale * diffuse
    f = _value(taken, cos_i, np.asarray(wo_wi, np.float64), diffuse_scale=scale)
    if all_glass:
        f += glass_value(glass, index - glass.first, cos_i, wo_wi, sampled)
    elif glass is not None and len(index) > 0 and index.max() >= glass.first:
        at = np.flatnonzero(index >= glass.first)
        f[at] += glass_value(glass, np.take(index, at) - glass.first, cos_i[at], np.take(wo_wi, at),
                             _take_flag(sampled, at))
    return f if lobes is None else _scale(f, lobes)


def evaluate_with_pdf(params, n, wo, wi, bump=None):
    """(evaluate(), pdf()) of the same directions, sharing their common terms; `bump` as
    evaluate's (the pdf is sampling's, without it)."""
    n, wo, wi = _f64(n, wo, wi)
    v = view(params, n, wo)
    cos_o, cos_i, wo_wi = _dot(n, wo), _dot(n, wi), _dot(wo, wi)
    q, denom2 = _half_vector_of(v, cos_i, wo_wi)
    lobes = _lobes(params, n, wo)
    pdf = _density(v, lobes, cos_i, wo_wi, denom2)
    shadowed, diffuse = bump_factors(bump, n, wi)
    f = _value(v, cos_i, wo_wi, (q, denom2), diffuse_scale=diffuse)
    _add_rough_glass(params, np.flatnonzero(lobes.rough_glass), cos_o, cos_i, wo_wi, f, pdf, lobes.p_glass)
    return (f if shadowed is None else _scale(f, shadowed)), pdf


def pdf(params, n, wo, wi) -> np.ndarray:
    """Solid-angle density with which sample() produces wi through its non-delta lobes
    (integrates to 1 minus the probability of picking a delta lobe)."""
    n, wo, wi = _f64(n, wo, wi)
    v = view(params, n, wo)
    cos_o, cos_i, wo_wi = _dot(n, wo), _dot(n, wi), _dot(wo, wi)
    _, denom2 = _half_vector_of(v, cos_i, wo_wi)
    lobes = _lobes(params, n, wo)
    density = _density(v, lobes, cos_i, wo_wi, denom2)
    _add_rough_glass(params, np.flatnonzero(lobes.rough_glass), cos_o, cos_i, wo_wi, pdf=density, p_glass=lobes.p_glass)
    return density


def _sample_vndf(wo_local, alpha, u1, u2):
    """GGX visible normals (Heitz 2018, 'Sampling the GGX Distribution of Visible Normals')."""
    vh = _normalize(np.stack([alpha * wo_local[:, 0], alpha * wo_local[:, 1], wo_local[:, 2]], axis=1))
    lensq = vh[:, 0] ** 2 + vh[:, 1] ** 2
    inv_len = 1.0 / np.sqrt(np.where(lensq > 0, lensq, 1.0))
    tilted = lensq > 0
    t1 = np.stack([np.where(tilted, -vh[:, 1] * inv_len, 1.0), np.where(tilted, vh[:, 0] * inv_len, 0.0),
                   np.zeros_like(lensq)], axis=1)
    t2 = np.cross(vh, t1)
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    p1 = r * np.cos(phi)
    p2 = r * np.sin(phi)
    s = 0.5 * (1.0 + vh[:, 2])
    p2 = (1.0 - s) * np.sqrt(np.maximum(0.0, 1.0 - p1 * p1)) + s * p2
    nh = _scale(t1, p1) + _scale(t2, p2) + _scale(vh, np.sqrt(np.maximum(0.0, 1.0 - p1 * p1 - p2 * p2)))
    return _normalize(np.stack([alpha * nh[:, 0], alpha * nh[:, 1], np.maximum(nh[:, 2], 0.0)], axis=1))


def _reflect(wo, h):
    return _scale(h, 2.0 * _dot(wo, h)) - wo


def _refract(wo, n, eta, cos_t):
    """wo refracted through the plane of normal n (n.wo > 0), cos_t from fresnel_dielectric."""
    cos_o = _dot(n, wo)
    return _scale(wo, -1.0 / eta) + _scale(n, cos_o / eta - cos_t)


def sample(params, n, wo, u, adjoint=False, light_sample=None, bump=None):
    """Sample wi ~ the BSDF: lobe chosen by albedo estimate (u[:,0]), direction from
    u[:,1:3] (rough glass: reflection or refraction by where u[:,0] falls in its share).
    Returns (wi (N,3), weight = f|cos|/pdf (N,3), pdf (N,), delta (N,) bool); `adjoint`
    on light paths (wo towards the light).
    Non-delta samples use the mixture pdf of all non-delta lobes (= pdf()); delta
    samples return weight = lobe weight / pick probability and pdf = that probability.
    A point with no lobe at all gets weight 0 and pdf 0.
    `light_sample` (N,) bool: points whose estimate is of the value a light sample
    evaluates (a light path's first vertex, which Cycles lights by next-event estimation):
    there rough glass also refracts through the half vectors sampling never refracts
    through (rough_glass), which a cosine lobe on the far side reaches: each such point
    takes it or the BSDF's sampling with probability 1/2 (u[:,0]), weighted by the
    mixture pdf (the one returned). `bump` as evaluate's: on the weights of non-delta
    samples (Cycles' delta closures have no bump shadowing)."""
    n, wo, u = _f64(n, wo, u)
    lobes = _lobes(params, n, wo, adjoint)
    mixed = lobes.rough_glass & (np.zeros(len(n), bool) if light_sample is None else np.asarray(light_sample, bool))
    far_side = mixed & (u[:, 0] >= 0.5)
    if mixed.any():
        u = u.copy()
        u[:, 0] = np.where(mixed, np.modf(2.0 * u[:, 0])[0], u[:, 0])
    c1 = lobes.p_diffuse
    c2 = c1 + lobes.p_glossy
    c3 = c2 + lobes.p_glass
    c4 = c3 + lobes.p_reflect
    # Scaled by the probability sum (1, or 0 without lobes) so rounding never picks nothing.
    pick = u[:, 0] * (c4 + lobes.p_refract)
    use_diffuse = pick < c1
    use_glossy = (pick >= c1) & (pick < c2)
    use_glass = (pick >= c2) & (pick < c3)
    use_reflect = (pick >= c3) & (pick < c4)
    use_refract = (pick >= c4) & (lobes.p_refract > 0)

    # Directions of the lobes some point picked (each candidate costs a full pass).
    wi = sampling.to_world(sampling.cosine_hemisphere(u[:, 1], u[:, 2]), n)
    if use_glossy.any() or use_glass.any():
        alpha = np.maximum(params.alpha.astype(np.float64), ALPHA_DELTA)
        h = sampling.to_world(_sample_vndf(sampling.to_local(wo, n), alpha, u[:, 1], u[:, 2]), n)
        wi = _where_rows(use_glossy, _reflect(wo, h), wi)
        if use_glass.any():
            eta = params.ior.astype(np.float64)
            fresnel, cos_t = fresnel_dielectric(np.clip(_dot(wo, h), 0.0, 1.0), eta)
            # Where u[:,0] falls within the glass share: reflect with probability F(wo.h).
            share = (pick - c2) / np.where(use_glass, lobes.p_glass, 1.0)
            refracted = _where_rows(share >= fresnel, _refract(wo, h, eta, cos_t), _reflect(wo, h))
            wi = _where_rows(use_glass, refracted, wi)
    if use_reflect.any():
        wi = _where_rows(use_reflect, _reflect(wo, n), wi)
    if use_refract.any():
        wi = _where_rows(use_refract, _refract(wo, n, params.ior.astype(np.float64), lobes.cos_t), wi)
    if far_side.any():
        wi = _where_rows(far_side, sampling.to_world(sampling.cosine_hemisphere(u[:, 1], u[:, 2]), -n), wi)
        use_diffuse, use_glossy, use_glass = use_diffuse | far_side, use_glossy & ~far_side, use_glass & ~far_side
        use_reflect, use_refract = use_reflect & ~far_side, use_refract & ~far_side
    wi = _normalize(wi)
    delta = use_reflect | use_refract
    v = view(params, n, wo, layered=not adjoint)
    cos_o, cos_i, wo_wi = _dot(n, wo), _dot(n, wi), _dot(wo, wi)
    q, denom2 = _half_vector_of(v, cos_i, wo_wi)
    smooth_pdf = _density(v, lobes, cos_i, wo_wi, denom2)
    shadowed, diffuse = bump_factors(bump, n, wi)
    f = _value(v, cos_i, wo_wi, (q, denom2), diffuse_scale=_diffuse_scale(params, cos_i, adjoint, diffuse))
    _add_rough_glass(params, np.flatnonzero(lobes.rough_glass), cos_o, cos_i, wo_wi, f, smooth_pdf, lobes.p_glass, adjoint,
                     sampled=~mixed)
    if shadowed is not None:
        f = _scale(f, shadowed)
    smooth_pdf = np.where(mixed, 0.5 * (smooth_pdf + np.maximum(-cos_i, 0.0) / np.pi), smooth_pdf)
    chosen = use_diffuse | use_glossy | use_glass | delta
    smooth = chosen & ~delta & (smooth_pdf > 0)
    p_delta = np.where(use_reflect, lobes.p_reflect, lobes.p_refract) * np.where(mixed, 0.5, 1.0)
    # weight = f |cos| / pdf for smooth samples, lobe weight / pick probability for delta ones.
    ratio = np.where(smooth, np.abs(cos_i) / np.where(smooth, smooth_pdf, 1.0),
                     np.where(chosen & delta, 1.0 / np.where(p_delta > 0, p_delta, 1.0), 0.0))
    weight = _scale(_where_rows(smooth, f, _where_rows(use_reflect, lobes.reflect, lobes.refract)), ratio)
    pdf_out = np.where(delta, p_delta, np.where(chosen, smooth_pdf, 0.0))
    return wi, weight, pdf_out, delta


# Cycles' denoising features count a microfacet lobe as diffuse-like above this GGX alpha
# (film/denoising_passes.h: alpha_x * alpha_y > 0.075^2).
FEATURE_ALPHA = 0.075


def feature_albedos(params, n, wo):
    """Cycles' split of the albedo at wo for its denoising features: (diffuse-like (N,3):
    the Lambert lobe and the GGX and rough glass lobes rougher than FEATURE_ALPHA;
    specular-like (N,3): the other lobes, the delta ones included). Each lobe's albedo is
    the estimate sample() picks lobes by (the GGX lobe's Fresnel at wo, where Cycles reads
    a table of the rough lobe's directional albedo); and the delta lobes' part (N,3) of
    the specular-like albedo, the one camera paths can follow."""
    lobes = _lobes(params, *_f64(n, wo))
    glossy = _scale(lobes.spec_albedo, lobes.glossy)
    fresnel = lobes.fresnel
    glass_weight = np.where(has_rough_glass(params), params.transmission, 0.0)
    rough_glass = glass_weight[:, None] * (fresnel[:, None] + (1.0 - fresnel)[:, None] * params.transmission_tint)
    rough = (params.alpha > FEATURE_ALPHA)[:, None]
    microfacet = glossy + rough_glass
    delta = lobes.reflect + lobes.refract
    return lobes.diffuse + np.where(rough, microfacet, 0.0), delta + np.where(rough, 0.0, microfacet), delta


def sample_delta(params, n, wo, u):
    """Sample only the delta lobes (mirror reflection or smooth refraction, chosen by
    their weights with u (N,)). Returns (wi, weight (N,3), valid (N,) bool): the
    camera follows these while the non-delta part is shaded at the same point."""
    n, wo = _f64(n, wo)
    lobes = _lobes(params, n, wo)
    w_reflect = _mean(lobes.reflect)
    w_refract = _mean(lobes.refract)
    total = w_reflect + w_refract
    valid = total > 0
    p_reflect = w_reflect / np.where(valid, total, 1.0)
    use_reflect = np.asarray(u) < p_reflect
    wi = _where_rows(use_reflect, _reflect(wo, n), _refract(wo, n, params.ior.astype(np.float64), lobes.cos_t))
    p = np.where(use_reflect, p_reflect, 1.0 - p_reflect)
    weight = _scale(_where_rows(use_reflect, lobes.reflect, lobes.refract), np.where(valid, 1.0 / np.where(p > 0, p, 1.0), 0.0))
    return _normalize(wi), weight, valid
