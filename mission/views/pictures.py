"""A plan's pictures, drawn side by side on the worker processes (``mission.planning.workers``):
matplotlib holds the GIL while it lays out text and renders, so threads would take turns.

A job is (file name, the name of a drawing function of ``mission.views.figures``, positional
arguments, keyword arguments) with plain, picklable values: the function is looked up where the
job runs, so a process that only sends pictures never imports matplotlib. On one core they are
drawn here, one after the other: the same files.
"""

from __future__ import annotations

import time

from mission.planning.workers import start_all


def _draw(name: str, args, kwargs) -> float:
    from mission.views import figures

    t = time.perf_counter()
    getattr(figures, name)(*args, **kwargs)
    return time.perf_counter() - t


def draw_all(jobs) -> list[tuple[str, float]]:
    """Draw every job; returns (file name, seconds it took to draw) in the jobs' order. An
    error in a drawing is raised as it is."""
    return start_drawing(jobs)()


def start_drawing(jobs):
    """``draw_all`` begun: the function returned waits for the pictures (see
    ``mission.planning.workers.start_all``)."""
    waiting = start_all([(_draw, (fn, args, kwargs), {}) for _name, fn, args, kwargs in jobs])
    return lambda: [(name, s) for (name, *_rest), s in zip(jobs, waiting())]
