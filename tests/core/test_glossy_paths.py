"""Sharp glossy lobes routed through continued camera paths (docs/ALGORITHMS.md 21)."""
from dataclasses import replace

import numpy as np
import pytest

from vpl_engine import Materials, Session, Settings, bsdf, glossy_paths
from vpl_engine.light_passes import without_lobes
from vpl_engine.passes import GLOBAL, LOCAL

from test_light_passes import showroom

SETTINGS = Settings(auto_samples=False, distribution="LIGHT_TRACING", aa_samples=2, num_vpls=1024, vpl_passes=2,
                    max_bounces=3, clamp=0.1, threads=2, local_per_pixel=1)


def glossy_params(roughness, n=1):
    materials = Materials.build([dict(name="Glossy", diffuse=(0.4, 0.3, 0.2), specular_f0=(0.5, 0.5, 0.5),
                                      roughness=roughness),
                                 dict(name="Rough glass", diffuse=(0.0, 0.0, 0.0), specular_tint=(0.0, 0.0, 0.0),
                                      transmission=1.0, ior=1.45, roughness=roughness)])
    return bsdf.params_at(materials, np.zeros(n, np.int32), np.zeros((n, 2), np.float32)), \
        bsdf.params_at(materials, np.ones(n, np.int32), np.zeros((n, 2), np.float32))


def test_the_routed_and_the_kept_lobes_sum_to_the_bsdf():
    """What the gather keeps of a routed point and its GGX lobe alone add up to its BSDF in
    every direction, so the continuation and the gather count no light twice."""
    n = 4096
    params, _ = glossy_params(0.15, n)
    rng = np.random.default_rng(2)
    normal = np.tile([0.0, 0.0, 1.0], (n, 1))
    wo = rng.normal(size=(n, 3))
    wo[:, 2] = np.abs(wo[:, 2]) + 0.05
    wo /= np.linalg.norm(wo, axis=1, keepdims=True)
    wi = rng.normal(size=(n, 3))
    wi /= np.linalg.norm(wi, axis=1, keepdims=True)
    mask = np.ones(n, bool)
    mask[::3] = False                     # not routed: kept whole
    kept = glossy_paths._without_glossy(params, mask)
    lobe = without_lobes(params, diffuse=True, glass=True)
    full = bsdf.evaluate(params, normal, wo, wi)
    routed_part = np.where(mask[:, None], bsdf.evaluate(lobe, normal, wo, wi), 0.0)
    np.testing.assert_allclose(bsdf.evaluate(kept, normal, wo, wi) + routed_part, full, rtol=1e-6, atol=1e-9)
    assert np.any(routed_part > 1.0)      # the lobe peaks far above the diffuse's 0.4 / pi


def test_sharp_and_routed_follow_the_peak():
    settings = Settings()
    for roughness, expected in ((0.1, True), (0.7, False)):
        params, glass = glossy_params(roughness)
        assert glossy_paths.sharp(params, settings)[0] == expected
        assert not glossy_paths.sharp(glass, settings)[0]
    params, _ = glossy_params(0.1)
    assert not glossy_paths.sharp(params, replace(settings, glossy_route=0.0))[0]
    assert not glossy_paths.sharp(params, replace(settings, use_vsl=True))[0]


def render(settings):
    with Session(showroom()) as session:
        return session.render(settings).passes


def test_routing_matches_the_unrouted_estimate_over_seeds():
    """The showroom's metal floor (roughness 0.3, routed and sharp): its indirect light,
    routed through continued camera paths, has the unrouted estimate's mean over seeds
    (within 4 standard errors and 2% for the light the continuation leaves out, chains
    through two sharp lobes)."""
    means = {}
    for route in (0.0, SETTINGS.glossy_route):
        images = [render(replace(SETTINGS, glossy_route=route, seed=seed)) for seed in range(3)]
        indirect = np.array([(im[GLOBAL][..., :3].astype(np.float64) + im[LOCAL][..., :3]).mean() for im in images])
        means[route] = indirect.mean(), indirect.std(ddof=1) / np.sqrt(len(indirect))
    (plain, plain_error), (routed, routed_error) = means[0.0], means[SETTINGS.glossy_route]
    assert routed > 0.1
    assert routed == pytest.approx(plain, abs=4 * np.hypot(plain_error, routed_error) + 0.02 * plain)


def test_stochastic_lightcuts_gather_the_continued_paths_too(monkeypatch):
    """With STOCHASTIC_LIGHTCUTS the continued camera paths gather their hits' VPLs by the
    pass's cuts too (split by the hits' lobes, as the paths need), not by summing every
    VPL: the global light has ALL's mean over seeds, and nothing falls back to ALL."""
    from vpl_engine import gather as gather_module
    exact_gathers = []
    every_vpl = gather_module.gather_in_pieces
    monkeypatch.setattr(gather_module, "gather_in_pieces",
                        lambda *a, **kw: exact_gathers.append(kw) or every_vpl(*a, **kw))
    means, warnings = {}, []
    for method in ("ALL", "STOCHASTIC_LIGHTCUTS"):
        settings = replace(SETTINGS, global_method=method, use_local=False)
        exact_gathers.clear()
        globals_ = []
        for seed in range(3):
            with Session(showroom()) as session:
                result = session.render(replace(settings, seed=seed))
            globals_.append(result.passes[GLOBAL][..., :3].astype(np.float64).mean())
            warnings += result.report.warnings
        means[method] = np.mean(globals_), np.std(globals_, ddof=1) / np.sqrt(len(globals_))
        # ALL: the G-buffer's gathers and the continued paths' (split by lobes).
        assert any(kw.get("split") for kw in exact_gathers) == (method == "ALL")
    (exact, exact_error), (cuts, cuts_error) = means["ALL"], means["STOCHASTIC_LIGHTCUTS"]
    assert cuts == pytest.approx(exact, abs=4 * np.hypot(exact_error, cuts_error) + 0.02 * exact)
    assert not [w for w in warnings if "does not split" in w]
