"""A query's error reply, whatever it holds, is said as the service's reason: the ``error`` of
our JSON, or the text as it came (a peer's plain words, nothing at all), never a decoding crash."""

from __future__ import annotations

import json

import pytest

from mission.service.client import ask
from planner import PlanningError
from transport.loopback import Bus


@pytest.mark.parametrize("payload, said", [
    (json.dumps({"error": "mission request: unknown robot 'dog-9'"}), "mission request: unknown robot 'dog-9'"),
    ("busy: try later", "busy: try later"),
    ("", "refused, with no reason given"),
    (json.dumps(["not", "an", "object"]), '["not", "an", "object"]'),
])
def test_an_error_reply_is_said_as_it_came_not_a_json_error(payload, said):
    with Bus() as bus:
        key = "patrol/test-site/missions"
        answering = bus.service_session.declare_queryable(key, lambda q: q.reply_err(payload))
        client = bus.open()
        try:
            with pytest.raises(PlanningError) as refused:
                ask(client, key, "test-site", {"points": "all"}, timeout=30.0)
        finally:
            answering.undeclare()
        assert str(refused.value) == f"the service refused the request: {said}"
