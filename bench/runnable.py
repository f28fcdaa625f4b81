"""Threads runnable per stage: how many cores a render's stages could keep busy, measured
so that other processes on the machine matter far less than to CPU/wall.

A sampler process reads the state of every thread of the render's process from
/proc/PID/task/*/stat (Linux) RATE times a second and records which are runnable ("R":
running, or waiting for a core). A thread waiting for the GIL, a lock or a future
sleeps, so it does not count; a thread that a busy machine keeps off its core does. The
mean over a stage's samples of the Python threads runnable (the main thread and those
started by `threading`, as py-spy counts them, whose idle test is the same state; not
OpenBLAS' or Embree's own threads, which may spin while idle) is the cores the stage
would keep busy on an idle machine (2.0 = both of 2). Load still lowers it somewhat: a
thread that holds the GIL while the machine keeps it off its core makes the others wait.

    with Runnable() as sampler, stage_intervals(vpl_engine) as intervals:
        ... render ...
    sampler.per_stage(intervals)   # {stage: (mean runnable Python threads, samples)}
"""
import argparse
import contextlib
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

RATE = 200   # samples per second


def runnable_threads(pid):
    """The ids of the threads of process `pid` in state R now."""
    out = []
    for task in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{task}/stat", "rb") as f:
                stat = f.read()
        except OSError:   # the thread ended meanwhile
            continue
        # The state follows the command name, which is in parentheses and may hold spaces.
        if stat[stat.rindex(b")") + 2:stat.rindex(b")") + 3] == b"R":
            out.append(int(task))
    return out


_python_threads = {os.getpid()}   # native ids: the main thread's, and those started since (_track_threads)


def _track_threads():
    """Records the native id of every threading.Thread started from now on."""
    original = threading.Thread._bootstrap_inner
    if getattr(original, "tracked", False):
        return

    def bootstrap(self):
        _python_threads.add(threading.get_native_id())
        original(self)
    bootstrap.tracked = True
    threading.Thread._bootstrap_inner = bootstrap


class Runnable:
    """Samples this process' runnable threads in a subprocess between __enter__ and __exit__."""

    def __init__(self, rate=RATE, path=None):
        self.pid, self.rate = os.getpid(), rate
        self.path = Path(path or f"/tmp/runnable_{self.pid}_{time.monotonic_ns()}.bin")
        self.samples = np.zeros((0, 2))

    def __enter__(self):
        _track_threads()
        self.proc = subprocess.Popen([sys.executable, __file__, "--pid", str(self.pid), "--rate", str(self.rate),
                                      "--out", str(self.path)], stdin=subprocess.PIPE)
        while not self.path.exists():   # started
            time.sleep(0.01)
        return self

    def __exit__(self, *exc):
        self.proc.stdin.close()
        self.proc.wait()
        self.samples = np.fromfile(self.path, np.float64).reshape(-1, 2)
        self.path.unlink(missing_ok=True)

    def per_stage(self, intervals):
        """{stage: (mean runnable Python threads, samples)} over the (stage, start, end)
        time.monotonic() intervals."""
        t, tid = self.samples[:, 0], self.samples[:, 1].astype(np.int64)
        tick = tid == 0
        python = np.isin(tid, list(_python_threads))
        sums = {}
        for stage, start, end in intervals:
            inside = (t >= start) & (t < end)
            total, n = sums.get(stage, (0, 0))
            sums[stage] = (total + int(np.count_nonzero(inside & python)), n + int(np.count_nonzero(inside & tick)))
        return {stage: (total / n if n else float("nan"), n) for stage, (total, n) in sums.items()}


@contextlib.contextmanager
def stage_intervals(engine):
    """Records (stage, start, end) in time.monotonic() of every Render stage (the stages of
    report.seconds) that the vpl_engine package `engine` runs meanwhile."""
    from importlib import import_module
    render = import_module(engine.__name__ + ".pipeline").Render
    original = render.stage
    intervals = []

    @contextlib.contextmanager
    def timed(self, name):
        start = time.monotonic()
        try:
            with original(self, name):
                yield
        finally:
            intervals.append((name, start, time.monotonic()))
    render.stage = timed
    try:
        yield intervals
    finally:
        render.stage = original


def _sample(pid, rate, out):
    """The sampler process: per sample (monotonic time, 0), then (time, id) of each runnable
    thread, appended to `out` until stdin closes or the process ends."""
    import selectors
    period = 1.0 / rate
    with open(out, "wb") as f:
        selector = selectors.DefaultSelector()
        selector.register(sys.stdin, selectors.EVENT_READ)
        while True:
            now = time.monotonic()
            try:
                tids = runnable_threads(pid)
            except OSError:
                break
            np.array([[now, tid] for tid in [0] + tids], np.float64).tofile(f)
            if selector.select(period):   # stdin closed
                break


if __name__ == "__main__":
    parser = argparse.ArgumentParser()
    parser.add_argument("--pid", type=int, required=True)
    parser.add_argument("--rate", type=float, default=RATE)
    parser.add_argument("--out", required=True)
    args = parser.parse_args()
    _sample(args.pid, args.rate, args.out)
