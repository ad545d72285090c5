"""The service's side of the console (``mission.console.endpoint``), asked directly: what it
keeps of the reports and audits it built stays bounded in a service that runs for months."""

from __future__ import annotations

import json

from mission.console import endpoint as ep_module
from mission.console.endpoint import ConsoleEndpoint
from mission.site.loading import load_site
from tests.running import ask_when_up, serving, wait_for
from tests.sites import make_site


def _ask(endpoint, **req):
    return endpoint.answer(json.dumps(req).encode())


def test_only_the_reports_and_audits_asked_last_are_kept_and_one_asked_again_is_the_same(tmp_path, monkeypatch):
    monkeypatch.setattr(ep_module, "REPORTS_KEPT", 1)
    monkeypatch.setattr(ep_module, "AUDITS_KEPT", 1)
    site = load_site(make_site(tmp_path / "site", width=40.0, height=30.0, points=2, robots=1, measures=True))
    with serving(site, records_dir=tmp_path / "missions") as (bus, service, _robots, _extra):
        endpoint = ConsoleEndpoint(service)
        try:
            ids = []
            for _ in range(2):
                mid = ask_when_up(bus.open(), site.config.site, {})["mission_id"]
                assert service.wait_finished(mid, 120)
                wait_for(lambda mid=mid: mid not in service.recorder.logs, 30, f"the record of {mid} closed")
                ids.append(mid)
            first, second = ids
            csv = _ask(endpoint, what="report", mission=first, file="results.csv")
            rows = csv.decode().splitlines()
            assert rows[0].startswith("point,name,kind,value") and sorted(r.split(",")[0] for r in rows[1:]) == sorted(p.id for p in site.config.inspection)
            assert _ask(endpoint, what="audit", mission=first)["ok"]
            assert list(endpoint.built) == [first] and [p.name for p in endpoint.reports_dir.iterdir()] == [first]
            _ask(endpoint, what="report", mission=second, file="results.csv")
            assert _ask(endpoint, what="audit", mission=second)["ok"]
            # the first one's report left the disk too, not only the table
            assert list(endpoint.built) == [second] and [p.name for p in endpoint.reports_dir.iterdir()] == [second]
            assert list(endpoint.audits) == [second]
            # asked again, it is built again, the same file
            assert _ask(endpoint, what="report", mission=first, file="results.csv") == csv
            assert list(endpoint.built) == [first] and [p.name for p in endpoint.reports_dir.iterdir()] == [first]
            assert _ask(endpoint, what="audit", mission=first)["ok"] and list(endpoint.audits) == [first]
        finally:
            endpoint.close()
