"""Fuzzing every surface of issue 34 beside a patrol, and counting: ``fuzz_every``.

The site's service (with its SQLite state and MCAP records), its first two robots (simulated,
over Zenoh) and an MQTT bridge on a Mosquitto broker run on a loopback bus (the ``Stand`` of
``mission.sim.fuzz_stand``). A patrol of each robot first seeds what is stored (missions, a
finding: one point is told to read hot) and a blockage, and lends its messages as templates: the
second robot's real states (idle, driving, inspecting, done), its connection and its factsheet.
Then that robot stops, and each surface is sent ``n`` messages made from the templates by
``mission.sim.mutations.mutant`` (malformed, and plausible but wrong):

- the second robot's ``state``, ``connection`` and ``factsheet`` on Zenoh, then the same on MQTT
  through the bridge (``mission.sim.fuzz_service.fuzz_topic``);
- the control room's fleet status: hostile sites answering ``patrol/{site}/fleet`` and holding
  liveliness tokens, asked by ``mission.sites.adapter.ask_fleet`` beside the real site
  (``mission.sim.fuzz_fleet``);
- the alarms queryable (list, ack, reject) and the blockages queryable (add, clear, list)
  (``mission.sim.fuzz_service.fuzz_queryable``).

All along the first robot drives short patrols, and every ``n // PROBES`` messages the service is
probed: a mission request and an alarms list must each be answered within ``PROBE_S`` (both of
``mission.sim.fuzz_stand``).
Afterwards the second robot comes back and a patrol of both must run to its end, and what was
stored before must still be there and readable, in the state file and in a service started again
on it (``kept``). ``Watch`` counts every traceback logged and every exception that ended a
thread: a crash anywhere shows there. ``fuzz_every`` tallies it all, surface by surface.
``mission.sim.fuzz_files.fuzz_site_files`` loads hostile variants of a site file (no service).
``tools/fuzz_link.py --every-surface`` runs both and prints the table; ``tests/whole/test_fuzz.py``
runs a bounded one.
"""

from __future__ import annotations

from collections import Counter

from mission.sim.fuzz_fleet import fuzz_fleet
from mission.sim.fuzz_service import fuzz_queryable, fuzz_topic
from mission.sim.fuzz_stand import MODELS, Stand, Watch, stored


def kept(site, records, before: dict) -> str:
    """Is what was stored ``before`` still in the state file, readable, and does a service
    started again on it list it? '' if so, else what is missing."""
    from mission.service import MissionService
    from mission.service.store import open_state
    from transport.loopback import Bus

    name = site.config.site
    state = open_state(records)
    try:
        now = stored(state, name)
        [m.to_dict() for m in state.missions(site=name)]  # (readable whole)
    finally:
        state.close()
    lost = [f"mission {m}" for m, status in before["missions"].items() if now["missions"].get(m) != status]
    lost += [f"finding F{f}" for f in before["findings"] - now["findings"]]
    lost += [f"blockage {b}" for b, poly in before["blockages"].items() if now["blockages"].get(b) != poly]
    with Bus() as bus:
        svc = MissionService(site, bus.service_session, records_dir=records)
        try:
            listed = {b["id"] for b in svc.blockages.listing()}
            known = {int(f["id"][1:]) for f in svc.alarms.handle(b"{}")["findings"]} | {f["id"] for f in svc.state.findings(name)}
        finally:
            svc.close()
    lost += [f"blockage {b} (restarted)" for b in before["blockages"] if b not in listed]
    lost += [f"finding F{f} (restarted)" for f in before["findings"] if f not in known]
    return ", ".join(lost)


def fuzz_every(site, broker: str, records, n: int = 10_000, seed: int = 1, speed: float = 20.0, heavy: bool = True,
               fleet_sites: int = 8, after_points: int = 4, log=print, ask_s: float = 2.0) -> dict:
    """Every service surface of the module docstring, ``n`` messages each; returns surface ->
    Counter of outcomes, with the probes, failures, tracebacks, the patrol afterwards (of both
    robots, ``after_points`` points) and what stayed stored. ``records``: an empty folder for
    the service's state and records."""
    import random

    rng = random.Random(seed)
    report: dict = {}
    with Watch(log) as watch:
        stand = Stand(site, broker, records, speed, log)
        try:
            stand.seed()
            log(f"seeded: {len(stand.stored['missions'])} missions, {len(stand.stored['findings'])} findings, "
                f"{len(stand.stored['blockages'])} blockages; templates: {len(stand.templates['state'])} states")
            stand.engage()
            for over in ("zenoh", "mqtt"):
                for topic in MODELS:
                    probes0 = stand.probes.copy()
                    report[f"{topic} ({over})"] = fuzz_topic(stand, topic, over, n, rng, heavy) + _probed(stand, probes0)
                    stand.tidy()
            probes0 = stand.probes.copy()
            report["fleet status (control room)"] = fuzz_fleet(stand, n, rng, fleet_sites, heavy, ask_s) + _probed(stand, probes0)
            for name in ("alarms", "blockages"):
                probes0 = stand.probes.copy()
                report[f"{name} queryable"] = fuzz_queryable(stand, name, n, rng, heavy) + _probed(stand, probes0)
            report["patrols beside"] = Counter(stand.patrols)
            engaged, after = stand.afterwards(after_points)
            report["the fuzzed robot's mission"] = Counter({engaged: 1})
            report["patrol afterwards"] = Counter({after: 1})
            report["failures"] = Counter({"service": stand.service.counts["failures"], "bridge": stand.bridge.counts["failed"],
                                          "robot": sum(nd.failures for nd in stand.nodes.values())})
            report["probes"] = Counter({**stand.probes, f"worst {stand.worst_probe_s:.2f} s": 1})
        finally:
            stand.close()
        missing = kept(site, records, stand.stored)
        report["stored before, after"] = Counter({"all kept and readable, also after a restart" if not missing else f"LOST: {missing}": 1})
    report["tracebacks logged"] = Counter({str(watch.count): 1, **{t: 1 for t in watch.first}})
    return report


def _probed(stand, before: Counter) -> Counter:
    done = stand.probes - before
    return Counter({f"probes {k}": v for k, v in done.items()})
