"""numpy's OpenBLAS held to one thread while the engine renders.

The engine's own workers (settings.threads) keep the cores busy. OpenBLAS runs large
matrix-vector and matrix products (luminance weights, colour transforms) on threads of
its own besides, which spin between calls: on the 160 px Cornell box at threads=1 they
doubled the CPU time of the emission and direct stages (0.28 -> 0.50 s and 0.49 -> 0.94
s) at the same wall time, and with more render threads they take cores from the workers.
The library is the one numpy's wheels bundle (numpy.libs/ on Linux, numpy/.libs on
Windows, numpy/.dylibs on macOS); where there is none (another BLAS, another build),
nothing changes.
"""
import contextlib
import ctypes
from functools import lru_cache
from pathlib import Path
import threading

import numpy as np

_lock = threading.Lock()
_held = {"depth": 0, "before": None}


@lru_cache(maxsize=1)
def openblas_threads():
    """(get, set) of the bundled OpenBLAS's thread count, or None."""
    root = Path(np.__file__).resolve().parent
    for folder in (root.parent / "numpy.libs", root / ".libs", root / ".dylibs"):
        for path in sorted(folder.glob("*openblas*")) if folder.is_dir() else ():
            try:
                library = ctypes.CDLL(str(path))
            except OSError:
                continue
            for prefix in ("", "scipy_"):
                for suffix in ("64_", ""):
                    get = getattr(library, f"{prefix}openblas_get_num_threads{suffix}", None)
                    put = getattr(library, f"{prefix}openblas_set_num_threads{suffix}", None)
                    if get is not None and put is not None:
                        get.restype, put.argtypes = ctypes.c_int, (ctypes.c_int,)
                        return get, put
    return None


@contextlib.contextmanager
def single_threaded():
    """OpenBLAS on one thread inside, its thread count as before once the last of any
    nested or concurrent renders leaves."""
    calls = openblas_threads()
    if calls is None:
        yield
        return
    get, put = calls
    with _lock:
        if _held["depth"] == 0:
            _held["before"] = get()
            put(1)
        _held["depth"] += 1
    try:
        yield
    finally:
        with _lock:
            _held["depth"] -= 1
            if _held["depth"] == 0:
                put(_held["before"])
