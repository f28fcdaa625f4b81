"""Hit records (the G-buffer): positions, normals, BSDF parameters of ray hits."""
from dataclasses import dataclass, fields
import numpy as np

from . import bsdf
from .accel import Hits


@dataclass
class SurfacePoints:
    """N surface points. Normals are flipped to the side wo is on; `normal` is the
    interpolated shading normal (replaced by the geometric one where it faces away
    from wo), `geo_normal` the face normal."""
    position: np.ndarray     # (N,3)
    normal: np.ndarray       # (N,3)
    geo_normal: np.ndarray   # (N,3)
    wo: np.ndarray           # (N,3) unit, towards where the ray came from
    params: bsdf.BSDFParams
    material: np.ndarray     # (N,) int32
    pixel: np.ndarray        # (N,) int64 index into the camera window (row-major, top-down), -1 if none
    throughput: np.ndarray   # (N,3) camera-path weight up to here (delta bounces), excluding 1/aa_samples

    def take(self, index) -> "SurfacePoints":
        return SurfacePoints(*(getattr(self, f.name).take(index) if f.name == "params" else getattr(self, f.name)[index]
                               for f in fields(self)))

    def __len__(self):
        return len(self.position)

    @classmethod
    def concatenate(cls, parts) -> "SurfacePoints":
        return cls(*(bsdf.BSDFParams.concatenate([p.params for p in parts]) if f.name == "params"
                     else np.concatenate([getattr(p, f.name) for p in parts]) for f in fields(cls)))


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


def interaction(scene, hits, origins, directions, pixel=None, throughput=None) -> SurfacePoints:
    """Surface points at `hits` (all entries must be hits) of rays origins + t directions.
    Positions come from the barycentrics (more precise than origins + t directions)."""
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
    geo = scene.face_normals[prim].astype(np.float64)
    d = np.asarray(directions, np.float64)
    wo = -d / np.linalg.norm(d, axis=1, keepdims=True)
    front = np.sum(geo * wo, axis=1) >= 0
    flip = np.where(front, 1.0, -1.0)[:, None]
    geo = geo * flip
    normal = normal * flip
    normal = np.where((np.sum(normal * wo, axis=1) > 0)[:, None], normal, geo)
    cuv = scene.corner_uvs[prim].astype(np.float64)
    uv = b0 * cuv[:, 0] + b1 * cuv[:, 1] + b2 * cuv[:, 2]
    material = scene.triangle_material[prim]
    params = bsdf.params_at(scene.materials, material, uv)
    # Relative IOR seen from wo: leaving a closed object through its back face inverts it.
    params.ior = np.where(front, params.ior, 1.0 / params.ior).astype(np.float32)
    return SurfacePoints(
        position=position, normal=normal, geo_normal=geo, wo=wo, params=params, material=material,
        pixel=np.full(n, -1, np.int64) if pixel is None else np.asarray(pixel, np.int64),
        throughput=np.ones((n, 3)) if throughput is None else np.asarray(throughput, np.float64))
