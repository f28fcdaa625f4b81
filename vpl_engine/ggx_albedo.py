"""Directional albedos of single-scattering GGX lobes: the tables behind Cycles'
"Multiscatter GGX" energy preservation of rough glass (bsdf.rough_glass) and of the GGX
lobe (bsdf.multiscatter_factor: E_r, E_r_avg), and behind the layering of a Principled
diffuse under its specular layer (bsdf.layer).

E(roughness, mu, eta) is the mean sample weight of bsdf.sample() for the glass lobe alone
(transmission 1, white tint, camera mode, no compensation) seen at n.wo = mu with the
relative IOR eta on wo's side: the albedo of what sampling produces (it leaves out the
refractions through half vectors that evaluation adds, bsdf.rough_glass), as Cycles'
tables, which it precomputes by sampling. E_avg(roughness, eta) = 2 int_0^1 E mu dmu.

Two tables, as Cycles': eta >= 1 (wo outside the glass) and eta < 1 (inside), both
indexed by z = sqrt((ior - 1) / (ior + 1)) of ior = max(eta, 1 / eta). The grid is
uniform in roughness from just above the delta threshold (bsdf.ALPHA_DELTA) to 1, in
sqrt(mu) from MU_MIN (E bends most at grazing angles) and in z from just above
bsdf.ETA_DELTA to IOR_MAX; lookups interpolate linearly and clamp at the edges. The tables
(ggx_albedo.npz, float32) are made by quasi-random sampling:
`python -m vpl_engine.ggx_albedo` rewrites them in a few minutes (`--edges`: only the
edge tables below, in seconds).

The reflection tables, on the same roughness and sqrt(mu) grid: the albedo E_r(roughness,
mu) of the white GGX reflection lobe (weight G2 / G1 of visible-normal sampling, 0 below
the horizon), E_r_avg(roughness) = 2 int_0^1 E_r mu dmu, and Cycles' generalised Schlick
factor s(roughness, mu, z): the mean over the lobe, relative to E_r, of the dielectric
Fresnel of IOR ior_of_z(z) remapped to 0 at normal incidence and 1 at grazing,
(F(wo.h) - F0) / (1 - F0), so that the lobe with that Fresnel remapped to [f0, 1]
reflects E_r mix(f0, 1, s) (Cycles' ggx_gen_schlick_ior_s). SAMPLES_E visible normals
per (roughness, mu), shared by every z.

The edge tables, from the same samples: the means over the lobe, relative to E_r, of
Schlick's edge (1 - wo.h)^5 (schlick5: Cycles' ggx_gen_schlick_s at exponent 5) and of
F82-tint's wo.h (1 - wo.h)^6 (f82). bsdf.view folds the dielectric and F82 terms of the
GGX lobe's Fresnel into Schlick's edge with them (bsdf.py's module doc).
"""
from functools import lru_cache
from pathlib import Path

import numpy as np

TABLE_PATH = Path(__file__).with_name("ggx_albedo.npz")
GRID_SIZE = 16             # points per axis (roughness, sqrt(mu), z)
MU_MIN = 1e-3              # grazing limit of the mu axis
IOR_MAX = 3.0              # the z axis ends here (denser media use its values)
SAMPLES_E = 1 << 14        # per E entry
SAMPLES_E_AVG = 1 << 16    # per E_avg entry (mu drawn cosine-weighted)


def z_of_ior(ior):
    return np.sqrt(np.abs((ior - 1.0) / (ior + 1.0)))


def ior_of_z(z):
    return (1.0 + z * z) / (1.0 - z * z)


@lru_cache(maxsize=1)
def _tables():
    with np.load(TABLE_PATH) as data:
        return {k: data[k] for k in data.files}


def _cell(values, axis):
    """Lower grid index and interpolation weight of `values` on a uniform grid `axis`, clamped."""
    f = np.clip((values - axis[0]) * ((len(axis) - 1) / (axis[-1] - axis[0])), 0.0, len(axis) - 1)
    i = np.minimum(f.astype(np.int64), len(axis) - 2)
    return i, f - i


def _lerp(table, base, stride, w):
    """Linear interpolation between flat entries base and base + stride."""
    low = np.take(table, base)
    return low + w * (np.take(table, base + stride) - low)


def glass_albedo(roughness, mu, eta):
    """(E, E_avg) of the rough glass lobe (module doc) at (M,) roughness, mu = cos of the
    camera-side direction and relative IOR eta seen from it; (M,) float64 each."""
    t = _tables()
    eta = np.asarray(eta, np.float64)
    inside = eta < 1.0
    r, wr = _cell(np.asarray(roughness, np.float64), t["roughness"])
    m, wm = _cell(np.sqrt(np.clip(mu, 0.0, 1.0)), t["sqrt_mu"])
    z, wz = _cell(z_of_ior(np.where(inside, 1.0 / eta, eta)), t["z"])
    _, n_r, n_mu, n_z = t["E"].shape
    # Flat indices into E (side, roughness, mu, z) and E_avg (side, roughness, z).
    rows = inside * n_r + r
    e_base = (rows * n_mu + m) * n_z + z
    avg_base = rows * n_z + z
    e_flat, avg_flat = t["E"].ravel(), t["E_avg"].ravel()
    along_z = [_lerp(e_flat, e_base + offset, 1, wz) for offset in (0, n_z, n_mu * n_z, (n_mu + 1) * n_z)]
    e = (along_z[0] + wm * (along_z[1] - along_z[0])) * (1 - wr) + (along_z[2] + wm * (along_z[3] - along_z[2])) * wr
    e_avg = _lerp(avg_flat, avg_base, 1, wz) * (1 - wr) + _lerp(avg_flat, avg_base + n_z, 1, wz) * wr
    return e, e_avg


def glass_albedo_curves(roughness, eta):
    """glass_albedo of (N,) points of fixed roughness and eta at each mu of the grid:
    (E (N, mu grid) float64, E_avg (N,)), which curve_lookup interpolates as glass_albedo
    does (both are linear in sqrt(mu) between grid points)."""
    mu = np.square(_tables()["sqrt_mu"].astype(np.float64))
    n = len(roughness)
    e, e_avg = glass_albedo(np.repeat(roughness, len(mu)), np.tile(mu, n), np.repeat(eta, len(mu)))
    return e.reshape(n, len(mu)), e_avg[::len(mu)]


def curve_lookup(curves, rows, mu):
    """(M,) float64 values at mu of rows `rows` of glass_albedo_curves' E."""
    m, wm = _cell(np.sqrt(np.clip(mu, 0.0, 1.0)), _tables()["sqrt_mu"])
    return _lerp(curves.ravel(), rows * curves.shape[1] + m, 1, wm)


def reflection_albedo(roughness, mu, ior):
    """(E_r, E_r_avg, s) of the reflection tables (module doc) at (M,) roughness, mu and
    dielectric IOR >= 1; (M,) float64 each."""
    t = _tables()
    r, wr = _cell(np.asarray(roughness, np.float64), t["roughness"])
    m, wm = _cell(np.sqrt(np.clip(mu, 0.0, 1.0)), t["sqrt_mu"])
    z, wz = _cell(z_of_ior(np.maximum(np.asarray(ior, np.float64), 1.0)), t["z"])
    n_mu, n_z = t["schlick_s"].shape[1:]
    e_flat, s_flat = t["E_r"].ravel(), t["schlick_s"].ravel()
    e_base = r * n_mu + m
    e = _lerp(e_flat, e_base, 1, wm) * (1 - wr) + _lerp(e_flat, e_base + n_mu, 1, wm) * wr
    e_avg = _lerp(t["E_r_avg"], r, 1, wr)
    s_base = e_base * n_z + z
    along_z = [_lerp(s_flat, s_base + offset, 1, wz) for offset in (0, n_z, n_mu * n_z, (n_mu + 1) * n_z)]
    s = (along_z[0] + wm * (along_z[1] - along_z[0])) * (1 - wr) + (along_z[2] + wm * (along_z[3] - along_z[2])) * wr
    return e, e_avg, s


def edge_albedo(roughness, mu):
    """(schlick5, f82) of the edge tables (module doc) at (M,) roughness and mu; (M,) float64 each."""
    t = _tables()
    r, wr = _cell(np.asarray(roughness, np.float64), t["roughness"])
    m, wm = _cell(np.sqrt(np.clip(mu, 0.0, 1.0)), t["sqrt_mu"])
    n_mu = t["schlick5"].shape[1]
    base = r * n_mu + m
    out = []
    for name in ("schlick5", "f82"):
        flat = t[name].ravel()
        out.append(_lerp(flat, base, 1, wm) * (1 - wr) + _lerp(flat, base + n_mu, 1, wm) * wr)
    return tuple(out)


def _reflection_samples(roughness, mu, samples, seed):
    """Visible-normal samples of the GGX reflection lobe at one (roughness, mu): (weight
    G2 / G1 (0 below the horizon), wo.h), (samples,) each."""
    from . import bsdf
    u = _quasi_random(samples, 2, seed)
    alpha = np.full(samples, roughness * roughness)
    wo = np.broadcast_to([np.sqrt(max(1.0 - mu * mu, 0.0)), 0.0, mu], (samples, 3))
    h = bsdf._sample_vndf(wo, alpha, u[:, 0], u[:, 1])
    wo_h = np.clip(h @ wo[0], 0.0, 1.0)
    cos_i = 2.0 * wo_h * h[:, 2] - mu
    alpha2 = alpha * alpha
    smith_o = bsdf._smith(alpha2, max(mu, bsdf.TINY))
    smith_i = bsdf._smith(alpha2, np.maximum(cos_i, bsdf.TINY))
    return np.where(cos_i > 0, (1.0 + smith_o) / (smith_o + smith_i), 0.0), wo_h


def reflection_tables(samples=SAMPLES_E, seed=0):
    """(E_r (R, MU), E_r_avg (R,), schlick_s (R, MU, Z)) on grid() by quasi-random sampling."""
    from . import bsdf
    roughness, sqrt_mu, z = grid()
    ior = ior_of_z(z)
    f0 = np.square((ior - 1) / (ior + 1))
    e = np.empty((GRID_SIZE, GRID_SIZE))
    e_avg = np.empty(GRID_SIZE)
    s = np.empty((GRID_SIZE, GRID_SIZE, GRID_SIZE))
    for i, r in enumerate(roughness):
        for j, mu in enumerate(np.square(sqrt_mu)):
            weight, wo_h = _reflection_samples(r, mu, samples, seed=(i, j))
            e[i, j] = weight.mean()
            fresnel = np.stack([bsdf.fresnel_dielectric(wo_h, eta)[0] for eta in ior])
            remapped = np.clip((fresnel - f0[:, None]) / (1 - f0[:, None]), 0.0, 1.0)
            s[i, j] = (remapped @ weight) / max(weight.sum(), 1e-300)
        # E_avg: the cosine-weighted mean of E over mu (midpoint rule on a fine mu grid).
        mu_fine = (np.arange(64) + 0.5) / 64
        e_avg[i] = 2 * np.mean([_reflection_samples(r, mu, samples // 4, seed=(i, 99, k))[0].mean() * mu
                                for k, mu in enumerate(mu_fine)])
    return e, e_avg, s


def edge_tables(samples=SAMPLES_E, seed=0):
    """(schlick5 (R, MU), f82 (R, MU)) on grid(), from reflection_tables' samples."""
    roughness, sqrt_mu, _ = grid()
    schlick5 = np.empty((GRID_SIZE, GRID_SIZE))
    f82 = np.empty((GRID_SIZE, GRID_SIZE))
    for i, r in enumerate(roughness):
        for j, mu in enumerate(np.square(sqrt_mu)):
            weight, wo_h = _reflection_samples(r, mu, samples, seed=(i, j))
            total = max(weight.sum(), 1e-300)
            edge = np.power(1.0 - wo_h, 5)
            schlick5[i, j] = (edge @ weight) / total
            f82[i, j] = ((wo_h * edge * (1.0 - wo_h)) @ weight) / total
    return schlick5, f82


def add_edge_tables(path=TABLE_PATH):
    """Adds (rewrites) the edge tables of an existing table file, keeping the others as they are."""
    with np.load(path) as data:
        tables = {k: data[k] for k in data.files}
    schlick5, f82 = edge_tables()
    tables.update(schlick5=schlick5.astype(np.float32), f82=f82.astype(np.float32))
    np.savez_compressed(path, **tables)
    _tables.cache_clear()


def _quasi_random(count, dims, seed):
    """`count` points of Roberts' R_d sequence in [0,1)^dims, randomly shifted per `seed`."""
    phi = 2.0
    for _ in range(64):
        phi = (1.0 + phi) ** (1.0 / (dims + 1))   # the root of x^(d+1) = x + 1
    step = phi ** -np.arange(1, dims + 1)
    shift = np.random.default_rng(seed).random(dims)
    return np.mod(shift + np.arange(1, count + 1)[:, None] * step, 1.0)


def _mean_weight(roughness, eta, mu, samples, seed):
    """Mean sample weight of the glass lobe for each (roughness, eta, mu) (K,) with
    `samples` directions each; mu None draws it cosine-weighted (E_avg)."""
    from . import bsdf
    k = len(roughness)
    u = _quasi_random(samples, 3 if mu is not None else 4, seed)
    u = np.tile(u, (k, 1))
    mu = np.repeat(mu, samples) if mu is not None else np.sqrt(u[:, 3])
    rows = lambda v: np.repeat(np.asarray(v, np.float32), samples)
    n = k * samples
    zero3 = np.zeros((n, 3), np.float32)
    params = bsdf.BSDFParams(diffuse=zero3, spec_tint=zero3, spec_f0=zero3, alpha=rows(np.square(roughness)),
                             transmission=np.ones(n, np.float32), ior=rows(eta),
                             transmission_tint=np.ones((n, 3), np.float32))
    wo = np.stack([np.sqrt(np.maximum(1.0 - mu * mu, 0.0)), np.zeros(n), mu], axis=1)
    _, weight, _, _ = bsdf.sample(params, np.broadcast_to([0.0, 0.0, 1.0], (n, 3)), wo, u[:, :3])
    return weight[:, 0].reshape(k, samples).mean(axis=1)


def directional_albedo(roughness, mu, eta, samples=SAMPLES_E, seed=0):
    """E at (K,) (roughness, mu, eta) by quasi-random sampling."""
    roughness, mu, eta = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, np.float64)) for a in (roughness, mu, eta)))
    return _mean_weight(roughness, eta, mu, samples, seed)


def average_albedo(roughness, eta, samples=SAMPLES_E_AVG, seed=0):
    """E_avg at (K,) (roughness, eta) by quasi-random sampling."""
    roughness, eta = np.broadcast_arrays(*(np.atleast_1d(np.asarray(a, np.float64)) for a in (roughness, eta)))
    return _mean_weight(roughness, eta, None, samples, seed)


def grid():
    """The table axes: roughness, sqrt(mu) and z, GRID_SIZE points each (starting just
    above the delta thresholds, so that float32 rounding keeps the lobe rough)."""
    from . import bsdf
    return (np.linspace(np.sqrt(2 * bsdf.ALPHA_DELTA), 1.0, GRID_SIZE), np.linspace(np.sqrt(MU_MIN), 1.0, GRID_SIZE),
            np.linspace(z_of_ior(1.0 + 2 * bsdf.ETA_DELTA), z_of_ior(IOR_MAX), GRID_SIZE))


def generate(path=TABLE_PATH):
    roughness, sqrt_mu, z = grid()
    e_r, e_r_avg, schlick_s = reflection_tables()
    e = np.empty((2, GRID_SIZE, GRID_SIZE, GRID_SIZE))
    e_avg = np.empty((2, GRID_SIZE, GRID_SIZE))
    mu = np.square(sqrt_mu)
    for side, eta_of_z in enumerate((ior_of_z(z), 1.0 / ior_of_z(z))):
        for i, r in enumerate(roughness):
            for j, eta in enumerate(eta_of_z):
                e[side, i, :, j] = directional_albedo(r, mu, eta, seed=(side, i, j))
                e_avg[side, i, j] = average_albedo(r, eta, seed=(side, i, j))[0]
        print(f"{('outside', 'inside')[side]} done")
    np.savez_compressed(path, roughness=roughness.astype(np.float32), sqrt_mu=sqrt_mu.astype(np.float32),
                        z=z.astype(np.float32), E=e.astype(np.float32), E_avg=e_avg.astype(np.float32),
                        E_r=e_r.astype(np.float32), E_r_avg=e_r_avg.astype(np.float32),
                        schlick_s=schlick_s.astype(np.float32))
    add_edge_tables(path)


if __name__ == "__main__":
    import sys
    add_edge_tables() if sys.argv[1:] == ["--edges"] else generate()
