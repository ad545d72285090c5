"""Pictures drawn side by side, one process per core.

matplotlib holds the GIL while it lays out text and renders, so threads would take turns: the
pictures of a plan are drawn in worker processes instead. The workers come from a fork server
(``multiprocessing``'s forkserver): a clean process started once, with matplotlib imported
once, from which each worker is forked. That is safe in a process that runs other threads
(Zenoh's, in ``patrol demo`` and the service), where forking the process itself is not. As
with any multiprocessing start but fork, a script run by its path that draws must keep its
work under ``if __name__ == "__main__":`` (the workers import it).

A job is (file name, function, positional arguments, keyword arguments) with a module-level
drawing function of ``mission.figures`` and plain, picklable values. On one core, or if the
workers cannot be started, the jobs are drawn here, one after the other: the same files.
"""

from __future__ import annotations

import sys
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from planner.parallel import cores, forget, once


def _draw(fn, args, kwargs) -> float:
    t = time.perf_counter()
    fn(*args, **kwargs)
    return time.perf_counter() - t


def _ready() -> None:
    """A worker's first job: draw a little text, so that the fonts are loaded before the first
    picture."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(1, 1), dpi=50)
    fig.text(0.1, 0.5, "0 P1", fontsize=6, fontweight="bold")
    fig.text(0.1, 0.2, "P1.1-CB", fontsize=6)
    FigureCanvasAgg(fig).draw()


def workers() -> ProcessPoolExecutor | None:
    """The drawing processes of this process (started on first use), or None on one core."""
    n = cores()
    return None if n < 2 else once("drawing", lambda: _start(n))


def _start(n: int) -> ProcessPoolExecutor:
    import multiprocessing

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["mission.figures"])
    return ProcessPoolExecutor(max_workers=n, mp_context=ctx)


def warm() -> None:
    """Start the drawing processes now, so that matplotlib is imported while the plan is made
    (``patrol plan`` calls this first). Does not wait."""
    pool = workers()
    if pool is not None:
        for _ in range(cores()):
            pool.submit(_ready)


def draw_all(jobs) -> list[tuple[str, float]]:
    """Draw every job; returns (file name, seconds it took to draw) in the jobs' order. An
    error in a drawing is raised as it is; if the workers die, the jobs are drawn here."""
    pool = workers() if len(jobs) > 1 else None
    if pool is not None:
        try:
            futures = [pool.submit(_draw, fn, args, kwargs) for _name, fn, args, kwargs in jobs]
            return [(name, f.result()) for (name, *_rest), f in zip(jobs, futures)]
        except BrokenProcessPool as exc:
            print(f"drawing processes stopped ({exc}); drawing here instead", file=sys.stderr)
            forget("drawing", pool)
            pool.shutdown(wait=False, cancel_futures=True)
    return [(name, _draw(fn, args, kwargs)) for name, fn, args, kwargs in jobs]
