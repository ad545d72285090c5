"""Both cores, the same answers: the fleet search's steps started ahead on another thread, the
pictures drawn in worker processes, and the cost matrix computed once per pair all give
exactly what one core gives; stop ids are drawn only where they can be read."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from mission.planning.vrp import pyvrp_routes
from planner.parallel import cores
from tests.instances import matrices


def test_cores_follow_the_affinity_and_the_override(monkeypatch):
    import os

    monkeypatch.delenv("PATROL_CORES", raising=False)
    assert cores() == len(os.sched_getaffinity(0))
    monkeypatch.setenv("PATROL_CORES", "1")
    assert cores() == 1
    monkeypatch.setenv("PATROL_CORES", "3")
    assert cores() == 3
    monkeypatch.setenv("PATROL_CORES", "many")  # (not a number: the affinity)
    assert cores() == len(os.sched_getaffinity(0))


@pytest.mark.parametrize("seed", range(2))
def test_the_fleet_search_is_the_same_on_one_core_and_two(monkeypatch, seed):
    """Steps started ahead are the ones the search would take: the same split and order, and
    (from a known split, the route updates' case) the same again."""
    rng = np.random.default_rng(seed)
    Ts = matrices(rng, 40, speeds=(1.0, 1.2, 1.5), dwell=rng.random(40) * 5)
    answers = {}
    for n in ("1", "2"):
        monkeypatch.setenv("PATROL_CORES", n)
        first = pyvrp_routes(Ts, [True, True, False], iterations=60)
        again = pyvrp_routes(Ts, [True, True, False], iterations=60, initial=[o.sequence for o in first.orders])
        answers[n] = [(o.sequence, o.cost_s) for o in first.orders + again.orders]
    assert answers["1"] == answers["2"]


def test_pictures_drawn_by_workers_are_the_files_drawn_here(monkeypatch, tmp_path, demo_map):
    from mission.site.loading import load_site
    from mission.views.outputs import picture_jobs
    from mission.views.pictures import draw_all
    from mission.planning.plan import plan_site

    plan = plan_site(load_site(demo_map.parent / "site.yaml"))
    digests = {}
    for n in ("1", "2"):
        monkeypatch.setenv("PATROL_CORES", n)
        folder = tmp_path / n
        folder.mkdir()
        drawn = draw_all(picture_jobs(plan, folder))
        assert [name for name, _s in drawn] == ["plan.png", "timeline.png", *(f"speed-{rp.robot.id}.png" for rp in plan.robots)]
        assert all(s > 0 for _name, s in drawn)
        digests[n] = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(folder.iterdir())}
    assert digests["1"] == digests["2"] and len(digests["1"]) == 2 + len(plan.robots)


def test_an_error_in_a_drawing_is_raised_from_the_worker(monkeypatch, tmp_path):
    from mission.views.pictures import draw_all

    monkeypatch.setenv("PATROL_CORES", "2")
    with pytest.raises(AttributeError):  # (a timed route that is not one)
        draw_all([("a.png", "draw_speed_profile", (tmp_path / "a.png", None, None, "x"), {}),
                  ("b.png", "draw_speed_profile", (tmp_path / "b.png", None, None, "y"), {})])
    assert not list(tmp_path.iterdir())


def test_stop_ids_are_drawn_only_where_they_fit():
    """Far apart, every stop has its id; packed, the ids drawn never overlap each other, and
    some are left out."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from mission.views.figures import _stop_labels

    def labelled(xs, ys):
        fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
        ax.set_xlim(0, 100)
        ax.set_ylim(0, 100)
        n = _stop_labels(ax, [(f"P{i}", x, y) for i, (x, y) in enumerate(zip(xs, ys))])
        fig.canvas.draw()
        boxes = [t.get_window_extent() for t in ax.texts]
        plt.close(fig)
        return n, boxes

    n, boxes = labelled([10, 50, 90], [20, 60, 20])
    assert n == 3 == len(boxes)
    grid = np.mgrid[5:95:4, 5:95:4].reshape(2, -1)
    n, boxes = labelled(grid[0], grid[1])
    assert 0 < n < grid.shape[1] and n == len(boxes)
    for i, a in enumerate(boxes):
        for b in boxes[i + 1:]:
            assert not a.overlaps(b), (a, b)


def test_robots_timed_by_the_workers_give_the_same_plan(monkeypatch, demo_map):
    """The routes timed on the worker processes (forced on for the small demo site): the same
    plan JSON as timed here, and each profile's leg is the plan's own segment's leg (a rest
    re-times nothing it timed before)."""
    import mission.planning.plan as P
    from mission.site.loading import load_site

    site = load_site(demo_map.parent / "site.yaml")
    monkeypatch.setattr(P, "PARALLEL_LEGS", 0)
    out = {}
    for n in ("1", "2"):
        monkeypatch.setenv("PATROL_CORES", n)
        plan = P.plan_site(site)
        out[n] = plan.to_json()
        for rp in plan.robots:
            legs = {id(leg) for seg in rp.segments for leg in seg.route.legs}
            assert all(id(p.leg) in legs for p in rp.timed.profiles)
    assert out["1"] == out["2"]


def test_a_plan_refused_after_the_workers_were_started_ends_cleanly(demo_map, tmp_path):
    """``patrol plan`` starts the workers' server once the request is read: a plan refused
    right after (an unknown robot) exits 2 with its one-line error, no traceback of a worker,
    and leaves no server behind."""
    import os
    import subprocess
    import sys
    import time

    env = {**os.environ, "PATROL_CORES": "2"}
    done = subprocess.run([sys.executable, "-m", "mission.cli", "plan", str(demo_map.parent / "site.yaml"), "--robots", "NOPE",
                           "--out", str(tmp_path / "out")], capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 2 and "unknown robot 'NOPE'" in done.stderr and "Traceback" not in done.stderr, done.stderr
    assert not (tmp_path / "out").exists() or not any((tmp_path / "out").iterdir())
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _servers_of(done.args):
        time.sleep(0.2)
    assert not _servers_of(done.args)


def _servers_of(args) -> list:
    """Fork servers whose parent is gone (adopted by init) started from this checkout."""
    from pathlib import Path

    out = []
    for d in Path("/proc").iterdir():
        try:
            cmd = (d / "cmdline").read_bytes().decode(errors="replace")
            ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, ValueError, IndexError):
            continue
        if "multiprocessing.forkserver" in cmd and "mission.views.warmup" in cmd and ppid == 1:
            out.append(d.name)
    return out


def test_with_share_this_process_does_the_last_job_when_the_workers_are_fewer(monkeypatch):
    """Three jobs on two workers: the last is done here while they do the others, the
    answers still in the jobs' order; without ``share`` all go to the workers."""
    import os

    from mission.planning.workers import run_all

    monkeypatch.setenv("PATROL_CORES", "2")
    here = os.getpid()
    shared = run_all([(os.getpid, (), {})] * 3, share=True)
    assert shared[-1] == here and here not in shared[:-1]
    assert here not in run_all([(os.getpid, (), {})] * 3)
    assert here not in run_all([(os.getpid, (), {})] * 2, share=True)  # (no more jobs than workers: all sent)
    assert run_all([(pow, (k, 2), {}) for k in range(5)], share=True) == [0, 1, 4, 9, 16]
