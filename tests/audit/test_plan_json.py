"""A mission's plan written into its record again after each route update: the robot plans
the update did not change are not encoded again (``Plan.to_json(known)``), and every plan the
record holds is still the text the plan encoded afresh gives, the update's among them."""

from __future__ import annotations

from dataclasses import replace

import pytest

from mission.audit.log import PLAN_TOPIC, MissionLog
from mission.planning.plan import plan_site
from mission.service.common import merged
from mission.site.loading import load_site
from tests.sites import traffic_site
from transport.record import read


@pytest.fixture(scope="module")
def plans(tmp_path_factory):
    """The corridor's two-robot plan, and the plan after an update of dog-2 alone (merged as
    the service merges a yielding update: dog-1's robot plan and the fleet report kept)."""
    site = load_site(traffic_site(tmp_path_factory.mktemp("corridor"), "corridor"))
    first = plan_site(site)
    update = plan_site(site, robots=["dog-2"], points=["W2"], mission_id=first.mission_id)
    return first, replace(merged(first, update), fleet=first.fleet)


def test_a_robot_plan_seen_before_is_not_encoded_again_and_the_text_is_the_same(plans):
    first, after = plans
    known: dict = {}
    assert first.to_json(known) == first.to_json()
    kept = known[id(first.robots[0])]
    assert after.to_json(known) == after.to_json()
    assert known[id(after.robots[0])] is kept  # (dog-1's: the same robot plan and fleet report, its JSON used again)
    assert set(known) == {id(rp) for rp in after.robots}  # (the robot plan dog-2 had before is let go)
    other = replace(after, fleet=None)  # (another fleet report: its robots' waits differ)
    assert other.to_json(known) == other.to_json()
    assert known[id(after.robots[0])] is not kept


def test_the_record_holds_each_plan_as_encoded_afresh(plans, tmp_path):
    first, after = plans
    mlog = MissionLog(tmp_path, first)
    mlog.plan_written(after)
    mlog.plan_written(after)
    mlog.close()
    (path,) = tmp_path.rglob("*.mcap")
    written = [data.decode("utf-8") for topic, _s, _t, data in read(path).messages if topic == PLAN_TOPIC]
    assert written == [first.to_json(), after.to_json(), after.to_json()]
