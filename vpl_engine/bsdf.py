"""Vectorised materials: Lambert + GGX microfacet + smooth dielectric, summed as given.

The model (per shading point; all functions take N points at once):

    f = diffuse / pi                                        Lambert
      + spec_tint * F_schlick(spec_f0, wo.h) * D G2 / (4 |n.wo| |n.wi|)   GGX reflection
      + transmission * (F_dielectric reflect | (1 - F) refract)           smooth glass

- The lobes are summed without further weighting: the exporter already weights
  `diffuse`, `spec_tint` and `transmission` (Principled / Diffuse / Glossy / Mix / Add),
  so keeping the energy <= 1 is its job. The glass lobe holds its own Fresnel
  reflection (a pure glass has spec_tint = 0) and is untinted (no colour field for it).
- D is isotropic GGX with alpha = roughness^2, G2 the height-correlated Smith term,
  F Schlick's approximation with F0 = spec_f0 (metals: base colour).
- Delta lobes: the GGX lobe becomes a perfect mirror (weight spec_tint * F_schlick(n.wo))
  when alpha < ALPHA_DELTA, and the glass lobe is always smooth (rough glass is rendered
  as smooth glass). Delta lobes are excluded from evaluate() and pdf(); sample() can
  return them (delta flag), sample_delta() returns only them.
- The glass refraction has no 1/eta^2 radiance scaling: the BSDF stays reciprocal so
  camera and light paths use the same code; the factors cancel for closed objects.
- `ior` is the relative index of refraction seen from the wo side: surface.interaction()
  inverts it on back faces (a ray leaving the glass).

Convention (project-wide): f is returned WITHOUT the cosine; wo and wi point away from
the surface; n is the unit shading normal on the wo side.
"""
from dataclasses import dataclass, fields
import numpy as np

from . import sampling

# GGX alpha below which the glossy lobe is treated as a perfect mirror (roughness ~0.03).
ALPHA_DELTA = 1e-3


@dataclass
class BSDFParams:
    """BSDF parameters per shading point, N entries, float32."""
    diffuse: np.ndarray        # (N,3) Lambert albedo
    spec_tint: np.ndarray      # (N,3) colour multiplying the GGX lobe
    spec_f0: np.ndarray        # (N,3) Schlick F0 of the GGX lobe
    alpha: np.ndarray          # (N,) GGX alpha = roughness^2
    transmission: np.ndarray   # (N,) weight of the smooth dielectric lobe
    ior: np.ndarray            # (N,) relative index of refraction seen from wo's side

    def take(self, index) -> "BSDFParams":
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
    length = np.sqrt(_dot(v, v))
    return v / np.maximum(length, 1e-300)[:, None]


def _sample_texture(texture, uv):
    """Bilinear, wrapped lookup: uv (N,2) with v = 0 at the image bottom -> (N,C) float64."""
    px = texture.pixels
    h, w = px.shape[:2]
    x = uv[:, 0] * w - 0.5
    y = (1.0 - uv[:, 1]) * h - 0.5
    x0 = np.floor(x)
    y0 = np.floor(y)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    x0 = x0.astype(np.int64) % w
    y0 = y0.astype(np.int64) % h
    x1 = (x0 + 1) % w
    y1 = (y0 + 1) % h
    top = px[y0, x0] * (1 - fx) + px[y0, x1] * fx
    bottom = px[y1, x0] * (1 - fx) + px[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def _texture_values(materials, texture_index, uv, rgb):
    """Texture values for each point (rows where the material has no texture are NaN)."""
    out = np.full((len(uv), 3 if rgb else 1), np.nan)
    for t in np.unique(texture_index[texture_index >= 0]):
        rows = texture_index == t
        value = _sample_texture(materials.textures[t], uv[rows])
        if rgb:
            out[rows] = value[:, :3] if value.shape[1] >= 3 else value[:, :1]
        else:
            out[rows] = value[:, :1]
    return out


def params_at(materials, material_ids, uv) -> BSDFParams:
    """BSDF parameters of the given materials at texture coordinates uv.

    Untextured materials use their precomputed arrays. Textures (channel 0 for the
    scalar ones) replace, as Principled does: roughness, metallic m, and base colour c,
    with diffuse = c * diffuse_scale * (1 - m) and spec_f0 = lerp(dielectric_f0, c, m)
    whenever a base or metallic texture is present (so diffuse_scale excludes the
    metallic factor; without a base texture c is recovered from the untextured diffuse
    and spec_f0). Texture lookups are bilinear and wrapped, v = 0 at the image bottom.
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
        roughness[rows] = np.clip(_texture_values(m, rough_tex, uv, False)[rows, 0], 0, 1)
    recolour = (base_tex >= 0) | (metal_tex >= 0)
    if np.any(recolour):
        scale = m.diffuse_scale[ids].astype(np.float64)
        metallic = m.metallic[ids].astype(np.float64)
        if np.any(metal_tex >= 0):
            rows = metal_tex >= 0
            metallic[rows] = np.clip(_texture_values(m, metal_tex, uv, False)[rows, 0], 0, 1)
        # Base colour: the texture, else recovered from the untextured diffuse (or, for
        # a mostly metallic material, from its f0).
        material_metallic = m.metallic[ids].astype(np.float64)[:, None]
        diffuse_weight = scale[:, None] * (1 - material_metallic)
        from_diffuse = m.diffuse[ids] / np.maximum(diffuse_weight, 1e-12)
        from_f0 = (m.specular_f0[ids] - m.dielectric_f0[ids] * (1 - material_metallic)) / np.maximum(material_metallic, 1e-12)
        untextured_base = np.where(diffuse_weight >= material_metallic, from_diffuse, from_f0)
        base = np.where(base_tex[:, None] >= 0, _texture_values(m, base_tex, uv, True), untextured_base)
        base = np.clip(base, 0, None)
        new_diffuse = base * (scale * (1 - metallic))[:, None]
        new_f0 = m.dielectric_f0[ids] * (1 - metallic)[:, None] + base * metallic[:, None]
        diffuse[recolour] = new_diffuse[recolour]
        spec_f0[recolour] = np.clip(new_f0[recolour], 0, 1)
    return BSDFParams(diffuse=diffuse, spec_tint=m.specular_tint[ids].astype(np.float32), spec_f0=spec_f0,
                      alpha=(roughness * roughness).astype(np.float32),
                      transmission=m.transmission[ids].astype(np.float32), ior=m.ior[ids].astype(np.float32))


def _has_glossy(params):
    return (params.alpha >= ALPHA_DELTA) & (np.max(params.spec_tint, axis=1) > 0)


def is_delta(params) -> np.ndarray:
    """True where the surface has no non-delta lobe (mirror, smooth glass, or black):
    camera paths continue through it, it holds no VPLs and VPLs do not light it."""
    return ~((np.max(params.diffuse, axis=1) > 0) | _has_glossy(params))


def schlick(f0, cos):
    c = np.clip(1.0 - cos, 0.0, 1.0)
    c5 = (c * c) * (c * c) * c
    return f0 + (1.0 - f0) * c5[:, None]


def fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance for relative IOR eta = n_t / n_i -> (F, cos_t);
    F = 1 and cos_t = 0 under total internal reflection."""
    sin2_t = (1.0 - cos_i * cos_i) / (eta * eta)
    tir = sin2_t >= 1.0
    cos_t = np.sqrt(np.maximum(0.0, 1.0 - sin2_t))
    rs = (cos_i - eta * cos_t) / np.maximum(cos_i + eta * cos_t, 1e-300)
    rp = (eta * cos_i - cos_t) / np.maximum(eta * cos_i + cos_t, 1e-300)
    return np.where(tir, 1.0, 0.5 * (rs * rs + rp * rp)), cos_t


def _smith_lambda(cos, alpha2):
    c2 = np.maximum(cos * cos, 1e-300)
    return 0.5 * (np.sqrt(1.0 + alpha2 * np.maximum(0.0, 1.0 - c2) / c2) - 1.0)


def _ggx_d(cos_h, alpha2):
    c2 = cos_h * cos_h
    denom = c2 * (alpha2 - 1.0) + 1.0
    return np.where(cos_h > 0, alpha2 / (np.pi * denom * denom), 0.0)


@dataclass
class _Lobes:
    """Lobe weights at wo and the probabilities with which sample() picks them."""
    glossy: np.ndarray            # (N,) bool: the GGX lobe is rough (not a mirror)
    reflect: np.ndarray           # (N,3) delta reflection weight (mirror + glass reflection)
    refract: np.ndarray           # (N,3) delta refraction weight
    cos_t: np.ndarray             # cosine of the refracted direction
    p_diffuse: np.ndarray
    p_glossy: np.ndarray
    p_reflect: np.ndarray
    p_refract: np.ndarray


def _lobes(params, n, wo) -> _Lobes:
    cos_o = np.clip(_dot(n, wo), 0.0, 1.0)
    diffuse = params.diffuse.astype(np.float64)
    tint = params.spec_tint.astype(np.float64)
    spec_albedo = tint * schlick(params.spec_f0.astype(np.float64), cos_o)
    glossy = _has_glossy(params)
    mirror = np.where(params.alpha[:, None] < ALPHA_DELTA, spec_albedo, 0.0)
    eta = params.ior.astype(np.float64)
    fresnel, cos_t = fresnel_dielectric(cos_o, eta)
    glass = np.repeat(params.transmission.astype(np.float64)[:, None], 3, axis=1)
    reflect = mirror + glass * fresnel[:, None]
    refract = glass * (1.0 - fresnel)[:, None]
    w = np.stack([_mean(diffuse), np.where(glossy, _mean(spec_albedo), 0.0), _mean(reflect), _mean(refract)])
    total = w.sum(axis=0)
    p = w / np.where(total > 0, total, 1.0)
    return _Lobes(glossy, reflect, refract, cos_t, *p)


def _glossy_terms(params, n, wo, wi):
    """GGX pieces for directions wi (reflection about the half vector)."""
    n, wo, wi = _f64(n, wo, wi)
    alpha2 = np.maximum(params.alpha.astype(np.float64), ALPHA_DELTA) ** 2
    cos_o = np.clip(_dot(n, wo), 1e-12, 1.0)
    cos_i = _dot(n, wi)
    h = _normalize(wo + wi)
    cos_h = _dot(n, h)
    wo_h = _dot(wo, h)
    d = np.where(wo_h > 0, _ggx_d(cos_h, alpha2), 0.0)
    lambda_o = _smith_lambda(cos_o, alpha2)
    lambda_i = _smith_lambda(cos_i, alpha2)
    return cos_o, cos_i, wo_h, d, lambda_o, lambda_i


def evaluate(params, n, wo, wi) -> np.ndarray:
    """f(wo, wi) without the cosine, non-delta lobes only, (N,3) float64."""
    n, wo, wi = _f64(n, wo, wi)
    cos_o, cos_i, wo_h, d, lambda_o, lambda_i = _glossy_terms(params, n, wo, wi)
    upper = (cos_i > 0) & (_dot(n, wo) > 0)
    f = params.diffuse.astype(np.float64) * (1.0 / np.pi)
    g2 = 1.0 / (1.0 + lambda_o + lambda_i)
    fresnel = schlick(params.spec_f0.astype(np.float64), np.clip(wo_h, 0.0, 1.0))
    spec = params.spec_tint.astype(np.float64) * fresnel * (d * g2 / (4.0 * cos_o * np.maximum(cos_i, 1e-12)))[:, None]
    f = f + np.where(_has_glossy(params)[:, None], spec, 0.0)
    return np.where(upper[:, None], f, 0.0)


def _pdf(params, lobes, n, wo, wi):
    cos_o, cos_i, wo_h, d, lambda_o, _ = _glossy_terms(params, n, wo, wi)
    # Visible-normal sampling: pdf(wi) = G1(wo) D(h) / (4 n.wo), also below the horizon
    # (sample() produces those directions too, with zero weight).
    glossy_pdf = d / (1.0 + lambda_o) / (4.0 * cos_o)
    diffuse_pdf = np.maximum(cos_i, 0.0) * (1.0 / np.pi)
    pdf = lobes.p_diffuse * diffuse_pdf + np.where(lobes.glossy, lobes.p_glossy * glossy_pdf, 0.0)
    return np.where(_dot(n, wo) > 0, pdf, 0.0)


def pdf(params, n, wo, wi) -> np.ndarray:
    """Solid-angle density with which sample() produces wi through its non-delta lobes
    (integrates to 1 minus the probability of picking a delta lobe)."""
    n, wo, wi = _f64(n, wo, wi)
    return _pdf(params, _lobes(params, n, wo), n, wo, wi)


def _sample_vndf(wo_local, alpha, u1, u2):
    """GGX visible normals (Heitz 2018, 'Sampling the GGX Distribution of Visible Normals')."""
    vh = _normalize(np.stack([alpha * wo_local[:, 0], alpha * wo_local[:, 1], wo_local[:, 2]], axis=1))
    lensq = vh[:, 0] ** 2 + vh[:, 1] ** 2
    inv_len = 1.0 / np.sqrt(np.where(lensq > 0, lensq, 1.0))
    t1 = np.where((lensq > 0)[:, None], np.stack([-vh[:, 1] * inv_len, vh[:, 0] * inv_len, np.zeros_like(lensq)], 1),
                  np.array([1.0, 0.0, 0.0]))
    t2 = np.cross(vh, t1)
    r = np.sqrt(u1)
    phi = 2.0 * np.pi * u2
    p1 = r * np.cos(phi)
    p2 = r * np.sin(phi)
    s = 0.5 * (1.0 + vh[:, 2])
    p2 = (1.0 - s) * np.sqrt(np.maximum(0.0, 1.0 - p1 * p1)) + s * p2
    nh = p1[:, None] * t1 + p2[:, None] * t2 + np.sqrt(np.maximum(0.0, 1.0 - p1 * p1 - p2 * p2))[:, None] * vh
    return _normalize(np.stack([alpha * nh[:, 0], alpha * nh[:, 1], np.maximum(nh[:, 2], 0.0)], axis=1))


def _reflect(wo, h):
    return 2.0 * _dot(wo, h)[:, None] * h - wo


def _refract(wo, n, eta, cos_t):
    cos_o = _dot(n, wo)
    return -wo / eta[:, None] + (cos_o / eta - cos_t)[:, None] * n


def sample(params, n, wo, u):
    """Sample wi ~ the BSDF: lobe chosen by albedo estimate (u[:,0]), direction from
    u[:,1:3]. Returns (wi (N,3), weight = f|cos|/pdf (N,3), pdf (N,), delta (N,) bool).
    Non-delta samples use the mixture pdf of all non-delta lobes (= pdf()); delta
    samples return weight = lobe weight / pick probability and pdf = that probability.
    A point with no lobe at all gets weight 0 and pdf 0."""
    n, wo, u = _f64(n, wo, u)
    lobes = _lobes(params, n, wo)
    c1 = lobes.p_diffuse
    c2 = c1 + lobes.p_glossy
    c3 = c2 + lobes.p_reflect
    # Scaled by the probability sum (1, or 0 without lobes) so rounding never picks nothing.
    pick = u[:, 0] * (c3 + lobes.p_refract)
    use_diffuse = pick < c1
    use_glossy = (pick >= c1) & (pick < c2)
    use_reflect = (pick >= c2) & (pick < c3)
    use_refract = (pick >= c3) & (lobes.p_refract > 0)

    wi_diffuse = sampling.to_world(sampling.cosine_hemisphere(u[:, 1], u[:, 2]), n)
    alpha = np.maximum(params.alpha.astype(np.float64), ALPHA_DELTA)
    h = sampling.to_world(_sample_vndf(sampling.to_local(wo, n), alpha, u[:, 1], u[:, 2]), n)
    wi_glossy = _reflect(wo, h)
    wi_mirror = _reflect(wo, n)
    wi_refract = _refract(wo, n, params.ior.astype(np.float64), lobes.cos_t)

    wi = np.where(use_diffuse[:, None], wi_diffuse,
                  np.where(use_glossy[:, None], wi_glossy, np.where(use_reflect[:, None], wi_mirror, wi_refract)))
    wi = _normalize(wi)
    delta = use_reflect | use_refract
    smooth_pdf = _pdf(params, lobes, n, wo, wi)
    f = evaluate(params, n, wo, wi)
    cos_i = np.maximum(_dot(n, wi), 0.0)
    smooth_weight = f * (cos_i / np.where(smooth_pdf > 0, smooth_pdf, 1.0))[:, None]
    smooth_weight = np.where((smooth_pdf > 0)[:, None], smooth_weight, 0.0)
    p_delta = np.where(use_reflect, lobes.p_reflect, lobes.p_refract)
    delta_weight = np.where(use_reflect[:, None], lobes.reflect, lobes.refract) / \
        np.where(p_delta > 0, p_delta, 1.0)[:, None]
    chosen = use_diffuse | use_glossy | delta
    weight = np.where(delta[:, None], delta_weight, smooth_weight)
    weight = np.where(chosen[:, None], weight, 0.0)
    pdf_out = np.where(delta, p_delta, np.where(chosen, smooth_pdf, 0.0))
    return wi, weight, pdf_out, delta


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
    wi = np.where(use_reflect[:, None], _reflect(wo, n),
                  _refract(wo, n, params.ior.astype(np.float64), lobes.cos_t))
    p = np.where(use_reflect, p_reflect, 1.0 - p_reflect)
    weight = np.where(use_reflect[:, None], lobes.reflect, lobes.refract) / np.where(p > 0, p, 1.0)[:, None]
    return _normalize(wi), np.where(valid[:, None], weight, 0.0), valid
