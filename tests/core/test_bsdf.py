"""BSDF sampling vs its pdf and evaluation: normalisation, consistency, chi-square, energy."""
import numpy as np
import pytest

from vpl_engine import bsdf, ggx_albedo, sampling
from vpl_engine.bsdf import BSDFParams


def params(n, diffuse=0.0, tint=0.0, f0=0.04, alpha=0.25, transmission=0.0, ior=1.5, glass_tint=1.0, multiscatter=0.0,
           layer=0.0, layer_f0=0.08, layer_ior=1.79, layer_multiscatter=1.0, dielectric=0.0, spec_ior=1.5, f82=0.0,
           spec_multiscatter=0.0):
    full = lambda v, k=3: np.broadcast_to(np.asarray(v, np.float32), (n, k) if k else (n,)).copy()
    return BSDFParams(diffuse=full(diffuse), spec_tint=full(tint), spec_f0=full(f0), alpha=full(alpha, 0),
                      transmission=full(transmission, 0), ior=full(ior, 0), transmission_tint=full(glass_tint),
                      multiscatter=full(multiscatter, 0), layer_weight=full(layer, 0), layer_f0=full(layer_f0),
                      layer_ior=full(layer_ior, 0), layer_multiscatter=full(layer_multiscatter, 0),
                      spec_dielectric=full(dielectric), spec_ior=full(spec_ior, 0), spec_f82=full(f82),
                      spec_multiscatter=full(spec_multiscatter))


MATERIALS = {
    "diffuse": dict(diffuse=0.8),
    "glossy a=0.02": dict(tint=1.0, f0=0.9, alpha=0.02),
    "glossy a=0.2": dict(tint=1.0, f0=0.9, alpha=0.2),
    "glossy a=0.8": dict(tint=1.0, f0=0.9, alpha=0.8),
    "plastic": dict(diffuse=(0.6, 0.3, 0.1), tint=1.0, f0=0.04, alpha=0.1),
    "metal-on-diffuse": dict(diffuse=0.3, tint=(0.9, 0.6, 0.3), f0=(0.95, 0.64, 0.54), alpha=0.3),
    "layered plastic": dict(diffuse=0.7, tint=1.0, f0=0.08, alpha=0.3, layer=1.0),
    # Principled's dielectric specular (the exact Fresnel of IOR 1.5 over a diffuse) and a
    # tinted F82 metal, both with Multiscatter GGX.
    "exact dielectric": dict(diffuse=0.2, tint=1.0, f0=0.04, dielectric=0.96, alpha=0.5, layer=1.0, layer_f0=0.04,
                             layer_ior=1.5, spec_multiscatter=0.05),
    "F82 metal": dict(tint=1.0, f0=(0.9, 0.6, 0.3), f82=(0.3, 0.6, 0.9), alpha=0.4,
                      spec_multiscatter=(0.85, 0.6, 0.35)),
}
# Rough glass, seen from outside (ior 1.5) and from inside (1/1.5: total internal
# reflection at the macro normal beyond 0.73 rad), alone and under a diffuse layer.
GLASS = {
    "glass a=0.05": dict(transmission=1.0, alpha=0.05, ior=1.5),
    "glass a=0.3": dict(transmission=1.0, alpha=0.3, ior=1.5, glass_tint=(0.9, 0.5, 0.2)),
    "glass a=0.81": dict(transmission=1.0, alpha=0.81, ior=1.5),
    "glass inside a=0.3": dict(transmission=1.0, alpha=0.3, ior=1 / 1.5),
    "glass ior 2.5 + diffuse": dict(diffuse=0.5, tint=1.0, f0=0.04, transmission=0.1, alpha=0.3, ior=2.5),
}
ALL = {**MATERIALS, **GLASS}
WO_ANGLES = (0.2, 1.0, 1.45)
NORMAL = np.array([0.0, 0.0, 1.0])


def _wo(theta, n):
    return np.broadcast_to([np.sin(theta), 0.0, np.cos(theta)], (n, 3)).copy()


def _sphere_grid(n_theta, n_phi):
    """Midpoint quadrature over the sphere in (cos theta, phi): directions and weights."""
    z = -1 + (np.arange(n_theta) + 0.5) * (2 / n_theta)
    phi = (np.arange(n_phi) + 0.5) * (2 * np.pi / n_phi)
    z, phi = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - z * z)
    dirs = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1).reshape(-1, 3)
    return dirs, (2 / n_theta) * (2 * np.pi / n_phi)


def _pdf_on(dirs, material, theta):
    material = ALL[material] if isinstance(material, str) else material
    p = params(len(dirs), **material)
    n = np.broadcast_to(NORMAL, dirs.shape)
    return bsdf.pdf(p, n, _wo(theta, len(dirs)), dirs)


@pytest.mark.parametrize("name", MATERIALS)
@pytest.mark.parametrize("theta", WO_ANGLES)
def test_pdf_integrates_to_one(name, theta):
    # Integrate over half vectors h (wi = reflect(wo, h), dwi = 4 |wo.h| dh) on a grid in
    # (theta_h, phi_h) that resolves even the sharpest lobe around n.
    n_t, n_p = 3000, 300
    th = (np.arange(n_t) + 0.5) * (np.pi / n_t)
    ph = (np.arange(n_p) + 0.5) * (2 * np.pi / n_p)
    th, ph = np.meshgrid(th, ph, indexing="ij")
    h = np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], axis=-1).reshape(-1, 3)
    dh = (np.sin(th) * (np.pi / n_t) * (2 * np.pi / n_p)).reshape(-1)
    wo = _wo(theta, 1)[0]
    wo_h = h @ wo
    keep = wo_h > 0
    h, dh, wo_h = h[keep], dh[keep], wo_h[keep]
    wi = 2 * wo_h[:, None] * h - wo
    total = 0.0
    for part in np.array_split(np.arange(len(wi)), 8):
        total += np.sum(_pdf_on(wi[part], MATERIALS[name], theta) * 4 * wo_h[part] * dh[part])
    assert total == pytest.approx(1.0, abs=2e-3)


@pytest.mark.parametrize("name", ALL)
def test_sample_consistent_with_pdf_and_evaluate(name):
    n_samples = 20000
    rng = np.random.default_rng(1)
    for theta in WO_ANGLES:
        p = params(n_samples, **ALL[name])
        n = np.broadcast_to(NORMAL, (n_samples, 3))
        wo = _wo(theta, n_samples)
        wi, weight, pdf, delta = bsdf.sample(p, n, wo, rng.random((n_samples, 3)))
        assert not delta.any()
        np.testing.assert_allclose(np.linalg.norm(wi, axis=1), 1, atol=1e-9)
        np.testing.assert_allclose(pdf, bsdf.pdf(p, n, wo, wi), rtol=1e-9)
        cos = np.abs(wi[:, 2])
        expected = bsdf.evaluate(p, n, wo, wi) * (cos / np.where(pdf > 0, pdf, 1))[:, None]
        # evaluate() also has refraction through a half vector that no sample refracts
        # through (wo and wi on one side of it, as Cycles' evaluation): sample() gives
        # those directions (reflections below the surface) no weight.
        eta = p.ior.astype(np.float64)[:, None]
        h = -(wo + eta * wi)
        invalid = (wi[:, 2] < 0) & ((np.sum(h * wo, axis=1) * h[:, 2] <= 0) | (np.sum(h * wi, axis=1) * h[:, 2] >= 0))
        expected[invalid] = 0
        np.testing.assert_allclose(weight, np.where((pdf > 0)[:, None], expected, 0), rtol=1e-9, atol=1e-12)
        assert np.all(weight >= 0) and np.all(np.isfinite(weight))


def _chi2_quantile(df, z=4.0):
    """Wilson-Hilferty approximation of the chi-square quantile (z = 4: p ~ 3e-5)."""
    return df * (1 - 2 / (9 * df) + z * np.sqrt(2 / (9 * df))) ** 3


@pytest.mark.parametrize("name", ["diffuse", "glossy a=0.2", "glossy a=0.8", "plastic", "metal-on-diffuse",
                                  "exact dielectric", "glass a=0.3", "glass a=0.81", "glass inside a=0.3", "glass ior 2.5 + diffuse"])
def test_chi_square_samples_follow_pdf(name):
    theta = 0.9
    n_samples = 200_000
    n_theta, n_phi = 20, 40
    rng = np.random.default_rng(2)
    p = params(n_samples, **ALL[name])
    wi, _, _, _ = bsdf.sample(p, np.broadcast_to(NORMAL, (n_samples, 3)), _wo(theta, n_samples),
                              rng.random((n_samples, 3)))
    # Bins uniform in (cos theta, phi) over the sphere.
    def bin_of(d):
        bz = np.minimum(((d[:, 2] + 1) / 2 * n_theta).astype(int), n_theta - 1)
        bp = np.minimum(((np.arctan2(d[:, 1], d[:, 0]) % (2 * np.pi)) / (2 * np.pi) * n_phi).astype(int), n_phi - 1)
        return bz * n_phi + bp
    observed = np.bincount(bin_of(wi), minlength=n_theta * n_phi).astype(float)
    # Expected counts: pdf integrated over each bin with a 20x20 sub-grid.
    dirs, dw = _sphere_grid(n_theta * 20, n_phi * 20)
    expected = np.zeros(n_theta * n_phi)
    for part in np.array_split(np.arange(len(dirs)), 8):
        np.add.at(expected, bin_of(dirs[part]), _pdf_on(dirs[part], name, theta) * dw)
    expected *= n_samples
    # Pool bins with few expected samples (standard practice, as pbrt's chi2 test).
    order = np.argsort(expected)
    small = np.cumsum(expected[order]) < 5 * 4
    pooled_e = [expected[order][small].sum()] + list(expected[order][~small])
    pooled_o = [observed[order][small].sum()] + list(observed[order][~small])
    pooled_e, pooled_o = np.array(pooled_e), np.array(pooled_o)
    keep = pooled_e > 0
    assert pooled_o[~keep].sum() == 0
    chi2 = np.sum((pooled_o[keep] - pooled_e[keep]) ** 2 / pooled_e[keep])
    df = keep.sum() - 1
    assert chi2 < _chi2_quantile(df), f"chi2 {chi2:.1f} for {df} degrees of freedom"


@pytest.mark.parametrize("alpha", [0.01, 0.1, 0.4, 1.0])
def test_ggx_furnace_albedo_at_most_one(alpha):
    n_samples = 100_000
    rng = np.random.default_rng(3)
    for theta in (0.0, 0.8, 1.4, 1.55):
        p = params(n_samples, tint=1.0, f0=1.0, alpha=alpha)
        _, weight, _, _ = bsdf.sample(p, np.broadcast_to(NORMAL, (n_samples, 3)), _wo(theta, n_samples),
                                      rng.random((n_samples, 3)))
        albedo = weight[:, 0].mean()
        # Single-scattering GGX loses energy only to masking: <= 1, nearly 1 when smooth.
        assert np.all(weight <= 1 + 1e-9)
        assert albedo <= 1.0
        if alpha <= 0.1 and theta <= 0.8:
            assert albedo > 0.98
        if alpha == 1.0 and theta == 0.0:
            # alpha = 1: D = 1/pi, G2 = 2 cos_i / (1 + cos_i) -> E = int_0^1 c/(1+c) dc.
            assert albedo == pytest.approx(1 - np.log(2), rel=5e-3)


def test_lambert_albedo_and_reciprocity():
    rng = np.random.default_rng(4)
    n = 50_000
    p = params(n, diffuse=0.7, tint=1.0, f0=0.04, alpha=0.2)
    normal = np.broadcast_to(NORMAL, (n, 3))
    a = rng.normal(size=(n, 3))
    b = rng.normal(size=(n, 3))
    a[:, 2] = np.abs(a[:, 2])
    b[:, 2] = np.abs(b[:, 2])
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b /= np.linalg.norm(b, axis=1, keepdims=True)
    np.testing.assert_allclose(bsdf.evaluate(p, normal, a, b), bsdf.evaluate(p, normal, b, a), rtol=1e-9)
    pure = params(n, diffuse=0.7)
    _, weight, _, _ = bsdf.sample(pure, normal, _wo(0.5, n), rng.random((n, 3)))
    np.testing.assert_allclose(weight, 0.7, rtol=1e-6)


def test_delta_lobes():
    n = 4
    normal = np.broadcast_to(NORMAL, (n, 3))
    wo = _wo(0.6, n)
    mirror = params(n, tint=1.0, f0=0.9, alpha=0.0)
    assert bsdf.is_delta(mirror).all()
    wi, weight, _, delta = bsdf.sample(mirror, normal, wo, np.full((n, 3), 0.3))
    assert delta.all()
    np.testing.assert_allclose(wi, wo * [-1, -1, 1], atol=1e-12)
    np.testing.assert_allclose(weight, bsdf.schlick(np.full((n, 3), np.float32(0.9), np.float64), np.cos(np.full(n, 0.6))),
                               rtol=1e-9)
    # Smooth glass: reflect F + refract 1 - F (as Cycles), Snell's law.
    glass = params(n, transmission=1.0, alpha=0.0, ior=1.5)
    assert bsdf.is_delta(glass).all()
    fresnel, _ = bsdf.fresnel_dielectric(np.cos(np.full(n, 0.6)), np.full(n, 1.5))
    wi_r, w_r, valid_r = bsdf.sample_delta(glass, normal, wo, np.zeros(n))
    wi_t, w_t, valid_t = bsdf.sample_delta(glass, normal, wo, np.full(n, 0.999999))
    assert valid_r.all() and valid_t.all()
    p_reflect = fresnel
    np.testing.assert_allclose(p_reflect * w_r[:, 0] + (1 - p_reflect) * w_t[:, 0], 1.0, rtol=1e-9)
    # Light paths refract (1 - F) / eta^2 (the adjoint), picked as often as the camera's.
    _, w_light, _, _ = bsdf.sample(glass, normal, wo, np.full((n, 3), 0.999999), adjoint=True)
    np.testing.assert_allclose(w_light, 1 / 1.5 ** 2, rtol=1e-9)
    sin_t = np.hypot(wi_t[:, 0], wi_t[:, 1])
    np.testing.assert_allclose(sin_t * 1.5, np.sin(0.6), rtol=1e-9)
    assert np.all(wi_t[:, 2] < 0)
    # Total internal reflection from inside (relative ior 1/1.5 beyond the critical angle).
    inside = params(n, transmission=1.0, alpha=0.0, ior=1 / 1.5)
    wi, w, _ = bsdf.sample_delta(inside, normal, _wo(1.2, n), np.full(n, 0.999999))
    assert np.all(wi[:, 2] > 0)
    np.testing.assert_allclose(w, 1.0, rtol=1e-9)
    # A rough diffuse + delta-mirror coat is not delta: it is shaded and continued.
    coated = params(n, diffuse=0.5, tint=1.0, f0=0.04, alpha=0.0)
    assert not bsdf.is_delta(coated).any()
    assert bsdf.sample_delta(coated, normal, wo, np.zeros(n))[2].all()


def test_params_at_textures():
    from vpl_engine import Materials, Texture
    # 2 x 2 image, rows top-down: red green / blue white.
    image = Texture("rgb", np.array([[[1, 0, 0], [0, 1, 0]], [[0, 0, 1], [1, 1, 1]]], np.float32))
    rough = Texture("rough", np.array([[0.2, 0.4], [0.6, 0.8]], np.float32))
    materials = Materials.build([
        dict(name="plain", diffuse=(0.3, 0.2, 0.1), roughness=0.5),
        dict(name="textured", base_texture=0, roughness_texture=1, diffuse_scale=0.5, metallic=0.0,
             dielectric_f0=(0.04, 0.04, 0.04)),
        dict(name="metal map", base_texture=0, metallic_texture=1, diffuse_scale=1.0, dielectric_f0=(0.04,) * 3),
        dict(name="metal, untextured base", metallic_texture=1, metallic=1.0, diffuse=(0, 0, 0),
             specular_f0=(0.9, 0.6, 0.3), dielectric_f0=(0.04,) * 3)], textures=[image, rough])
    # Texel centres: (u, v) = (0.25, 0.75) is the top-left texel; u wraps.
    uv = np.array([[0.25, 0.75], [1.75, 0.25], [0.5, 0.75], [0.25, 0.75]])
    p = bsdf.params_at(materials, np.array([0, 1, 1, 2]), uv)
    np.testing.assert_allclose(p.diffuse[0], (0.3, 0.2, 0.1))
    assert p.alpha[0] == pytest.approx(0.25)
    np.testing.assert_allclose(p.diffuse[1], (0.5, 0.5, 0.5))            # white texel (bottom right) * 0.5
    assert p.alpha[1] == pytest.approx(0.8 ** 2)
    np.testing.assert_allclose(p.diffuse[2], (0.25, 0.25, 0))            # between red and green
    assert p.alpha[2] == pytest.approx(0.3 ** 2)
    # Metallic 0.2 from the map: diffuse * 0.8, f0 = lerp(0.04, red, 0.2).
    np.testing.assert_allclose(p.diffuse[3], (0.8, 0, 0), rtol=1e-6)
    np.testing.assert_allclose(p.spec_f0[3], (0.04 * 0.8 + 0.2, 0.032, 0.032), rtol=1e-5)
    assert len(p) == 4 and len(p.take(np.array([True, False, True, False]))) == 2
    # A metal whose colour lives in f0 keeps it when only metallic is textured.
    metal = bsdf.params_at(materials, np.array([3]), np.array([[0.75, 0.25]]))   # metallic 0.8
    np.testing.assert_allclose(metal.spec_f0[0], 0.04 * 0.2 + np.array([0.9, 0.6, 0.3]) * 0.8, rtol=1e-5)


def _random_directions(rng, n, upper):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    if upper:
        v[:, 2] = np.abs(v[:, 2])
    return v


@pytest.mark.parametrize("name", GLASS)
def test_rough_glass_pdf_integrates_to_one(name):
    # No delta lobe: the pdf integrates to 1 over the whole sphere (midpoint rule in
    # (cos theta, phi), fine enough for the sharpest lobe tested here).
    if name == "glass a=0.05":
        pytest.skip("too sharp for a uniform grid (the sampling test covers it)")
    dirs, dw = _sphere_grid(2000, 400)
    for theta in (0.3, 1.2):
        total = sum(np.sum(_pdf_on(dirs[part], name, theta)) * dw for part in np.array_split(np.arange(len(dirs)), 8))
        assert total == pytest.approx(1.0, abs=3e-3)


@pytest.mark.parametrize("multiscatter", [0.0, 1.0])
@pytest.mark.parametrize("ior", [1.6, 0.625, 2.0])    # 1/ior exact in float32
def test_rough_glass_adjoint(ior, multiscatter):
    # The adjoint (light paths) is the camera's BTDF with the directions swapped,
    # f*(wi, wo) = f(wo, wi): seen from wi the normal is on wi's side and the relative ior
    # inverts when wi is across the surface.
    rng = np.random.default_rng(5)
    n = 40_000
    wo, wi = _random_directions(rng, n, True), _random_directions(rng, n, False)
    across = wi[:, 2] < 0
    normal = np.broadcast_to(NORMAL, (n, 3))
    tint = (0.9, 0.5, 0.2)
    forward = bsdf.evaluate(params(n, transmission=1.0, alpha=0.2, ior=ior, glass_tint=tint, multiscatter=multiscatter),
                            normal, wo, wi)
    back_params = params(n, transmission=1.0, alpha=0.2, ior=ior, glass_tint=tint, multiscatter=multiscatter)
    back_params.ior = np.where(across, 1 / ior, ior).astype(np.float32)
    back_normal = np.where(across[:, None], -normal, normal)
    backward = bsdf.evaluate(back_params, back_normal, wi, wo, adjoint=True)
    assert np.count_nonzero(forward[across, 0] > 0) > n // 20 and np.count_nonzero(forward[~across, 0] > 0) > n // 4
    # (atol: the refracted side's Fresnel is ill-conditioned near the critical angle,
    # where grazing microfacets send tiny values)
    np.testing.assert_allclose(forward, backward, rtol=1e-6, atol=1e-5)


@pytest.mark.parametrize("ior", [1.5, 1 / 1.5])
def test_rough_glass_furnace(ior):
    # Energy: reflected + refracted <= 1 (the camera's BTDF, as Cycles' a throughput),
    # all kept when smooth, single-scattering loss growing with roughness.
    n_samples = 100_000
    rng = np.random.default_rng(6)
    normal = np.broadcast_to(NORMAL, (n_samples, 3))
    for theta in (0.0, 0.6, 1.2):
        energies = []
        for alpha in (0.002, 0.1, 0.4, 0.81, 1.0):
            p = params(n_samples, transmission=1.0, alpha=alpha, ior=ior)
            wi, weight, _, delta = bsdf.sample(p, normal, _wo(theta, n_samples), rng.random((n_samples, 3)))
            assert not delta.any()
            energy = weight[:, 0]
            assert np.all(energy <= 1 + 1e-9)
            energies.append(energy.mean())
        assert energies[0] > 0.995
        assert all(a > b for a, b in zip(energies, energies[1:]))
        if ior > 1:
            assert 0.75 < energies[3] < 0.97      # roughness 0.9: ~10% lost to single scattering


def _mean_weights(p, mu, samples, seed):
    """Mean sample weight (N,3) of `samples` camera samples at each of the configurations
    p (N entries, repeated) seen at n.wo = mu (N,)."""
    rows = np.repeat(np.arange(len(p)), samples)
    mus = mu[rows]
    wo = np.stack([np.sqrt(1 - mus * mus), np.zeros_like(mus), mus], axis=1)
    rng = np.random.default_rng(seed)
    _, weight, _, _ = bsdf.sample(p.take(rows), np.broadcast_to(NORMAL, (len(rows), 3)), wo, rng.random((len(rows), 3)))
    return weight.reshape(len(p), samples, 3).mean(axis=1)


@pytest.mark.parametrize("inside", [False, True])
def test_multiscatter_glass_furnace(inside):
    # Multiscatter GGX: the white glass lobe keeps all the energy, seen from outside and
    # from inside (Cycles' inside table: E there is as low as 0.4, rough, towards the
    # normal, where rough microfacets reflect much of the light back in).
    roughness, mu, ior = (a.ravel() for a in np.meshgrid([0.3, 0.6, 0.9, 1.0], [0.25, 0.6, 0.95], [1.33, 1.5, 2.0]))
    eta = 1 / ior if inside else ior
    single = params(len(mu), transmission=1.0, alpha=roughness ** 2, ior=eta)
    compensated = params(len(mu), transmission=1.0, alpha=roughness ** 2, ior=eta, multiscatter=1.0)
    e = _mean_weights(single, mu, 20_000, 8)[:, 0]
    albedo = _mean_weights(compensated, mu, 20_000, 8)[:, 0]
    assert e.min() < (0.5 if inside else 0.8)
    np.testing.assert_allclose(albedo, 1.0, atol=0.015)
    # Half the lobe compensated: half the energy back.
    half = params(len(mu), transmission=1.0, alpha=roughness ** 2, ior=eta, multiscatter=0.5)
    np.testing.assert_allclose(_mean_weights(half, mu, 20_000, 8)[:, 0], (1 + e) / 2, atol=0.01)


def test_multiscatter_glass_tint_darkens():
    # A coloured transmission tint: Cycles' multi-bounce tint Fms = T E_avg / (1 - T (1 - E_avg))
    # scales what the compensation adds back, per channel (1 + Fms (1 - E) / E).
    tint = np.array([1.0, 0.7, 0.3])
    mu = np.array([0.8])
    e, e_avg = ggx_albedo.glass_albedo(np.array([0.9]), mu, np.array([1.5]))
    single = _mean_weights(params(1, transmission=1.0, alpha=0.81, glass_tint=tint), mu, 200_000, 9)[0]
    ms = _mean_weights(params(1, transmission=1.0, alpha=0.81, glass_tint=tint, multiscatter=1.0), mu, 200_000, 9)[0]
    fms = tint * e_avg / (1 - tint * (1 - e_avg))
    np.testing.assert_allclose(ms / single, 1 + fms * (1 - e) / e, rtol=1e-6)
    assert ms[0] == pytest.approx(1.0, abs=0.015) and ms[2] < single[2] / e[0]


def test_multiscatter_table_matches_fresh_sampling():
    # The committed table at grid points against an independent pseudo-random estimate.
    roughness, sqrt_mu, z = ggx_albedo.grid()
    ior = ggx_albedo.ior_of_z(z)
    for r, m, eta in ((roughness[13], sqrt_mu[4], ior[9]), (roughness[15], sqrt_mu[12], ior[5]),
                      (roughness[8], sqrt_mu[10], 1 / ior[9]), (roughness[15], sqrt_mu[14], 1 / ior[12])):
        mu = np.array([m * m])
        fresh = _mean_weights(params(1, transmission=1.0, alpha=r * r, ior=eta), mu, 200_000, 10)[0, 0]
        e, _ = ggx_albedo.glass_albedo(np.array([r]), mu, np.array([eta]))
        assert e[0] == pytest.approx(fresh, abs=4e-3)
    e_avg_fresh = ggx_albedo.average_albedo(roughness[14], ior[7], seed=11)
    assert ggx_albedo.glass_albedo(np.array([roughness[14]]), np.ones(1), np.array([ior[7]]))[1] == pytest.approx(
        e_avg_fresh, abs=3e-3)


def test_rough_glass_smooth_limit():
    # Just above the delta threshold the lobe is the smooth glass: reflected share F,
    # refracted weight tint (1 - F) along Snell's direction.
    n = 200_000
    rng = np.random.default_rng(7)
    normal = np.broadcast_to(NORMAL, (n, 3))
    theta = 0.6
    tint = (0.9, 0.5, 0.2)
    smooth = params(n, transmission=1.0, alpha=0.0, ior=1.5, glass_tint=tint)
    rough = params(n, transmission=1.0, alpha=1.5 * bsdf.ALPHA_DELTA, ior=1.5, glass_tint=tint)
    assert bsdf.is_delta(smooth).all() and not bsdf.is_delta(rough).any()
    assert not bsdf.sample_delta(rough, normal, _wo(theta, n), np.zeros(n))[2].any()
    wi_t = bsdf.sample_delta(smooth, normal, _wo(theta, n), np.full(n, 0.999999))[0]
    fresnel, _ = bsdf.fresnel_dielectric(np.cos(np.full(1, theta)), np.full(1, 1.5))
    wi, weight, _, _ = bsdf.sample(rough, normal, _wo(theta, n), rng.random((n, 3)))
    down = wi[:, 2] < 0
    assert np.mean(~down) == pytest.approx(fresnel[0], abs=3e-3)
    np.testing.assert_allclose(weight[down].mean(axis=0) * np.mean(down), np.array(tint) * (1 - fresnel[0]),
                               rtol=5e-3)
    assert np.mean(wi[down] @ wi_t[0] > 0.999) > 0.99


@pytest.mark.parametrize("adjoint", [False, True])
def test_light_sample_mixture_reaches_every_refraction(adjoint):
    """sample(light_sample=True) at rough glass estimates the integral of the value a light
    sample evaluates (refractions through half vectors sampling never produces included,
    rough_glass): its mean weight is the albedo of evaluate() (uniform-sphere quadrature),
    above the sampled albedo at roughness 0.9."""
    n = 400000
    rng = np.random.default_rng(21)
    p = params(n, diffuse=0.0, transmission=1.0, alpha=0.81, ior=1.5)
    normal = np.broadcast_to([0.0, 0.0, 1.0], (n, 3))
    wo = np.broadcast_to([0.6, 0.0, 0.8], (n, 3))
    _, weight, pdf, _ = bsdf.sample(p, normal, wo, rng.random((n, 3)), adjoint=adjoint, light_sample=np.ones(n, bool))
    _, sampled_weight, _, _ = bsdf.sample(p, normal, wo, rng.random((n, 3)), adjoint=adjoint)
    z = rng.uniform(-1, 1, n)
    phi = rng.uniform(0, 2 * np.pi, n)
    wi = np.stack([np.sqrt(1 - z * z) * np.cos(phi), np.sqrt(1 - z * z) * np.sin(phi), z], axis=1)
    full = (bsdf.evaluate(p, normal, wo, wi, adjoint=adjoint)[:, 0] * np.abs(z)).mean() * 4 * np.pi
    assert np.all(pdf > 0)
    assert weight[:, 0].mean() == pytest.approx(full, rel=0.01)
    assert sampled_weight[:, 0].mean() < 0.97 * full


def test_layer_dims_the_diffuse_seen_from_the_camera_side():
    # Cycles' layering: diffuse x (1 - albedo of the specular layer seen from the camera
    # side), here the reflection tables' E_r mix(f0, 1, s) times the multiscatter darkening.
    # On light paths (adjoint) the camera side is wi: f*(wi, wo) = f(wo, wi).
    rng = np.random.default_rng(3)
    n = 2000
    wo, wi = _random_directions(rng, n, True), _random_directions(rng, n, True)
    normal = np.broadcast_to(NORMAL, (n, 3))
    p = params(n, diffuse=0.7, alpha=0.36, layer=1.0, layer_multiscatter=0.0)
    f = bsdf.evaluate(p, normal, wo, wi)
    _, _, s = ggx_albedo.reflection_albedo(np.full(n, 0.6), wo[:, 2], np.full(n, 1.79))
    np.testing.assert_allclose(f[:, 0], 0.7 / np.pi * (1 - (0.08 + 0.92 * s)), rtol=1e-6)
    np.testing.assert_allclose(bsdf.evaluate(p, normal, wi, wo, adjoint=True), f, rtol=1e-6)
    # Grazing views see more of the layer; a light-path's incoming side does not matter.
    assert np.corrcoef(f[:, 0], wo[:, 2])[0, 1] > 0.5
    assert abs(np.corrcoef(f[:, 0], wi[:, 2])[0, 1]) < 0.1
    # layer_table's lookups against layer() itself.
    mu = rng.random(n)
    table = bsdf.layer_table(p.take(np.arange(1)))
    np.testing.assert_allclose(bsdf.layer_lookup(table, np.zeros(n, np.int64), mu.astype(np.float32)),
                               bsdf.layer(p, mu), atol=2e-3)


def test_reflection_tables_match_fresh_sampling():
    # E_r against a cosine-weighted integral of the white GGX lobe, and s against the
    # remapped dielectric Fresnel averaged over that lobe.
    rng = np.random.default_rng(12)
    n = 400_000
    roughness, sqrt_mu, z = ggx_albedo.grid()
    for r, m, ior in ((roughness[12], sqrt_mu[5], ggx_albedo.ior_of_z(z[9])), (roughness[6], sqrt_mu[13], 1.79)):
        mu = m * m
        wi = sampling.to_world(sampling.cosine_hemisphere(rng.random(n), rng.random(n)), np.broadcast_to(NORMAL, (n, 3)))
        wo = np.broadcast_to([np.sqrt(1 - mu * mu), 0.0, mu], (n, 3))
        white = params(n, tint=1.0, f0=1.0, alpha=r * r)
        f = bsdf.evaluate(white, np.broadcast_to(NORMAL, (n, 3)), wo, wi)[:, 0] * np.pi
        h = wo + wi
        h /= np.linalg.norm(h, axis=1, keepdims=True)
        fresnel, _ = bsdf.fresnel_dielectric(np.sum(wo * h, axis=1), ior)
        f0 = ((ior - 1) / (ior + 1)) ** 2
        e, _, s = ggx_albedo.reflection_albedo(np.array([r]), np.array([mu]), np.array([ior]))
        assert e[0] == pytest.approx(f.mean(), rel=5e-3)
        assert s[0] == pytest.approx(np.mean(f * np.clip((fresnel - f0) / (1 - f0), 0, 1)) / f.mean(), abs=4e-3)


@pytest.mark.parametrize("roughness", [0.1, 0.3, 0.5, 0.7, 0.9, 1.0])
def test_multiscatter_ggx_white_furnace(roughness):
    # Cycles' Multiscatter GGX: a white lobe (f0 = 1, Fss = 1) scaled by 1 / E reflects all
    # the light at every roughness and angle (up to the table's interpolation); Fss < 1
    # scales it by 1 + Fms (1 - E) / E, Fms = Fss E_avg / (1 - Fss (1 - E_avg)): E + Fms (1 - E).
    n_samples = 100_000
    rng = np.random.default_rng(13)
    for theta in (0.0, 0.8, 1.3):
        for fms in (1.0, 0.5):
            p = params(n_samples, tint=1.0, f0=1.0, alpha=roughness ** 2, spec_multiscatter=fms)
            _, weight, _, _ = bsdf.sample(p, np.broadcast_to(NORMAL, (n_samples, 3)), _wo(theta, n_samples),
                                          rng.random((n_samples, 3)))
            e, e_avg, _ = ggx_albedo.reflection_albedo(np.array([roughness]), np.array([np.cos(theta)]),
                                                       np.array([1.5]))
            expected = e[0] + fms * e_avg[0] / (1 - fms * (1 - e_avg[0])) * (1 - e[0])
            assert weight[:, 0].mean() == pytest.approx(expected, rel=1e-2), (theta, fms)
            if fms == 1.0:
                assert weight[:, 0].mean() == pytest.approx(1.0, abs=1.5e-2), theta


def test_multiscatter_ggx_is_single_scattering_without_it():
    # GGX (spec_multiscatter 0) is the plain single-scattering lobe.
    rng = np.random.default_rng(14)
    n = 1000
    wo, wi = _random_directions(rng, n, True), _random_directions(rng, n, True)
    normal = np.broadcast_to(NORMAL, (n, 3))
    single = bsdf.evaluate(params(n, tint=1.0, f0=0.9, alpha=0.5), normal, wo, wi)
    multi = bsdf.evaluate(params(n, tint=1.0, f0=0.9, alpha=0.5, spec_multiscatter=1.0), normal, wo, wi)
    e, _, _ = ggx_albedo.reflection_albedo(np.full(n, np.sqrt(0.5)), wo[:, 2], np.full(n, 1.5))
    np.testing.assert_allclose(multi, single / e[:, None], rtol=1e-9)


@pytest.mark.parametrize("ior, tint", [(1.5, 1.0), (1.33, (1.0, 0.5, 0.2)), (2.2, 1.0)])
def test_dielectric_specular_has_the_exact_fresnel(ior, tint):
    # Principled's dielectric specular: F = mix(F0 x tint, 1, (F(wo.h) - F0) / (1 - F0)),
    # the exact dielectric Fresnel F of the IOR (its own at a white tint), as Cycles'
    # generalised Schlick with exponent < 0; the mirror's delta weight likewise.
    f0 = ((ior - 1) / (ior + 1)) ** 2 * np.asarray(tint, np.float64) * np.ones(3)
    cos = np.linspace(0.0, 1.0, 101)
    p = params(len(cos), tint=1.0, f0=f0, dielectric=1 - f0, spec_ior=ior)
    exact, _ = bsdf.fresnel_dielectric(cos, ior)
    remapped = (exact - f0[0] / np.broadcast_to(tint, 3)[0]) / (1 - f0[0] / np.broadcast_to(tint, 3)[0])
    expected = f0 + (1 - f0) * np.clip(remapped, 0, 1)[:, None]
    np.testing.assert_allclose(bsdf.glossy_fresnel(p, cos), expected, atol=1e-6)
    if tint == 1.0:
        np.testing.assert_allclose(bsdf.glossy_fresnel(p, cos)[:, 0], exact, atol=1e-6)
    # evaluate(): that Fresnel times the white lobe's D G2 / (4 n.wo n.wi), at wo.h.
    rng = np.random.default_rng(15)
    n = 2000
    wo, wi = _random_directions(rng, n, True), _random_directions(rng, n, True)
    normal = np.broadcast_to(NORMAL, (n, 3))
    h = wo + wi
    h /= np.linalg.norm(h, axis=1, keepdims=True)
    white = bsdf.evaluate(params(n, tint=1.0, f0=1.0, alpha=0.3), normal, wo, wi)
    lobe = bsdf.evaluate(params(n, tint=1.0, f0=f0, dielectric=1 - f0, spec_ior=ior, alpha=0.3), normal, wo, wi)
    fresnel = bsdf.glossy_fresnel(params(n, tint=1.0, f0=f0, dielectric=1 - f0, spec_ior=ior), np.sum(wo * h, axis=1))
    np.testing.assert_allclose(lobe, white * fresnel, rtol=1e-9)
    # The smooth limit: a mirror reflecting that Fresnel at n.wo.
    mirror = params(3, tint=1.0, f0=f0, dielectric=1 - f0, spec_ior=ior, alpha=1e-4)
    cos_o = np.array([1.0, 0.5, 0.1])
    _, weight, _ = bsdf.sample_delta(mirror, np.broadcast_to(NORMAL, (3, 3)),
                                     np.stack([np.sqrt(1 - cos_o ** 2), 0 * cos_o, cos_o], axis=1), np.zeros(3))
    np.testing.assert_allclose(weight, bsdf.glossy_fresnel(mirror, cos_o), rtol=1e-9)


def test_f82_tint_matches_cycles_formula():
    # Cycles' F82-tint: Schlick's F0 + (1 - F0)(1 - c)^5 minus b c (1 - c)^6, with b making
    # it Schlick's value x tint at c = 1/7, clamped at 0 (a black tint dips below).
    f0, tint = np.array([0.9, 0.6, 0.3]), np.array([1.0, 0.5, 0.0])
    f, f5 = 6 / 7, (6 / 7) ** 5
    b = (f0 + (1 - f0) * f5) * (7 / (f5 * f)) * (1 - tint)
    cos = np.linspace(0, 1, 50)
    p = params(len(cos), tint=1.0, f0=f0, f82=b)
    expected = f0 + (1 - f0) * ((1 - cos) ** 5)[:, None] - b * (cos * (1 - cos) ** 6)[:, None]
    assert expected.min() < -0.01
    np.testing.assert_allclose(bsdf.glossy_fresnel(p, cos), np.maximum(expected, 0), atol=1e-6)
    # evaluate() never negative.
    rng = np.random.default_rng(17)
    n = 2000
    f = bsdf.evaluate(params(n, tint=1.0, f0=f0, f82=b, alpha=0.3), np.broadcast_to(NORMAL, (n, 3)),
                      _random_directions(rng, n, True), _random_directions(rng, n, True))
    assert f.min() >= 0 and np.any(f[:, 2] == 0)
    at_82 = bsdf.glossy_fresnel(params(1, tint=1.0, f0=f0, f82=b), np.array([1 / 7]))[0]
    np.testing.assert_allclose(at_82, (f0 + (1 - f0) * f5) * tint, atol=1e-6)


@pytest.mark.parametrize("material", ["exact dielectric", "F82 metal"])
def test_folded_view_keeps_the_lobe_energy(material):
    # The gather's float32 View folds the dielectric and F82 terms into Schlick's edge,
    # energy-matched at wo: its albedo (a cosine-weighted integral over wi) is the exact
    # lobe's, within the tables' interpolation; per direction it stays close.
    n = 200_000
    rng = np.random.default_rng(16)
    spec = dict(MATERIALS[material], diffuse=0.0, layer=0.0)
    for theta in (0.2, 1.0, 1.4):
        p = params(n, **spec)
        normal = np.broadcast_to(NORMAL, (n, 3))
        wo = _wo(theta, n)
        wi = sampling.to_world(sampling.cosine_hemisphere(rng.random(n), rng.random(n)), normal)
        exact = bsdf.evaluate(p, normal, wo, wi)
        folded_view = bsdf.view(p, normal, wo, np.float64, exact=False)
        folded = bsdf._value(folded_view, wi[:, 2].copy(), np.sum(wo * wi, axis=1))
        np.testing.assert_allclose(folded.mean(axis=0), exact.mean(axis=0), rtol=0.02)
        # float32, as the gather builds it, against the float64 fold.
        v32 = bsdf.view(p, normal.astype(np.float32), wo.astype(np.float32), np.float32)
        assert v32.spec_dielectric is None
        np.testing.assert_allclose(v32.spec_edge, folded_view.spec_edge, rtol=1e-4, atol=1e-6 * np.abs(folded_view.spec_edge).max())
