"""Hit records (the G-buffer): positions, normals, BSDF parameters of ray hits."""
from dataclasses import dataclass, fields
import numpy as np

from . import bsdf
from .accel import Hits
from .scene import NORMAL_SPACES, normal_transform

# Materials.normal_space values whose texels are stored with y and z negated, and whose
# texels are object-space normals.
_BLENDER_SPACES = [NORMAL_SPACES.index(name) for name in ("BLENDER_WORLD", "BLENDER_OBJECT")]
_OBJECT_SPACES = [NORMAL_SPACES.index(name) for name in ("OBJECT", "BLENDER_OBJECT")]


@dataclass
class SurfacePoints:
    """N surface points. Normals are flipped to the side wo is on; `normal` is the
    interpolated shading normal (replaced by the geometric one where it faces away
    from wo, except at light-path hits), `geo_normal` the face normal."""
    position: np.ndarray     # (N,3)
    normal: np.ndarray       # (N,3)
    geo_normal: np.ndarray   # (N,3)
    wo: np.ndarray           # (N,3) unit, towards where the ray came from
    params: bsdf.BSDFParams
    material: np.ndarray     # (N,) int32
    pixel: np.ndarray        # (N,) int64 index into the camera window (row-major, top-down), -1 if none
    throughput: np.ndarray   # (N,3) camera-path weight up to here (delta bounces), excluding 1/aa_samples
    # Cycles' bump shadowing of mapped normals (bsdf.bump_shadowing); None where no point
    # has a mapped normal: the smooth (interpolated) normal, flipped as `normal` (equal to
    # it where nothing is mapped), and the correction's GGX alpha^2 (bump_alpha2; 0 where
    # it is off or nothing is mapped).
    smooth_normal: np.ndarray = None   # (N,3)
    bump_alpha2: np.ndarray = None     # (N,)
    # (N,) int8 light_passes category of the camera path's first bounce where that was a
    # delta one (light_passes.NO_DELTA at primary hits); None unless the light passes want it.
    delta_lobe: np.ndarray = None

    def take(self, index) -> "SurfacePoints":
        def pick(name):
            value = getattr(self, name)
            return value.take(index) if name == "params" else None if value is None else value[index]
        return SurfacePoints(*(pick(f.name) for f in fields(self)))

    def __len__(self):
        return len(self.position)

    def bump(self, index=slice(None)):
        """bsdf.evaluate's `bump` of points `index`: (smooth normals, alpha2), or None."""
        return None if self.smooth_normal is None else (self.smooth_normal[index], self.bump_alpha2[index])

    @classmethod
    def concatenate(cls, parts) -> "SurfacePoints":
        bumped = any(p.smooth_normal is not None for p in parts)

        def joined(name):
            if name == "params":
                return bsdf.BSDFParams.concatenate([p.params for p in parts])
            if name in ("smooth_normal", "bump_alpha2") and not bumped:
                return None
            if name == "delta_lobe" and any(p.delta_lobe is None for p in parts):
                return None
            defaults = {"smooth_normal": lambda p: p.normal, "bump_alpha2": lambda p: np.zeros(len(p))}
            return np.concatenate([defaults[name](p) if getattr(p, name) is None else getattr(p, name)
                                   for p in parts])
        return cls(*(joined(f.name) for f in fields(cls)))


def take_hits(hits, index) -> Hits:
    return Hits(hits.t[index], hits.prim[index], hits.u[index], hits.v[index])


def ray_offset(scene_radius) -> float:
    """Scene-scale epsilon for shadow and continuation rays (scene_radius = Scene.radius):
    ~170 float32 ulps of the largest coordinate, small enough not to shift contact
    shadows or nearby lights."""
    return 1e-5 * scene_radius


def scatters(points, w, index=slice(None)):
    """Where the BSDFs of points[index] (SurfacePoints) scatter towards unit directions w:
    above both normals, or below both for rough glass (through the surface)."""
    cos = np.sum(points.normal[index] * w, axis=1)
    geo_cos = np.sum(points.geo_normal[index] * w, axis=1)
    glass = bsdf.has_rough_glass(points.params)[index]
    return ((cos > 0) & (geo_cos > 0)) | (glass & (cos < 0) & (geo_cos < 0))


def uv_derivatives(corners, corner_uvs):
    """dP/du and dP/dv (N,3) of triangles (corners (N,3,3), UVs (N,3,2)), 0 where the UVs
    are degenerate, and the UV determinant (N,) whose sign is the layout's orientation."""
    e1, e2 = corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]
    du1, dv1 = corner_uvs[:, 1, 0] - corner_uvs[:, 0, 0], corner_uvs[:, 1, 1] - corner_uvs[:, 0, 1]
    du2, dv2 = corner_uvs[:, 2, 0] - corner_uvs[:, 0, 0], corner_uvs[:, 2, 1] - corner_uvs[:, 0, 1]
    det = du1 * dv2 - du2 * dv1
    inv = np.where(det != 0, 1.0 / np.where(det != 0, det, 1.0), 0.0)[:, None]
    return (e1 * dv2[:, None] - e2 * dv1[:, None]) * inv, (e2 * du1[:, None] - e1 * du2[:, None]) * inv, det


def normal_mapped(materials, material, uv, normal, corners, corner_uvs, instance, instance_transform,
                  attributes=None):
    """Shading normals (N,3) of normal maps, as Cycles' Normal Map node; `normal` is the
    interpolated one, before facing the ray; `instance` (N,) the points' rows of
    `instance_transform` (Scene's; -1: none); `attributes` those a map that is a node
    program reads (bsdf._texture_values). Tangent space: the texel c in [0, 1]^3 is
    2c - 1 in the frame (tangent, sign * normal x tangent, normal), x and y scaled by the
    strength s and z mixed from 1 by it. The tangent is the triangle's (the direction of
    increasing u) made orthogonal to the normal: MikkTSpace's per-vertex tangents, which
    Cycles interpolates, agree on flat and gently curved meshes (docs/ALGORITHMS.md 14).
    World space: 2c - 1 itself (Blender World: y and z negated), s interpolating
    linearly from the normal. Object space (and Blender Object) likewise, 2c - 1 first
    taken to world space by the instance's normal transform (scene.normal_transform)."""
    strength = materials.normal_strength[material].astype(np.float64)
    c = 2.0 * bsdf._texture_values(materials, materials.normal_texture[material], uv, True, attributes) - 1.0
    tangent, _, det = uv_derivatives(corners, corner_uvs)
    tangent = tangent - normal * np.sum(tangent * normal, axis=1, keepdims=True)
    length = np.linalg.norm(tangent, axis=1, keepdims=True)
    usable = length[:, 0] > 1e-20
    tangent = tangent / np.maximum(length, 1e-300)
    bitangent = np.where(det < 0, -1.0, 1.0)[:, None] * np.cross(normal, tangent)
    x, y = c[:, 0:1] * strength[:, None], c[:, 1:2] * strength[:, None]
    z = 1.0 + (c[:, 2:3] - 1.0) * np.clip(strength, 0.0, 1.0)[:, None]
    mapped = x * tangent + y * bitangent + z * normal
    space = materials.normal_space[material]
    world = np.flatnonzero(space > 0)   # every space but the tangent space: the texel is the normal
    if len(world):
        raw = c[world] * np.where(np.isin(space[world], _BLENDER_SPACES)[:, None], [1.0, -1.0, -1.0], 1.0)
        in_object = np.flatnonzero(np.isin(space[world], _OBJECT_SPACES) & (instance[world] >= 0))
        if len(in_object):
            matrix = normal_transform(instance_transform[instance[world[in_object]]].astype(np.float64))
            raw[in_object] = np.einsum("nij,nj->ni", matrix, raw[in_object])
        raw /= np.maximum(np.linalg.norm(raw, axis=1, keepdims=True), 1e-300)
        mapped[world] = normal[world] + (raw - normal[world]) * np.maximum(strength[world], 0.0)[:, None]
        usable[world] = True
    length = np.linalg.norm(mapped, axis=1, keepdims=True)
    ok = usable & (length[:, 0] > 1e-20) & np.all(np.isfinite(mapped), axis=1)
    return np.where(ok[:, None], mapped / np.maximum(length, 1e-300), normal)


def bump_mapped(materials, material, uv, normal, corners, corner_uvs, instance, instance_transform,
                attributes=None, corner_attributes=None):
    """Shading normals (N,3) of Bump nodes on a height texture, as Cycles' svm_node_set_bump
    in the limit of its small filter width: N' = normalize(N - distance grad h) with grad h
    the height's surface gradient (its UV derivatives, by differences of a tenth of a
    texel, through the triangle's UV parametrisation), then mixed with N by the strength.
    A distance in object space (bump_object_space: a Displacement node's, which moves the
    surface by L normalize(L^T N) h, L the instance's linear part, `instance` and
    `instance_transform` as in normal_mapped) is |L^T N| times longer along the normal.
    A height that is a node program (export/nodes.py) is differenced along the surface
    itself: `attributes` ({name: (N,3)}) at the points and `corner_attributes` ({name:
    (N,3,3)}) at their triangles' corners, which it reads besides the UVs."""
    dp_du, dp_dv, _ = uv_derivatives(corners, corner_uvs)
    # Gradients of u and v along the surface: the dual basis of (dP/du, dP/dv) in the plane.
    cross_vn, cross_nu = np.cross(dp_dv, normal), np.cross(normal, dp_du)
    frame = np.sum(dp_du * cross_vn, axis=1, keepdims=True)
    frame = np.where(np.abs(frame) > 1e-30, frame, np.inf)
    grad_u, grad_v = cross_vn / frame, cross_nu / frame
    texture = materials.bump_texture[material]
    dh_du, dh_dv = np.zeros(len(material)), np.zeros(len(material))
    gradient = np.zeros((len(material), 3))
    for index in np.unique(texture):
        rows = np.flatnonzero(texture == index)
        tex = materials.textures[index]
        if bsdf.is_program(tex):
            gradient[rows] = _program_gradient(tex, rows, uv, normal, corners, corner_uvs, attributes,
                                               corner_attributes)
            continue
        h, w = tex.pixels.shape[:2]
        du, dv = 0.1 / w, 0.1 / h
        at = uv[rows]
        height = lambda a, b: bsdf._sample_texture(tex, at + np.array([a, b]))[:, 0]   # noqa: E731
        dh_du[rows] = (height(du, 0.0) - height(-du, 0.0)) / (2 * du)
        dh_dv[rows] = (height(0.0, dv) - height(0.0, -dv)) / (2 * dv)
    gradient += dh_du[:, None] * grad_u + dh_dv[:, None] * grad_v
    distance = materials.bump_distance[material].astype(np.float64)
    in_object = np.flatnonzero((materials.bump_object_space[material] != 0) & (instance >= 0))
    if len(in_object):
        linear = instance_transform[instance[in_object]].astype(np.float64)
        distance[in_object] *= np.linalg.norm(np.einsum("nji,nj->ni", linear, normal[in_object]), axis=1)
    distance = distance[:, None]
    strength = np.maximum(materials.bump_strength[material].astype(np.float64), 0.0)[:, None]
    bumped = normal - distance * gradient
    length = np.linalg.norm(bumped, axis=1, keepdims=True)
    ok = (length[:, 0] > 1e-20) & np.all(np.isfinite(bumped), axis=1)
    bumped = np.where(ok[:, None], bumped / np.maximum(length, 1e-300), normal)
    mixed = strength * bumped + (1 - strength) * normal
    return mixed / np.maximum(np.linalg.norm(mixed, axis=1, keepdims=True), 1e-300)


def _program_gradient(program, rows, uv, normal, corners, corner_uvs, attributes, corner_attributes):
    """Surface gradient (len(rows),3) of a height program at points `rows`: central
    differences along two tangent directions t, a thousandth of the triangle's size
    apart; every attribute moves with t as it does across the triangle (linearly)."""
    c = corners[rows]
    e1, e2 = c[:, 1] - c[:, 0], c[:, 2] - c[:, 0]
    n = normal[rows]
    t1 = e1 - n * np.sum(e1 * n, axis=1, keepdims=True)
    t1 /= np.maximum(np.linalg.norm(t1, axis=1, keepdims=True), 1e-300)
    t2 = np.cross(n, t1)
    step = 1e-3 * np.sqrt(0.5 * np.linalg.norm(np.cross(e1, e2), axis=1))[:, None]
    g11, g12, g22 = np.sum(e1 * e1, axis=1), np.sum(e1 * e2, axis=1), np.sum(e2 * e2, axis=1)
    det = g11 * g22 - g12 * g12
    det = np.where(np.abs(det) > 1e-300, det, np.inf)
    gradient = np.zeros((len(rows), 3))
    for t in (t1, t2):
        # t * step = a e1 + b e2 in the triangle's plane: the barycentric steps (a, b).
        r1, r2 = np.sum(e1 * t, axis=1) * step[:, 0], np.sum(e2 * t, axis=1) * step[:, 0]
        a, b = (g22 * r1 - g12 * r2) / det, (g11 * r2 - g12 * r1) / det
        cuv = corner_uvs[rows]
        duv = a[:, None] * (cuv[:, 1] - cuv[:, 0]) + b[:, None] * (cuv[:, 2] - cuv[:, 0])
        heights = []
        for sign in (1.0, -1.0):
            moved = {name: attributes[name][rows] + sign * (a[:, None] * (corner[rows, 1] - corner[rows, 0])
                                                             + b[:, None] * (corner[rows, 2] - corner[rows, 0]))
                     for name, corner in corner_attributes.items()}
            heights.append(program(uv[rows] + sign * duv, moved)[:, 0])
        gradient += ((heights[0] - heights[1]) / (2 * step[:, 0]))[:, None] * t
    return gradient


def _rows(attributes, rows):
    return None if attributes is None else {name: value[rows] for name, value in attributes.items()}


def interaction(scene, hits, origins, directions, pixel=None, throughput=None, from_light=False) -> SurfacePoints:
    """Surface points at `hits` (all entries must be hits) of rays origins + t directions.
    Positions come from the barycentrics (more precise than origins + t directions).
    `from_light`: the rays carry light (light paths), and a shading normal facing away
    from wo is kept, as Cycles' BSDFs take no light from below it, and a Mix factor that
    reads the view is taken per lobe (bsdf.params_at). Where a normal is mapped the points
    keep the smooth one and bump_alpha2 (bsdf.bump_shadowing); with Bump Map Correction,
    camera points without a diffuse lobe take valid_specular_normal."""
    prim = hits.prim.astype(np.int64)
    n = len(prim)
    b1 = hits.u.astype(np.float64)[:, None]
    b2 = hits.v.astype(np.float64)[:, None]
    b0 = 1.0 - b1 - b2
    corners = scene.vertices[scene.triangles[prim]].astype(np.float64)
    position = b0 * corners[:, 0] + b1 * corners[:, 1] + b2 * corners[:, 2]
    cn = scene.corner_normals[prim].astype(np.float64)
    normal = b0 * cn[:, 0] + b1 * cn[:, 1] + b2 * cn[:, 2]
    normal /= np.maximum(np.linalg.norm(normal, axis=1, keepdims=True), 1e-300)
    cuv = scene.corner_uvs[prim].astype(np.float64)
    uv = b0 * cuv[:, 0] + b1 * cuv[:, 1] + b2 * cuv[:, 2]
    material = scene.triangle_material[prim]
    # Corner attributes the node programs of materials read (export/nodes.py Program),
    # gathered only in scenes that have programs: every hit of every ray comes here.
    corner_attributes = attributes = None
    if bsdf.has_programs(scene.materials):
        corner_attributes = {"generated": scene.corner_generated[prim].astype(np.float64),
                             "object": scene.corner_object[prim].astype(np.float64),
                             "color": scene.corner_colors[prim].astype(np.float64)}
        attributes = {name: b0 * corner[:, 0] + b1 * corner[:, 1] + b2 * corner[:, 2]
                      for name, corner in corner_attributes.items()}
    mapped = np.flatnonzero(scene.materials.normal_texture[material] >= 0)
    bumped = np.flatnonzero(scene.materials.bump_texture[material] >= 0)
    has_map = None
    if len(mapped) or len(bumped):
        has_map = np.zeros(n, bool)
        has_map[mapped] = has_map[bumped] = True
    # The interpolated normal before maps (Cycles' sd->N): what Fresnel and Layer Weight
    # read and what bump shadowing compares the mapped one with.
    smooth = normal.copy() if attributes is not None or has_map is not None else None
    if len(mapped):
        normal[mapped] = normal_mapped(scene.materials, material[mapped], uv[mapped], normal[mapped],
                                       corners[mapped], cuv[mapped], scene.triangle_instance[prim[mapped]],
                                       scene.instance_transform, _rows(attributes, mapped))
    if len(bumped):
        normal[bumped] = bump_mapped(scene.materials, material[bumped], uv[bumped], normal[bumped],
                                     corners[bumped], cuv[bumped], scene.triangle_instance[prim[bumped]],
                                     scene.instance_transform, _rows(attributes, bumped),
                                     _rows(corner_attributes, bumped))
    geo = scene.face_normals[prim].astype(np.float64)
    d = np.asarray(directions, np.float64)
    wo = -d / np.linalg.norm(d, axis=1, keepdims=True)
    front = np.sum(geo * wo, axis=1) >= 0
    flip = np.where(front, 1.0, -1.0)[:, None]
    geo = geo * flip
    normal = normal * flip
    if smooth is not None:
        smooth = smooth * flip
    if attributes is not None:   # the view, as bsdf.PROGRAM_ATTRIBUTES says
        attributes.update(incoming=wo, shading_normal=smooth, backfacing=~front)
    params = bsdf.params_at(scene.materials, material, uv, attributes, from_light)
    alpha2 = None
    if has_map is not None:
        correction = has_map & (scene.materials.bump_correction[material] != 0)
        if not from_light:
            # Cycles' maybe_ensure_valid_specular_reflection on the normal of the specular
            # closures; the diffuse keeps the mapped one, so only points without a diffuse
            # lobe take it (docs/ALGORITHMS.md 14).
            lifted = np.flatnonzero(correction & ~bsdf.any_positive(params.diffuse))
            normal[lifted] = valid_specular_normal(geo[lifted], wo[lifted], normal[lifted])
    if not from_light:
        keep = np.sum(normal * wo, axis=1) > 0
        if has_map is not None:
            # A pure diffuse reads its normal only against the light: Cycles keeps a mapped
            # one that faces away from the viewer (bsdf.view lights it from that side too).
            keep |= has_map & bsdf.is_pure_diffuse(params)
        normal = np.where(keep[:, None], normal, geo)
    if has_map is not None:
        # Where nothing is mapped the smooth normal is the normal, whatever replaced it.
        smooth = np.where(has_map[:, None], smooth, normal)
        alpha2 = bump_alpha2(smooth, normal, correction)
    else:
        smooth = None   # SurfacePoints carry it only where a normal is mapped
    # Relative IOR seen from wo: leaving a closed object through its back face inverts it.
    params.ior = np.where(front, params.ior, 1.0 / params.ior).astype(np.float32)
    return SurfacePoints(
        position=position, normal=normal, geo_normal=geo, wo=wo, params=params, material=material,
        pixel=np.full(n, -1, np.int64) if pixel is None else np.asarray(pixel, np.int64),
        throughput=np.ones((n, 3)) if throughput is None else np.asarray(throughput, np.float64),
        smooth_normal=smooth, bump_alpha2=alpha2)


def valid_specular_normal(geo, wo, normal):
    """Cycles' ensure_valid_specular_reflection (closure/bsdf_util.h): shading normals (N,3)
    whose mirror reflection of wo falls below the geometric surface (geo on wo's side),
    below min(0.9 geo.wo, 0.01), are turned towards geo just enough that it lies there."""
    cos_o = np.sum(normal * wo, axis=1, keepdims=True)
    reflected = 2 * cos_o * normal - wo
    iz = np.sum(wo * geo, axis=1)
    threshold = np.minimum(0.9 * iz, 0.01)
    low = np.flatnonzero(np.sum(geo * reflected, axis=1) < threshold)
    if len(low) == 0:
        return normal
    n, g, w, t, iz = normal[low], geo[low], wo[low], threshold[low], iz[low]
    # In the frame (X, Ng) of the plane of Ng and N, the normal N' = (Nx, Nz) solves
    # 4 a Nz^4 - 2 b Nz^2 + c = 0 (one root is valid: Cycles' derivation).
    x = n - np.sum(n * g, axis=1, keepdims=True) * g
    length = np.linalg.norm(x, axis=1, keepdims=True)
    x = np.where(length > 1e-20, x / np.maximum(length, 1e-300), n)
    ix = np.sum(w * x, axis=1)
    a = ix * ix + iz * iz
    b = 2 * (a + iz * t)
    c = np.square(t + iz)
    root = np.sqrt(np.maximum(b * b - 4 * a * c, 0.0))
    nz2 = 0.25 * np.where(ix < 0, b + root, b - root) / np.maximum(a, 1e-300)
    out = normal.copy()
    out[low] = np.sqrt(np.maximum(1 - nz2, 0.0))[:, None] * x + np.sqrt(np.maximum(nz2, 0.0))[:, None] * g
    return out


def bump_alpha2(smooth, normal, correction):
    """(N,) the GGX alpha^2 of Cycles' Bump Map Correction (bump_shadowing_term) at shading
    normals `normal` that deviate from the smooth ones by d: min(tan^2 d / 8, 1), 0 where
    `correction` (N,) is off or they agree."""
    cos2 = np.square(np.sum(smooth * normal, axis=1))
    tan2 = 1 / np.maximum(cos2, 1e-300) - 1
    return np.where(correction & (cos2 < 1), np.clip(0.125 * tan2, 0.0, 1.0), 0.0)
