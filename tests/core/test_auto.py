"""Automatic samples (vpl_engine/auto.py): deterministic for a seed with a noise threshold,
the error it stops at follows the threshold, a time limit ends the render at the limit,
and the distribution it picks."""
from dataclasses import replace

import numpy as np
import pytest

from vpl_engine import Session, Settings, SettingsError, render
from vpl_engine.auto import COUNTS, NOISE, PILOT_COUNTS, PILOT_ROUNDS, TIME, AutoRender
from vpl_engine.passes import COMBINED, COMPONENTS, DIRECT, LOCAL
from vpl_engine.plan import make_plan

from test_local import open_box

AUTO = Settings(threads=2, seed=3)


@pytest.fixture(scope="module")
def box():
    return open_box(size=16)


def rel_rms(image, reference):
    """The benchmark's relative error (bench/metrics.py), as a root mean square."""
    a, r = image[..., :3].astype(np.float64), reference[..., :3].astype(np.float64)
    return float(np.sqrt(np.mean((a - r) ** 2 / (r ** 2 + 0.01))))


def test_noise_threshold_render_is_deterministic_for_a_seed(box):
    settings = replace(AUTO, noise_threshold=0.1)
    first, second = render(box, settings), render(box, settings)
    for name in first:
        np.testing.assert_array_equal(first[name], second[name], err_msg=name)
    a, b = first.report.auto, second.report.auto
    assert a.stop == b.stop == NOISE and a.error <= 0.1
    assert [p.describe() for p in a.rounds] == [p.describe() for p in b.rounds] and len(a.rounds) > 2
    assert a.totals == b.totals and a.distribution == b.distribution == "LIGHT_TRACING"
    assert "auto" in a.describe() and "stopped at the noise threshold" in a.describe()


def test_the_passes_sum_to_combined_and_refine_after_each_round(box):
    partials = []
    out = render(box, replace(AUTO, noise_threshold=0.1, use_local=True),
                 progress=lambda f, text, partial: partials.append((f, partial)) if partial else None)
    combined = sum(out[name][..., :3] for name in COMPONENTS)
    np.testing.assert_allclose(out[COMBINED][..., :3], combined, rtol=1e-6)
    assert len(partials) == len(out.report.auto.rounds) and out.report.auto.totals["local"] > 0
    assert all(0 <= f <= 1 for f, _ in partials) and partials[-1][0] == pytest.approx(1.0, abs=0.35)


def test_each_round_takes_the_mean_of_its_own_local_batches(box):
    # The rounds of an automatic render share one report, whose batch count runs over all
    # of them: a round's VPL Local is still its own batches' mean, the same plan rendered
    # again in the same render gives the same image.
    settings = replace(AUTO, auto_samples=False, distribution="LIGHT_TRACING", aa_samples=1, num_vpls=64,
                       vpl_passes=1, use_local=True, local_per_pixel=1)
    with Session(box) as session:
        session.report = session.new_report(make_plan(box, settings))
        first = session.render_plan(session.report.plan, settings, parts=True)
        second = session.render_plan(session.report.plan, settings, parts=True)
    assert session.report.local_batches == 2 and first[LOCAL][..., :3].max() > 0
    for name in COMPONENTS:
        np.testing.assert_array_equal(second[name], first[name], err_msg=name)


def test_halving_the_noise_threshold_halves_the_error(box):
    """Against a converged reference (the same engine and clamp, far below both
    thresholds), over two seeds: the error ratio is 2 within 30%."""
    reference = render(box, replace(AUTO, noise_threshold=0.015, seed=99))[COMBINED]
    errors = {}
    for threshold in (0.1, 0.05):
        runs = [render(box, replace(AUTO, noise_threshold=threshold, seed=seed)) for seed in (1, 2)]
        errors[threshold] = np.mean([rel_rms(r[COMBINED], reference) for r in runs])
        for r in runs:   # the estimate it stopped at is the error it has, within 30%
            assert r.report.auto.error == pytest.approx(rel_rms(r[COMBINED], reference), rel=0.3)
    assert errors[0.1] / errors[0.05] == pytest.approx(2.0, rel=0.3), errors


def ray_clock(session, threads=2):
    """A clock that advances with the rays traced (1 s per million): a render whose cost
    the plan can predict exactly, whatever else the machine runs."""
    accel = session.accel(threads)
    return lambda: accel.rays_traced * 1e-6


@pytest.mark.parametrize("auto_samples", (True, False))
def test_time_limit_ends_the_render_at_the_limit(box, auto_samples):
    with Session(box) as session:
        clock = ray_clock(session)
        start = clock()
        settings = replace(AUTO, noise_threshold=0.0, time_limit=0.6, auto_samples=auto_samples, aa_samples=4096,
                           emission_samples=0)
        out = AutoRender(session, settings, None, None, (), None, clock).run()
        used = clock() - start
    plan = out.report.auto
    assert plan.stop == TIME and out.report.stage == "done"
    assert np.all(np.isfinite(out[COMBINED])) and out[COMBINED][..., :3].mean() > 0
    if auto_samples:
        # It stops once the smallest round no longer fits: within one pilot round of the limit.
        pilot_round = plan.rounds[0]
        assert 0.6 * 0.8 <= used <= 0.6 * 1.05, (used, pilot_round.describe())
    else:
        assert used >= 0.6 and plan.totals["aa"] == 4096   # stopped mid-way through the counts set


def test_manual_counts_render_as_set(box):
    settings = replace(AUTO, auto_samples=False, aa_samples=2, num_vpls=64, vpl_passes=2, distribution="AUTO")
    out = render(box, settings)
    plan = out.report.auto
    assert plan.stop == COUNTS and len(plan.rounds) == 1 and plan.rounds[0].aa_samples == 2
    assert plan.distribution == "LIGHT_TRACING" and plan.describe().startswith("manual, 1 round: 2 spp")


def test_automatic_samples_need_a_threshold_or_a_limit():
    with pytest.raises(SettingsError, match="noise threshold or a time limit"):
        Settings(noise_threshold=0.0, time_limit=0.0)
    Settings(noise_threshold=0.0, time_limit=0.0, auto_samples=False)


def test_cancel_keeps_the_rounds_done(box):
    with Session(box) as session:
        polls = []

        def cancel():
            polls.append(session.report.auto.rounds[:] if session.report.auto else [])
            return len(session.report.auto.rounds) >= 3
        out = session.render(replace(AUTO, noise_threshold=0.01), cancel=cancel)
    assert out.report.stage == "cancelled" and len(out.report.auto.rounds) == 2
    assert out[COMBINED][..., :3].mean() > 0


def test_a_cut_round_keeps_the_stages_it_finished(box):
    """Cancelled in its global stage, the third round's emission rays and AA samples
    join the image; its light paths do not."""
    with Session(box) as session:
        def cancel():
            auto = session.report.auto
            return auto is not None and len(auto.rounds) >= 3 and session.report.stage == "global"
        out = session.render(replace(AUTO, noise_threshold=0.01), cancel=cancel)
    plan = out.report.auto
    assert out.report.stage == "cancelled" and len(plan.rounds) == 3
    assert plan.totals["aa"] == sum(p.aa_samples for p in plan.rounds)
    assert plan.totals["emission"] == sum(p.emission_samples for p in plan.rounds)
    # The two pilot rounds' light paths alone.
    assert plan.rounds[2].vpl_passes > 0 and plan.totals["paths"] == PILOT_ROUNDS * PILOT_COUNTS["paths"]
    combined = sum(out[name][..., :3] for name in COMPONENTS)
    np.testing.assert_allclose(out[COMBINED][..., :3], combined, rtol=1e-6)


def test_the_emitters_seen_get_rays_of_their_own_and_stay_in_vpl_direct():
    """The rounds plan the emission rays as a pass of their own, at least one per AA
    sample, and VPL Direct keeps their light: its mean is a manual render's."""
    from vpl_engine import Lights
    from test_light_groups import box_scene
    # An area light and an emissive panel in view (a tiny bright lamp's outline would make
    # the image means too noisy to compare).
    scene = box_scene(lights=Lights(area_center=[(-0.4, 0.2, 1.5)], area_u=[(0.2, 0, 0)], area_v=[(0, 0.2, 0)],
                                    area_normal=[(0, 0, -1)], area_radiance=[(3, 3, 4)], area_group=[1]))
    out = render(scene, replace(AUTO, noise_threshold=0.05))
    plan = out.report.auto
    assert all(p.emission_samples >= p.aa_samples for p in plan.rounds)
    assert plan.totals["emission"] == sum(p.emission_samples for p in plan.rounds) >= plan.totals["aa"]
    manual = render(scene, Settings(threads=2, seed=3, auto_samples=False, distribution="LIGHT_TRACING",
                                    aa_samples=64, emission_samples=256, num_vpls=4000))
    for name in (DIRECT, COMBINED):
        assert out[name][..., :3].mean() == pytest.approx(manual[name][..., :3].mean(), rel=0.05), name
