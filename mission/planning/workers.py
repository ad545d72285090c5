"""Worker processes, one per core, for the work that holds the GIL: timing routes with TOPP-RA
and drawing pictures with matplotlib (threads would take turns on them).

The workers come from a fork server (``multiprocessing``'s forkserver): a clean process started
once, with the planner's timing and the figures imported and warmed up once (``PRELOAD``),
from which each worker is forked. That is safe in a process that runs other threads (Zenoh's, in ``patrol
demo`` and the service), where forking the process itself is not. As with any start of
multiprocessing but fork, a script run by its path that plans or draws on two cores must keep
its work under ``if __name__ == "__main__":`` (the workers import it).

A job is (function, positional arguments, keyword arguments): a module-level function and plain,
picklable values, whose answer depends on them alone. ``run_all`` gives the answers in the jobs'
order, so they are the same on any number of cores. On one core, or if the workers cannot be
started or die, the jobs run here, one after the other.
"""

from __future__ import annotations

import sys
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from planner.parallel import cores, forget, once

PRELOAD = ["mission.views.warmup"]  # (TOPP-RA and matplotlib, imported and used once: mission/views/warmup.py)


def processes() -> ProcessPoolExecutor | None:
    """This process's workers (started on first use), or None on one core."""
    n = cores()
    return None if n < 2 else once("workers", lambda: _start(n))


def _server():
    import multiprocessing

    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(PRELOAD)
    return ctx


def _start(n: int) -> ProcessPoolExecutor:
    return ProcessPoolExecutor(max_workers=n, mp_context=_server(), initializer=_deaf_to_interrupts)


def _deaf_to_interrupts() -> None:
    """A worker leaves Ctrl-C to the process that started it, which stops them all (a Ctrl-C
    at the terminal reaches every process of the group: each worker waiting for a job printed
    a KeyboardInterrupt traceback as ``patrol demo --console`` ended)."""
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)


def warm() -> None:
    """Start the fork server now, so that it imports and warms up what the workers need while
    this process works (``patrol plan`` calls this once the request is read). Does not wait;
    if this process ends first, the server ends with it."""
    if cores() >= 2:
        from multiprocessing import forkserver

        _server()
        forkserver.ensure_running()


def run_all(jobs, worth: bool = True, share: bool = False) -> list:
    """Each job's answer, in order: on the workers when there are two jobs or more and
    ``worth`` (the caller's judgement that the work outweighs sending it), else here. With
    ``share``, when there are more jobs than workers, this process does the last job itself
    while the workers do the others (three robots on two workers: one worker would otherwise
    do two while the other waits); only for jobs whose modules this process has imported
    already. An error in a job is raised as it is."""
    return start_all(jobs, worth, share)()


def start_all(jobs, worth: bool = True, share: bool = False):
    """``run_all`` begun: the jobs are sent to the workers now, and the function returned waits
    for their answers (on one core it runs them when called; a job ``share`` keeps here is
    done when it is called, before it waits)."""
    jobs = list(jobs)
    pool = processes() if worth and len(jobs) >= 2 else None
    if pool is None:
        return lambda: [fn(*args, **kwargs) for fn, args, kwargs in jobs]
    kept = jobs[-1:] if share and len(jobs) > cores() else []
    sent = jobs[:len(jobs) - len(kept)]
    try:
        futures = [pool.submit(fn, *args, **kwargs) for fn, args, kwargs in sent]
    except BrokenProcessPool as exc:
        return _here_instead(pool, exc, jobs)

    def answers() -> list:
        mine = [fn(*args, **kwargs) for fn, args, kwargs in kept]
        try:
            return [f.result() for f in futures] + mine
        except BrokenProcessPool as exc:
            return _here_instead(pool, exc, sent)() + mine

    return answers


def _here_instead(pool, exc, jobs):
    print(f"worker processes stopped ({exc}); working here instead", file=sys.stderr)
    forget("workers", pool)
    pool.shutdown(wait=False, cancel_futures=True)
    return lambda: [fn(*args, **kwargs) for fn, args, kwargs in jobs]
