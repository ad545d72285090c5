"""No yard crashes the planner (issue 37, item 0): yards of layouts unlike gen_site's (a wall
with gates, staggered bays, points beside equipment, several docks, unequal robots) at 5 cm and
10 cm, drawn by hypothesis; each plans, or is refused naming what is wrong. tools/fuzz_yards.py
runs many more."""

from __future__ import annotations

import random

from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mission.errors import ConfigError, PlanningError
from mission.planning.plan import plan_site
from mission.site.loading import load_site
from mission.site.yards import random_yard, write_yard
from tests.checks import check_trajectory


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1), resolution=st.sampled_from([0.05, 0.1]))
@example(seed=17, resolution=0.05)  # (a point the larger robots cannot reach on a blocked cell of their cost grid: the plan failed)
@example(seed=91, resolution=0.05)
def test_a_yard_of_another_layout_plans_or_is_refused_naming_what_is_wrong(tmp_path_factory, seed, resolution):
    spec = random_yard(random.Random(seed), resolution, max_points=12)
    path = write_yard(spec, tmp_path_factory.mktemp("yard"))
    ids = [p[0] for p in spec.points] + [f"r{k + 1}" for k in range(len(spec.robots))]
    try:
        site = load_site(path)
        plan = plan_site(site)
    except ConfigError as exc:  # (the site file and the point or robot it is about)
        assert str(path) in str(exc) and any(f"({i})" in str(exc) for i in ids), str(exc)
        return
    except PlanningError as exc:  # (the point or robot, and the leg)
        assert any(i in str(exc) for i in ids), str(exc)
        return
    visited = [p for rp in plan.robots for p in rp.point_ids]
    assert sorted(visited + [u.id for u in plan.limits.unserved]) == sorted(p[0] for p in spec.points)
    assert all(u.reason for u in plan.limits.unserved)
    for rp in plan.robots:
        assert (rp.timed.trajectory.x[0], rp.timed.trajectory.y[0]) == tuple(rp.robot.start[:2])
        if rp.point_ids:  # (a robot given no point stays where it is: one sample)
            check_trajectory(rp.timed, site.limits(rp.robot.id))
        else:
            assert rp.timed.duration_s == 0.0 and len(rp.timed.trajectory.t) == 1
