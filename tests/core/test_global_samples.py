"""global_samples: the global component gathered at the first AA samples of each pixel."""
import numpy as np

from vpl_engine import render

from test_direct import down_camera, floor, make_scene, point_light, quad, settings

GLOBAL, DIRECT = "VPL Global", "VPL Direct"


def corner_scene():
    wall = quad((0, 0.5, 1), (2, 0, 0), (0, 0, 1)), 0
    return make_scene(down_camera(3.0, 2.0, 8), [floor(), wall], lights=point_light((0.3, 0, 1.5), (5, 5, 5)))


def test_global_of_the_first_samples_equals_a_render_with_that_many_samples():
    scene = corner_scene()
    common = dict(max_bounces=2, num_vpls=256, vpl_passes=2, clamp=0.0)
    few = render(scene, settings(aa_samples=2, **common))
    many = render(scene, settings(aa_samples=8, global_samples=2, **common))
    assert few[GLOBAL][..., :3].mean() > 0.01
    # Sample positions do not depend on the sample count: the same G-buffers, bit for bit.
    np.testing.assert_array_equal(many[GLOBAL], few[GLOBAL])
    assert not np.array_equal(many[DIRECT], few[DIRECT])
    np.testing.assert_array_equal(many["Combined"][..., :3], many[DIRECT][..., :3] + many[GLOBAL][..., :3]
                                  + many["VPL Local"][..., :3])
    # 0 and values above aa_samples gather at every AA sample.
    every = render(scene, settings(aa_samples=2, global_samples=5, **common))
    np.testing.assert_array_equal(every[GLOBAL], few[GLOBAL])


def test_interleaved_passes_gather_each_pass_at_one_sample_and_stay_unbiased():
    scene = corner_scene()
    common = dict(max_bounces=2, num_vpls=512, vpl_passes=8, aa_samples=8, clamp=0.0)
    every = render(scene, settings(**common))
    interleaved = render(scene, settings(interleave_passes=True, **common))
    # The same VPL sets and G-buffers, each pass gathered at one of the 8 samples: an eighth
    # of the gather's shadow rays, and the same image up to the noise of fewer pairs.
    assert interleaved.report.rays < every.report.rays / 4
    np.testing.assert_array_equal(interleaved[DIRECT], every[DIRECT])
    mean_every, mean_one = every[GLOBAL][..., :3].mean(), interleaved[GLOBAL][..., :3].mean()
    assert mean_every > 0.01
    assert abs(mean_one / mean_every - 1) < 0.03
