"""OpenBLAS held to one thread while the engine renders (vpl_engine/blas.py): its own
threads would spin beside the engine's workers."""
import threading

import pytest

from vpl_engine import blas, render
from vpl_engine.settings import Settings

from test_lightcuts import cornell_box

calls = blas.openblas_threads()
pytestmark = pytest.mark.skipif(calls is None, reason="numpy has no bundled OpenBLAS here")


def test_one_thread_inside_and_the_count_restored_after_nesting():
    get, put = calls
    put(2)
    with blas.single_threaded():
        assert get() == 1
        with blas.single_threaded():
            assert get() == 1
        assert get() == 1
    assert get() == 2


def test_a_render_runs_on_one_blas_thread_and_leaves_the_count_as_it_was():
    get, put = calls
    put(2)
    seen = []
    settings = Settings(auto_samples=False, aa_samples=1, num_vpls=64, vpl_passes=1, use_local=False, threads=2)
    render(cornell_box(8, 6, glossy=False), settings, progress=lambda *_: seen.append(get()))
    assert seen and set(seen) == {1}
    assert get() == 2


def test_concurrent_renders_restore_the_count_once_the_last_ends():
    get, put = calls
    put(2)
    inside, release = threading.Event(), threading.Event()

    def hold():
        with blas.single_threaded():
            inside.set()
            release.wait(10)
    worker = threading.Thread(target=hold)
    worker.start()
    inside.wait(10)
    with blas.single_threaded():
        pass
    assert get() == 1          # the other render still runs
    release.set()
    worker.join()
    assert get() == 2
