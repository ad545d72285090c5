"""mission.planning.legs, the ordering's cost model learnt from the route chain: on a real cluttered yard
(pillars every 3 m, two robots of unequal speed) the order's estimate is within 5 % of the timed
patrol (the rest-to-rest model alone is off by a third there), a timed leg is exactly what the
timeline gives that leg, the learnt plan is the same bit for bit in two processes, and a budgeted
guided search is reproducible."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from mission.site import sitegen
from mission.site.loading import load_site
from mission.planning.legs import Legs
from mission.planning.plan import plan_site, travel_matrices

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def yard(tmp_path_factory):
    folder = tmp_path_factory.mktemp("yard")
    sitegen.main([str(folder), "--clutter", "3", "--points", "12", "--robots", "2", "--speeds", "1.2,1.0", "--name", "yard"])
    return folder / "site.yaml"


def test_the_estimate_is_the_timed_patrol_within_5_percent_on_a_cluttered_yard(yard):
    site = load_site(yard)
    plan = plan_site(site)
    for rp in plan.robots:
        assert rp.order.sequence
        assert abs(rp.duration_s / rp.order.cost_s - 1.0) < 0.05, (rp.robot.id, rp.order.cost_s, rp.duration_s)
    # the rest-to-rest model alone (what the order used before) is far off on this yard
    base = travel_matrices(site, site.config.robots, site.config.inspection)
    for rp, T in zip(plan.robots, base):
        seq = [0, *(i + 1 for i in rp.order.sequence), 0]
        rest_to_rest = sum(T[i, j] for i, j in zip(seq[:-1], seq[1:]))
        assert rp.duration_s / rest_to_rest > 1.2


def test_a_timed_leg_is_what_the_timeline_gives_it(yard):
    site = load_site(yard)
    robot, points = site.config.robots[1], site.config.inspection
    legs = Legs(site, [robot], points, travel_matrices(site, [robot], points))
    plan = plan_site(site, robots=[robot.id], points=[points[0].id, points[1].id])
    rp = plan.robots[0]
    ids = [p.id for p in points]
    nodes = [0, *(ids.index(s) + 1 for s in rp.stop_ids[:-1]), 0]  # its start, the two points, home
    stops = rp.timed.stops
    departs = [0.0, *(st.depart_s for st in stops)]
    for k, (i, j) in enumerate(zip(nodes[:-1], nodes[1:])):
        assert legs.leg_s(0, i, j) == pytest.approx(departs[k + 1] - departs[k], rel=1e-6)  # (drive_s: TOPP-RA's time to 1e-6)
    # and the guesses for legs not timed keep their rest-to-rest ratio
    learnt = Legs(site, [robot], points, travel_matrices(site, [robot], points))
    learnt.learn([rp.order], [True])
    assert np.isfinite(learnt.matrices[0]).all() and (learnt.matrices[0] >= 0).all()
    untimed = ~learnt.timed[0]
    ratio = (learnt.matrices[0] - learnt.dwell)[untimed] / (learnt.base[0] - learnt.dwell)[untimed]
    assert np.allclose(ratio, ratio[0]) and ratio[0] > 1.0


def test_the_learnt_plan_is_the_same_in_two_processes(yard):
    code = "import sys; from mission.planning.plan import plan_mission; print(plan_mission(sys.argv[1]).to_json())"
    other = subprocess.run([sys.executable, "-c", code, str(yard)], capture_output=True, text=True, cwd=ROOT, check=True).stdout
    assert other == plan_site(load_site(yard)).to_json() + "\n" == plan_site(load_site(yard)).to_json() + "\n"


def test_a_budgeted_guided_search_is_reproducible(yard):
    site = load_site(yard)
    guided = replace(site, config=site.config.model_copy(update={
        "planner": site.config.planner.model_copy(update={"order_search": "guided", "order_solutions": 40})}))
    a, b = plan_site(guided), plan_site(guided)
    assert a.to_json() == b.to_json()
    assert all(rp.order.method.startswith("ortools-guided-40") for rp in a.robots)
