"""Auditing a mission record: is it whole, untouched, reproducible, and what did the robots do?

Checks, each a line of the report, any failure making the audit fail:
1. the file is a complete MCAP file and every CRC holds;
2. the stored SHA-256 digest matches the messages (nothing edited, added or removed);
3. the plan re-computed from the recorded inputs (site file and map attached to the record, the
   recorded request) is identical to the recorded first plan, byte for byte;
and then, per robot: which stops were reached and when, against the planned ETA (time since
the dispatch), the largest distance of a reported position from the planned trajectory, and
for a robot whose part the operator cancelled, where it stopped. The robots' behaviour is a
check too (4, "robots followed their plans"): a state more than ``DEVIATION_M`` off every
route planned for its robot (the first plan and each update), or a robot the record says
finished whose planned stops were not all reached, fails it, naming the robot and the time. A
record keeps the robots' reports as ``mission.audit.sampling`` says (every state that changed
something, every position off the plan, a pose every few seconds of the robot's time): these
checks are judged on what it kept, and the report says which sampling that was. A
state the service refused is kept apart in the record (``patrol/refused``) and does not count
against the robot. The readings are a check too (5, "readings graded as recorded"): each
reading recorded (``patrol/readings``) must be what its robot's state carried for that
inspection, and its grade what the rules give (``mission.results.grading``) for the point's
measure in the recorded site file, with the inputs the grade names (the group's readings, the
ambient, the baseline).
"""

from __future__ import annotations

import json
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from mission.site.loading import load_site
from mission.site.models import Site
from mission.planning.plan import plan_request, software_version
from mission.audit.log import EVENTS_TOPIC, PLAN_TOPIC, READINGS_TOPIC, SAMPLING_KEY
from mission.audit.sampling import FULL, deviations
from mission.site.nodes import order_of
from mission.results.audit import regraded
from mission.vda.reports import acked, passed_through
from planner import ConfigError, PlanningError
from transport.errors import TransportError
from transport.keys import parse_robot_key
from transport.messages import TIME_FACTOR_INFO
from transport.record import check_digest, check_signature, read


@dataclass
class StopReport:
    id: str
    planned_eta_s: float
    reached_s: float | None  # None: not reached in the record


@dataclass
class RobotReport:
    robot: str
    stops: list[StopReport] = field(default_factory=list)
    max_deviation_m: float = 0.0
    states: int = 0
    time_factor: float = 1.0  # a simulated robot's: reached times are in the robot's time (wall time x this)
    cancelled: str = ""  # its part was cancelled by the operator: where it stopped


@dataclass
class AuditReport:
    path: str
    ok: bool = True
    checks: list[tuple[str, bool, str]] = field(default_factory=list)  # (name, passed, detail)
    mission_id: str = ""
    robots: list[RobotReport] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # checks this version cannot make (they count as passed; --strict fails them)
    operators: list[str] = field(default_factory=list)  # what people did to the mission, who and when (its "operator" events)
    sampling: str = ""  # what of the robots' reports the record kept, so what the robots' checks were judged on

    def check(self, name: str, passed: bool, detail: str = "") -> None:
        self.checks.append((name, passed, detail))
        self.ok = self.ok and passed

    def skip(self, name: str, detail: str) -> None:
        """A check this version cannot make (a record of an earlier version to re-plan)."""
        self.checks.append((name, True, detail))
        self.skipped.append(name)

    def to_dict(self) -> dict:
        return {
            "path": self.path,
            "ok": self.ok,
            "mission_id": self.mission_id,
            "checks": [{"check": n, "passed": p, "detail": d, "skipped": n in self.skipped} for n, p, d in self.checks],
            "robots": [asdict(r) for r in self.robots],
            "operators": list(self.operators),
            "sampling": self.sampling,
        }


def replan_elsewhere(recorded: str, this: str) -> str:
    """Why the re-plan check is skipped for a record of another version, and how to make it."""
    return (f"recorded with version {recorded}, this is {this}: re-plan it with {recorded}, installed beside "
            f"this one: git worktree add ../patrol-{recorded} v{recorded} && python3 -m venv ../patrol-{recorded}/.venv && "
            f"../patrol-{recorded}/.venv/bin/pip install -e ../patrol-{recorded} && ../patrol-{recorded}/.venv/bin/patrol audit FILE")


def recorded_site(contents, inputs: dict, folder) -> Site:
    """The site as the record's inputs hold it, its files laid out in ``folder`` as they were."""
    root = Path(folder).resolve()
    for name, data in contents.attachments.items():
        target = (root / name).resolve()
        if root not in target.parents:
            raise TransportError(f"attachment {name!r} would be written outside the audit folder")
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_bytes(data)
    return load_site(root / inputs["site_file"])


def _replan(contents, inputs: dict) -> tuple[str, Site]:
    """The plan JSON re-computed from the record's own inputs, laid out as they were, and the site."""
    with tempfile.TemporaryDirectory() as tmp:
        site = recorded_site(contents, inputs, tmp)
        return plan_request(site, json.loads(inputs["request"])).to_json(), site


DEVIATION_M = 1.0  # a reported position further than this from every route planned for the robot is not its plan


def _plans(contents) -> list[dict]:
    """Every plan the record holds (the first, then each update's merged plan), decoded."""
    out = []
    for topic, _s, _t, data in contents.messages:
        if topic == PLAN_TOPIC:
            try:
                out.append(json.loads(data))
            except ValueError:
                pass
    return out


def _first_plan(contents) -> str:
    for topic, _s, _t, data in contents.messages:
        if topic == PLAN_TOPIC:
            return data.decode("utf-8")
    raise TransportError("the record holds no plan")


def max_deviation(traj: dict, xs, ys) -> float:
    """Largest distance (m) of the points (xs, ys) from the planned trajectory's polyline: the
    nearest sample by KD-tree, then the exact distance to the two segments beside it."""
    d = deviations(traj, xs, ys)
    return float(d.max()) if len(d) else 0.0


def time_factor(state: dict, default: float) -> float:
    """The time factor a simulated robot reports in its state's ``information``."""
    for info in state.get("information") or ():
        if isinstance(info, dict) and info.get("infoType") == TIME_FACTOR_INFO:
            try:
                value = float(info.get("infoDescription", ""))
            except ValueError:
                return default
            return value if np.isfinite(value) and value > 0 else default
    return default


def audit(path, trusted_key: bytes | None = None, accept_loss: bool = False) -> AuditReport:
    """Audit one record (see the module docstring). Never raises: whatever is wrong with the
    file is a failed check with its reason. ``trusted_key``: the raw Ed25519 public key that
    must have signed it; ``accept_loss``: a recovered record that lost its cut-short tail may
    pass (the loss is stated either way)."""
    report = AuditReport(str(path))
    try:
        _audit(path, report, trusted_key, accept_loss)
    except Exception as exc:  # a check that broke on damage nobody foresaw is a failed check, not a crash
        report.check("record readable", False, f"{type(exc).__name__}: {exc}")
    return report


def _audit(path, report: AuditReport, trusted_key, accept_loss: bool) -> None:
    try:
        contents = read(path)
    except TransportError as exc:
        report.check("complete MCAP, CRCs valid", False, str(exc))
        return
    report.check("complete MCAP, CRCs valid", True, f"{len(contents.messages)} messages")
    try:
        check_digest(path, contents)
        report.check("SHA-256 digest of messages, attachments, metadata", True, contents.metadata["digest"]["sha256"])
    except TransportError as exc:
        report.check("SHA-256 digest of messages, attachments, metadata", False, str(exc))
    try:
        report.check("signature", True, check_signature(contents, trusted_key))
    except TransportError as exc:
        report.check("signature", False, str(exc))
    digest = contents.metadata.get("digest", {})
    if digest.get("recovered") == "true":
        lost, numbered = int(digest.get("lost_bytes", "0")), int(digest.get("messages_numbered", digest.get("messages", "0")))
        kept = int(digest.get("messages", "0"))
        whole = lost == 0 and numbered == kept
        detail = (f"recovered from a cut-short file: {kept} messages kept" + (f", {numbered - kept} of the first {numbered} missing" if numbered > kept else "")
                  + (f", the last {lost} of {digest.get('source_bytes', '?')} bytes lost (what they held is unknown)" if lost else ""))
        report.check("nothing lost in recovery", whole or accept_loss, detail + ("" if whole or not accept_loss else "; loss accepted"))
    inputs = contents.metadata.get("inputs")
    if inputs is None:
        report.check("recorded inputs", False, "no 'inputs' metadata")
        return
    report.mission_id = inputs.get("mission_id", "")
    report.operators = operator_events(contents)
    report.sampling = sampling_of(contents)
    site = None
    try:
        recorded = _first_plan(contents)
        version = inputs.get("version")
        if version == software_version():
            again, site = _replan(contents, inputs)
            same = again == recorded
            report.check("plan re-computed from the inputs", same, "identical" if same else "the re-computed plan differs from the recorded one")
        else:
            if version:
                report.skip("plan re-computed from the inputs", replan_elsewhere(version, software_version()))
            else:  # (every version writes its own: a record without one is not as written)
                report.check("plan re-computed from the inputs", False, f"the record names no version (this is {software_version()})")
            with tempfile.TemporaryDirectory() as tmp:
                site = recorded_site(contents, inputs, tmp)
    except (TransportError, ConfigError, PlanningError, KeyError, ValueError) as exc:
        report.check("plan re-computed from the inputs", False, f"{type(exc).__name__}: {exc}")
        return
    robots, faults = robot_reports(contents, json.loads(recorded))
    report.robots += robots
    if site is not None:
        wrong = regraded(contents, {p.id: p.measure for p in site.config.inspection})
        n = sum(1 for topic, *_r in contents.messages if topic == READINGS_TOPIC)
        report.check("readings graded as recorded", not wrong, "; ".join(wrong[:5]) + (f" (+{len(wrong) - 5} more)" if len(wrong) > 5 else "")
                     if wrong else f"{n} readings, each as its robot's state carried it, each grade as the rules give")
    report.check("robots followed their plans", not faults, "; ".join(faults[:5]) + (f" (+{len(faults) - 5} more)" if len(faults) > 5 else "")
                 if faults else f"every state within {DEVIATION_M:g} m of a route planned for its robot; every robot finished reached its stops"
                 f" (judged on {report.sampling})")


def sampling_of(contents) -> str:
    """What the record kept of the robots' reports: its ``sampling`` metadata said in words
    (a record of an earlier version kept them all)."""
    meta = contents.metadata.get(SAMPLING_KEY)
    if not meta:
        return FULL
    counts = "; ".join(f"{k.removeprefix('robot:')} {v}" for k, v in sorted(meta.items()) if k.startswith("robot:"))
    return f"{meta.get('rule', 'a sampling the record does not describe')}" + (f" ({counts})" if counts else "")


def operator_events(contents) -> list[str]:
    """What people did to the mission (its ``operator`` events), each ``<UTC time> <text>``, in order."""
    from datetime import datetime, timezone

    out = []
    for topic, _s, t, data in contents.messages:
        if topic == EVENTS_TOPIC:
            e = json.loads(data)
            if e.get("kind") == "operator":
                out.append(f"{datetime.fromtimestamp(t / 1e9, tz=timezone.utc).isoformat(timespec='seconds')} {e.get('text', '')}")
    return out


def robot_reports(contents, plan: dict) -> tuple[list[RobotReport], list[str]]:
    """Per robot of the record's first ``plan`` (its JSON, decoded): the stops it reached and
    when, how far it strayed, where a cancel stopped it; and the faults of what the robots did
    (``_behaviour``). A stop counts as reached by the rule the service follows
    (``mission.vda.reports``): from a state of the robot's own order, once it had the node released."""
    events = [{**json.loads(d), "_t": t} for topic, _s, t, d in contents.messages if topic == EVENTS_TOPIC]  # (with their log time)
    dispatch_t: dict = {}
    states: dict = {}  # robot -> [(log time, state)]
    released: dict = {}  # (robot, orderId, orderUpdateId) -> (the last sequenceId the order sent released, its actions' ids, its nodes)
    for topic, _s, t, data in contents.messages:
        robot_topic = parse_robot_key(topic)
        if robot_topic is not None and robot_topic[2] == "order":
            dispatch_t.setdefault(robot_topic[1], t)
            try:
                order = json.loads(data)
                released[(robot_topic[1], order["orderId"], order["orderUpdateId"])] = (
                    max(n["sequenceId"] for n in order["nodes"] if n.get("released", True)),
                    {a["actionId"] for n in order["nodes"] for a in n.get("actions") or ()},
                    {n["sequenceId"]: n["nodeId"] for n in order["nodes"]})
            except (ValueError, KeyError, TypeError):
                pass
        elif robot_topic is not None and robot_topic[2] in ("state", "visualization"):
            states.setdefault(robot_topic[1], []).append((t, json.loads(data) | {"_pose_only": robot_topic[2] == "visualization"}))
    plans = _plans(contents)
    out, faults = [], []
    for rp in plan["robots"]:
        robot = RobotReport(rp["robot"])
        t0 = dispatch_t.get(rp["robot"])
        ours = {order_of(plan["mission_id"], rp["robot"]), plan["mission_id"]}  # (records of 0.2 and before: every robot's orderId was the mission's)
        mine = {(o, u): seq for (r, o, u), seq in released.items() if r == rp["robot"]}
        reached, xs, ys, ts = _followed(robot, states.get(rp["robot"], ()), ours, t0, mine)
        robot.cancelled = next((e.get("text", "") for e in events if e.get("kind") == "cancelled" and e.get("robot") == rp["robot"]), "")
        robot.max_deviation_m = max_deviation(rp["trajectory"], xs, ys)
        for k, stop in enumerate(rp["stops"]):
            when = reached.get((stop["id"], stop.get("seq", 2 * (k + 1))))  # (records before 0.3.0: stops were every node)
            robot.stops.append(StopReport(stop["id"], stop["eta_s"], when))
        out.append(robot)
        faults += _behaviour(rp["robot"], plans, events, reached, xs, ys, ts, t0)
    return out, faults


def robot_faults(contents) -> list[str]:
    """The faults of what the robots did in a record's messages (``robot_reports`` on its first plan)."""
    plans = _plans(contents)
    return robot_reports(contents, plans[0])[1] if plans else ["the record holds no plan"]


def _followed(robot: RobotReport, states, ours: set, t0, sent: dict) -> tuple[dict, list, list, list]:
    """What a robot's ``states`` ((log time, state) of its key) of its orders ``ours`` show: the
    nodes reached ((id, sequenceId) -> robot seconds after ``t0``, also those passed between two
    states, as the service counts them; ``sent``: (orderId, orderUpdateId) -> the last
    sequenceId it released, its actions' ids and its nodes) and the positions reported."""
    reached: dict[tuple[str, int], float] = {}
    xs, ys, ts = [], [], []
    ours_now = False  # the robot's last state was of one of its orders ``ours`` (a position report alone names no order)
    released = -1  # the highest sequenceId it had released as its reports show (mission.vda.reports.acked): what it never had, it never passed
    cache: dict = {}
    for t, st in states:
        if st.get("_pose_only"):
            pos = st.get("agvPosition")
            if ours_now and isinstance(pos, dict):
                xs.append(pos["x"])
                ys.append(pos["y"])
                ts.append(t)
            continue
        robot.states += 1
        robot.time_factor = time_factor(st, robot.time_factor)
        ours_now = st.get("orderId") in ours
        if not ours_now:
            continue
        pos = st.get("agvPosition")
        if pos is not None:
            xs.append(pos["x"])
            ys.append(pos["y"])
            ts.append(t)
        nodes = tuple((n["sequenceId"], n.get("released", True)) for n in st.get("nodeStates") or ())
        echoed = st.get("orderUpdateId")
        through, actions, _nodes = sent.get((st["orderId"], echoed), (-1, set(), {}))
        done = {a.get("actionId") for a in st.get("actionStates") or () if isinstance(a, dict) and a.get("actionStatus") in ("FINISHED", "FAILED")}
        released = acked(nodes, released, through, done=not nodes and actions <= done)
        known = _known_nodes(sent, st["orderId"], echoed, cache)
        last = (st["lastNodeId"], st["lastNodeSequenceId"])
        if t0 is None or known.get(last[1], last[0]) != last[0]:
            continue
        limit = passed_through(last[1], nodes, released)
        for seq, node in sorted(known.items()):
            if seq <= min(limit, last[1]) and (node, seq) not in reached:
                reached[(node, seq)] = (t - t0) / 1e9 * robot.time_factor
        if last not in reached and limit >= last[1]:
            reached[last] = (t - t0) / 1e9 * robot.time_factor
    return reached, xs, ys, ts


def _known_nodes(sent: dict, order_id: str, echoed, cache: dict) -> dict:
    """SequenceId -> node id of an order as the updates sent up to ``echoed`` gave them (an
    update renumbers the nodes after its stitching node)."""
    if (order_id, echoed) not in cache:
        known: dict = {}
        for (o, u), (_r, _a, nodes) in sorted(sent.items(), key=lambda kv: kv[0][1]):
            if o == order_id and isinstance(echoed, int) and u <= echoed:
                known.update(nodes)
        cache[(order_id, echoed)] = known
    return cache[(order_id, echoed)]


def _behaviour(robot: str, plans: list[dict], events: list[dict], reached: dict, xs, ys, ts, t0) -> list[str]:
    """What a robot did that its plans do not account for: positions off every route planned
    for it (the first, off by the most, with its time after the dispatch), and stops not reached
    though the record says it finished."""
    out = []
    routes = [r for p in plans for r in p.get("robots", ()) if r.get("robot") == robot]
    if xs and routes:
        off = np.min([deviations(r["trajectory"], xs, ys) for r in routes], axis=0)
        worst = int(np.argmax(off))
        if off[worst] > DEVIATION_M:
            when = f"{(ts[worst] - t0) / 1e9:.1f} s after the dispatch" if t0 is not None else "in the record"
            out.append(f"{robot} reported ({xs[worst]:.2f}, {ys[worst]:.2f}), {off[worst]:.2f} m off its planned routes, {when}")
    finished = [e for e in events if e.get("kind") == "finished" and e.get("robot") == robot]
    if finished and routes:
        last = routes[-1]
        seen = {node for node, _seq in reached}
        missing = [s["id"] for s in last["stops"] if ":via-" not in s["id"] and s["id"] not in seen]
        if missing:
            when = f" {(finished[0]['_t'] - t0) / 1e9:.1f} s after the dispatch" if t0 is not None else ""
            out.append(f"{robot} is marked finished{when} with stops not reached: {', '.join(missing[:8])}")
    return out
