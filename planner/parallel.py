"""How many cores the planner may use, and the threads it runs work on.

The compiled kernels (numba ``prange``, PyVRP's search) release the GIL, so threads are enough
to put both cores to work on them; the results never depend on how many there are (each piece
of work is a pure function of its inputs, and they are put back in their own order).
"""

from __future__ import annotations

import os
import threading
from concurrent.futures import ThreadPoolExecutor

_lock = threading.Lock()
_made: dict = {}


def cores() -> int:
    """The CPUs this process may run on (its affinity: ``taskset -c 0`` makes it 1), or
    ``PATROL_CORES`` when set to a whole number of at least 1."""
    wanted = os.environ.get("PATROL_CORES", "").strip()
    if wanted:
        try:
            return max(1, int(wanted))
        except ValueError:
            pass
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # (not Linux)
        return max(1, os.cpu_count() or 1)


def once(key: str, make):
    """The one object ``make()`` gives for ``key`` in this process: made on the first call
    (under a lock), the same one after."""
    with _lock:
        if key not in _made:
            _made[key] = make()
        return _made[key]


def forget(key: str, obj) -> None:
    """Make ``key``'s object again on the next ``once`` (if it is still ``obj``)."""
    with _lock:
        if _made.get(key) is obj:
            del _made[key]


def threads() -> ThreadPoolExecutor | None:
    """A pool of one thread per core, shared by the whole process; None on one core (the work
    is then done in the caller, one piece after another)."""
    n = cores()
    return None if n < 2 else once("threads", lambda: ThreadPoolExecutor(max_workers=n, thread_name_prefix="patrol-plan"))
