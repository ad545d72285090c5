"""The mission service's pure core: what the service believes and decides, without sockets, files or clocks.

``ServiceCore`` holds each robot's progress (``mission.vda.reports.RobotProgress``), the running
plans and the missions' ends. Events come in as values (a decoded VDA 5050 ``State`` with its
connection and the service's time, a liveliness change, the grace period of a silent robot
running out, a refusal handled, a plan dispatched) and decisions go out as values (the frozen
dataclasses of ``mission.service.decisions``): record this message, save this robot's progress,
clear its cached order, start or stop a grace timer, hand these points to these robots, the
mission is over. Its parts hold one concern each: whose states it believes (``trust``), robots
lost and back (``losses``), route updates (``updates``), the operator's cancels and pauses
(``operator``), the precedence (``passage``) and what the patrol reads (``findings``). The
adapter (``mission.service.adapter``) carries the decisions out over Zenoh, SQLite and MCAP; it
calls the core and its parts under one lock, so they need none.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from mission.site.nodes import Node, RobotRow, is_via_node, order_of
from mission.planning.plan import Plan, Start
from mission.vda.orders import order_nodes
from mission.service.decisions import (  # noqa: F401  (the core's decisions, as c.Save etc.)
    Alarm,
    Blocked,
    ClearOrder,
    Ended,
    Extend,
    Finished,
    Graded,
    Hold,
    Instant,
    Note,
    Record,
    Refusal,
    Refuse,
    Replan,
    Resend,
    Reserve,
    Unreserve,
    Save,
    Shifted,
    StartGrace,
    StopGrace,
    Update,
)
from mission.service.operator import CANCELLED, OperatorControl
from mission.service.findings import Findings
from mission.service.losses import Losses
from mission.service.passage import Passage, lead_ins
from mission.service.trust import Trust
from mission.service.updates import RouteUpdates
from mission.vda.reports import (
    MAX_HEADER_JUMP,
    parse_stamp,
    RobotProgress,
    has_finished,
    outstanding,
    acked,
    actions_done,
    marks,
    overtaken,
    passed,
    passed_through,
    planned_nodes,
    reached_nodes,
    refused_updates,
    take_blockage,
    take_refusal,
)


FINISHED, INCOMPLETE = "finished", "incomplete"  # how a mission ends (as mission.service.store names them; and operator.CANCELLED)
ACK_TIMEOUT_S = 3.0  # an order or update not echoed by the robot's state this long (service time) is sent again ...
MAX_RESENDS = 3  # ... this many times, then an alarm
UNSENT_WAIT_S = 30.0  # an order decided but not said put on the link (``published``) this long is taken as lost on the way: then resent as above
AWAY_M = 0.2  # a robot further than this from its home pose (the orders' allowedDeviationXY) begins a new mission where it stands


# --- the core ------------------------------------------------------------------------------------
@dataclass
class ServiceCore:
    """See the module docstring. ``robots``: (id, manufacturer) of the site's robots."""

    robots: tuple[tuple[str, str], ...]
    progress: dict = field(default_factory=dict)  # robot id -> RobotProgress
    plans: dict = field(default_factory=dict)  # mission id -> Plan (the current one)
    started: dict = field(default_factory=dict)  # mission id -> service time at dispatch
    incomplete: dict = field(default_factory=dict)  # mission id -> why it cannot be completed
    ended: set = field(default_factory=set)  # missions whose end was decided
    release_s: float | None = None  # VDA 5050 base: release this far ahead (planned seconds); None: everything (unless shared)
    bounds: tuple | None = None  # the map's (x_min, y_min, x_max, y_max): a state placing the robot off it is refused
    points: dict = field(default_factory=dict)  # point id -> PointConfig: what each point measures (mission.results)
    now: float = 0.0  # the service time of the latest event it was told of (when an outcome it gives stands)
    operator: OperatorControl = field(init=False)  # cancel, pause, resume
    passage: Passage = field(init=False)  # the precedence: bases, holds, switches
    findings: Findings = field(init=False)  # what the patrol reads
    trust: Trust = field(init=False)  # whose states are taken; what is withheld while in doubt
    losses: Losses = field(init=False)  # robots silent, lost, dropped or back; their points handed over
    updates: RouteUpdates = field(init=False)  # where route updates start, what they withdraw, what is worth sending

    def __post_init__(self) -> None:
        self.operator = OperatorControl(self)
        self.passage = Passage(self)
        self.findings = Findings(self, self.points)
        for rid, _manufacturer in self.robots:
            self.progress.setdefault(rid, RobotProgress())
        self.trust = Trust(self)
        self.losses = Losses(self)
        self.updates = RouteUpdates(self)

    # --- reports ---------------------------------------------------------------------------------
    def state(self, robot: str, st, connection: str, now: float) -> list:
        """A decoded state on ``robot``'s key, from ``connection`` at service time ``now``."""
        off = off_map(st, self.bounds)
        if off:
            return [Refuse(robot, off)]
        taken, out = self.trust.admit(robot, st, connection, now)
        if not taken:
            return out
        prog = self.progress[robot]
        prog.last_state = st
        self.now = max(self.now, now)
        self.passage.moved(prog, st, now)
        if prog.alive or not prog.mission or prog.finished or prog.lost:
            out.append(StopGrace(robot))  # it reports and its liveliness is there
        else:  # it reports, but its liveliness is gone: the grace runs again from this state (lost: neither for the grace period)
            out.append(StartGrace(robot))
        refused = take_refusal(prog, st.errors)
        if refused is not None:
            out.append(Refusal(prog.mission, robot, *refused, overtaken=refused[0] > 0 and overtaken(self.plans.get(prog.mission), robot, st)))
        blocked = take_blockage(prog, st.errors)
        if blocked is not None:
            out.append(Blocked(prog.mission, robot, blocked))
        out += self.operator.paused_or_not(robot, st, now)
        out += acknowledged(robot, prog, st, now)
        if st.orderId != prog.order_id or not prog.mission:
            return out + [Record("")]
        if st.orderUpdateId > prog.update_id:  # (an update never sent: nothing it says is progress)
            return out + [Refuse(robot, f"orderUpdateId {st.orderUpdateId} of {prog.order_id} was never sent (the latest is {prog.update_id})")]
        if prog.cancel:
            out += self.operator.cancel_outcome(robot, prog, st)
            if prog.finished:
                return out + [Record(prog.mission)]
        out += [Record(prog.mission), *reached(robot, prog, st)]
        out += self.passage.release(prog.mission, now)
        out += self.findings.on_state(robot, prog, st, now)
        if not prog.finished and has_finished(prog, st):  # (an update counts once the robot's state echoes it)
            prog.finished = True
            out += [Save(robot), ClearOrder(robot), Note(prog.mission, robot, "finished"), Finished(robot, prog.mission)]
            out += self.close_if_done(prog.mission)
        return out

    def published(self, robot: str, mission: str, update_id: int, now: float) -> None:
        """``robot``'s order (update) ``update_id`` of ``mission`` was put on the link at ``now``:
        its acknowledgement timer (``acknowledged``) starts here, not when it was decided (with
        orders sent in turn, the last one's 3 s could run out before it went)."""
        prog = self.progress.get(robot)
        if prog is not None and prog.mission == mission and prog.update_id == update_id and prog.sent_at is not None:
            prog.sent_at, prog.unsent = max(prog.sent_at, now), False

    def visualization(self, robot: str, vis, connection: str, now: float) -> list:
        """A decoded VDA 5050 visualization on ``robot``'s key, from ``connection`` at service
        time ``now``: where the robot is between its states (which come on events and a
        heartbeat). From the connection and after the headerId of the last one taken, not made
        before the last state (``made_before``), while
        its states are trusted, its position and velocity go into its last state, and what hangs
        on where it is follows: its base extended, a hold or a switch, an order not acknowledged
        sent again. Recorded either way."""
        prog = self.progress[robot]
        st = prog.last_state
        off = off_map(vis, self.bounds)
        if off or vis.serialNumber != robot:
            return [Refuse(robot, off or f"Visualization: the body names {vis.serialNumber}, the key is {robot}'s")]
        if st is None or not self.trust.gates[robot].heard(connection, now):  # (from the source its states are taken from)
            return [Refuse(robot, "Visualization: not from the source the robot's states are taken from", quiet=True)]
        seen = prog.visualized
        if seen is not None and seen[0] == connection and vis.headerId - seen[1] > MAX_HEADER_JUMP:  # (one absurd headerId must not blind the service to the next)
            return [Refuse(robot, f"Visualization: headerId jumps from {seen[1]} to {vis.headerId}", quiet=True)]
        if (vis.agvPosition is None or self.trust.withheld(robot) or (seen is not None and seen[0] == connection and vis.headerId <= seen[1])
                or made_before(vis, st)):
            return [Record(prog.mission if st.orderId == prog.order_id else "")]
        prog.visualized = (connection, vis.headerId)
        prog.last_state = st.model_copy(update={"agvPosition": vis.agvPosition, "velocity": vis.velocity or st.velocity})
        self.now = max(self.now, now)
        self.passage.moved(prog, prog.last_state, now)
        out: list = [*acknowledged(robot, prog, prog.last_state, now)]
        if st.orderId != prog.order_id or not prog.mission or prog.finished:
            return out + [Record("")]
        return out + [Record(prog.mission), *self.passage.release(prog.mission, now)]

    def online(self, robot: str, connection: str) -> list:
        """The robot said ONLINE: its headerIds count afresh; it is asked for its state and factsheet, and sent its order again."""
        self.trust.gates[robot].new_connection(connection)
        op, prog = self.operator, self.progress[robot]
        prog.visualized = None  # (its visualization's headerIds count afresh too)
        out: list = [Instant(prog.mission, robot, (("stateRequest", op._action_id("stateRequest", robot)), ("factsheetRequest", op._action_id("factsheetRequest", robot))))]
        if prog.mission in self.plans and not prog.finished and not prog.lost and not prog.cancel:
            out.append(Resend(prog.mission, robot, prog.update_id))  # (where no cache keeps it, as on MQTT; a duplicate is ignored)
        return out

    def row(self, robot: str):
        """The robot's progress as the durable state keeps it (mission.site.nodes.RobotRow)."""
        p = self.progress[robot]
        return RobotRow(robot, p.update_id, p.stops, tuple(p.reached), p.finished, p.lost, p.acked)

    def mission_of(self, robot: str) -> str:
        return self.progress[robot].mission if robot in self.progress else ""

    # --- plans -------------------------------------------------------------------------------------
    def outstanding(self, robot_ids) -> list[str]:
        return outstanding(self.progress[rid] for rid in robot_ids)

    def busy(self, robot_ids) -> dict:
        """Robot id -> the mission it is out on, for those of ``robot_ids`` that are."""
        return {r: p.mission for r in robot_ids if (p := self.progress.get(r)) is not None and p.mission and not p.finished and not p.lost}

    def dispatched(self, plan: Plan, sent: tuple, update: bool, now: float, alone: bool = False, sent_now: bool = True) -> dict:
        """``plan`` (the mission's plan, merged with an update's) is the mission's now and the
        robot plans ``sent`` went out: progress set for them; returns robot -> orderUpdateId.
        ``alone``: one robot's update that yields to the others (``Passage.planned``).
        ``sent_now`` False: their orders go out after this (the record first, then one robot
        after another), and each one's acknowledgement timer starts when ``published`` says it went."""
        leads = lead_ins(self, self.plans.get(plan.mission_id), sent) if update else {}  # (where they are on the plan before)
        self.plans[plan.mission_id] = plan
        self.now = max(self.now, now)
        if not update:
            self.started[plan.mission_id] = now
        self.findings.planned(plan.mission_id)
        self.findings.asked(plan.mission_id, plan.request.points)
        unserved(self, plan)
        ids = {}
        for rp in sent:
            prog = self.progress[rp.robot.id]
            if update and prog.mission == plan.mission_id:
                prog.update_id += 1
                # the nodes before the stitching node (passed, or on its base still to drive), the stitching node, then the update's
                ahead = prog.last_state.nodeStates if prog.last_state is not None else ()
                before = sorted({*(n for n in passed(prog) if n.seq < rp.start.sequence_id),
                                 *(Node(n.nodeId, n.sequenceId) for n in ahead if n.sequenceId < rp.start.sequence_id)},
                                key=lambda n: n.seq)  # (the stitching node itself follows: it may be reached already, at its base's end)
                prog.stops = tuple(before) + (Node(rp.start.node_id, rp.start.sequence_id),) + planned_nodes(rp)
            else:
                self.progress[rp.robot.id] = prog = RobotProgress(mission=plan.mission_id, order_id=order_of(plan.mission_id, rp.robot.id), stops=planned_nodes(rp), alive=prog.alive)
            prog.sent_at, prog.resends, prog.from_node, prog.replanning, prog.held = now, 0, 0, False, None
            prog.unsent = not sent_now
            prog.first_seq = rp.start.sequence_id
            ids[rp.robot.id] = prog.update_id
            self.findings.sent(plan.mission_id, rp.robot.id, prog.update_id, prog.stops)
        self.passage.planned(plan, sent, update, leads, alone=alone)
        if not update:
            self.forget_ended()  # (the missions its robots were on before, ended: nothing more of them comes here)
        for rp in sent:
            prog = self.progress[rp.robot.id]
            prog.through = self.passage.first_through(plan.mission_id, rp, now)
            prog.released[prog.update_id] = order_nodes(rp)[prog.through].seq
        return ids

    def resumed(self, plan: Plan, started: float, robots, requested=(), whole: bool = False) -> tuple:
        """A mission taken up from the durable state: its plan and its robots' progress
        (``robots``: mission.site.nodes.RobotRow), the points asked of it (``requested``: those of
        every revision); ``whole``: its last revision a yielding update (every robot's gates in the
        plan are the precedence: ``passage.restored``). Returns the robot plans still to send."""
        self.plans[plan.mission_id] = plan
        self.started[plan.mission_id] = started
        self.findings.planned(plan.mission_id)
        self.findings.asked(plan.mission_id, [*requested, *plan.request.points])
        sent = {rp.robot.id: rp.start.sequence_id for rp in plan.robots}  # (its order is sent again from its plan's first node)
        for r in robots:
            # (how far its base goes is learnt from its next state: through -1 until then)
            self.progress[r.robot] = RobotProgress(mission=plan.mission_id, order_id=order_of(plan.mission_id, r.robot), stops=r.stops, reached=list(r.reached), finished=r.finished,
                                                   lost=r.lost, update_id=r.update_id, alive=self.progress[r.robot].alive, through=-1,
                                                   acked=r.acked, first_seq=sent.get(r.robot, 0))
        left = tuple(rp for rp in plan.robots if not self.progress[rp.robot.id].finished)
        self.passage.planned(plan, left, update=not whole)
        return left

    def close_if_done(self, mission: str) -> list:
        """The mission's end, once every robot of it has finished or is out."""
        plan = self.plans.get(mission)
        if plan is None or mission in self.ended:
            return []
        progs = [self.progress[rp.robot.id] for rp in plan.robots]
        if not all(p.finished or p.lost for p in progs):
            return []
        self.ended.add(mission)
        reason = self.incomplete.get(mission, "")
        out = [f"{rp.robot.id} {p.dropped or 'lost'}" for rp, p in zip(plan.robots, progs) if p.lost]
        cancelled = [f"{rp.robot.id} {p.cancelled}" for rp, p in zip(plan.robots, progs) if p.cancelled]
        # every point asked of it ends with one outcome: those with none yet are not read, saying why
        graded, unread = self.findings.close(mission, self.now, "the mission was cancelled" if cancelled else "no robot's order reached it")
        if cancelled:
            return graded + [Ended(mission, CANCELLED, "cancelled by the operator: " + "; ".join(cancelled) + unread_text(unread))]
        note = "; ".join(n for n in (reason, f"robots out: {'; '.join(out)}" if out and not reason else "") if n)
        return graded + [Ended(mission, INCOMPLETE if unread else FINISHED, (note + unread_text(unread)).removeprefix("; "))]

    def forget_ended(self) -> list[str]:
        """Drop everything the core and its parts hold of the missions that ended and that no
        robot's progress names any more (each robot's was replaced by a later mission's): their
        plans, ledgers, precedence and notes. What comes after of them is in the durable state
        (the mission, its readings and findings) and their records. Returns their ids."""
        named = {p.mission for p in self.progress.values()}
        gone = sorted(m for m in self.ended if m not in named)
        for m in gone:
            for kept in (self.plans, self.started, self.incomplete):
                kept.pop(m, None)
            self.ended.discard(m)
            self.passage.forget(m)
            self.findings.forget(m)
        return gone

    def holds(self) -> dict:
        """How many missions each of the core's per-mission tables holds now (what
        ``forget_ended`` keeps bounded: the tests and the soak check it)."""
        return {"plans": len(self.plans), "started": len(self.started), "incomplete": len(self.incomplete), "ended": len(self.ended),
                **self.passage.holds(), **self.findings.holds()}

    def finished(self, mission: str) -> bool:
        """Has every robot of the mission still in it finished?"""
        plan = self.plans.get(mission)
        return all(self.progress[rp.robot.id].finished and self.progress[rp.robot.id].mission == mission
                   for rp in (plan.robots if plan else ()) if not self.progress[rp.robot.id].lost)


UNREAD_LISTED = 12  # of the points not read for one reason, a mission's end names this many, then counts the rest


def unread_text(unread: list) -> str:
    """The points not read ((point, why) pairs), grouped by why, for a mission's end note ('' when every point was read)."""
    if not unread:
        return ""
    by: dict = {}
    for p, why in unread:
        by.setdefault(why, []).append(p)
    parts = [", ".join(ps[:UNREAD_LISTED]) + (f" and {len(ps) - UNREAD_LISTED} more" if len(ps) > UNREAD_LISTED else "") + f" ({why})"
             for why, ps in by.items()]
    return f"; {len(unread)} point{'s' if len(unread) != 1 else ''} not read: " + "; ".join(parts)


def off_map(st, bounds) -> str:
    """Why a state's position cannot be the robot's (not finite, or off the map by more than the
    margin a zone may have), or ''."""
    import math

    from planner.polygons import BOUNDS_MARGIN_M

    p = st.agvPosition
    if p is None:
        return ""
    if not all(math.isfinite(v) for v in (p.x, p.y, p.theta)):
        return "agvPosition is not a finite position"
    if bounds is not None:
        x0, y0, x1, y1 = bounds
        m = BOUNDS_MARGIN_M
        if not (x0 - m <= p.x <= x1 + m and y0 - m <= p.y <= y1 + m):
            return f"agvPosition ({p.x:g}, {p.y:g}) is off the map (x {x0:g} to {x1:g}, y {y0:g} to {y1:g} m)"
    return ""


def made_before(vis, st) -> bool:
    """Whether the visualization ``vis`` was made before the state ``st`` (their timestamps, of
    the robot's one clock): its visualizations and states go out apart, and one made just before
    a state can come after it (the state of a cancel, made as the robot stopped, then a position
    from before it stopped). Unreadable timestamps: False (the headerIds alone decide)."""
    made, taken = parse_stamp(vis.timestamp), parse_stamp(st.timestamp)
    return made is not None and taken is not None and made < taken


def where(core: ServiceCore, robots, homes: dict) -> dict:
    """Robot id -> Start for those of ``robots`` that stand away from their home pose
    (``homes``: id -> (x, y, theta)), as their last state says (a cancelled patrol left them
    there): a new mission begins where such a robot is, at its node ``<robot>:here``."""
    out = {}
    for rid in robots:
        st = core.progress[rid].last_state if rid in core.progress else None
        p = st.agvPosition if st is not None else None
        if p is not None and ((p.x - homes[rid][0]) ** 2 + (p.y - homes[rid][1]) ** 2) ** 0.5 > AWAY_M:
            out[rid] = Start(f"{rid}:here", 0, (round(p.x, 3), round(p.y, 3), round(p.theta, 4)))
    return out


def entering(core: ServiceCore, polygon) -> dict:
    """Mission id -> the robots of it (running, not finished, not out) whose route still to
    drive comes within their radius of ``polygon`` (from the last node they passed on)."""
    from planner.polygons import distance

    out: dict = {}
    for mission, plan in core.plans.items():
        if mission in core.ended:
            continue
        for rp in plan.robots:
            prog = core.progress[rp.robot.id]
            if prog.mission != mission or prog.finished or prog.lost:
                continue
            passed_ids = {n.id for n in prog.reached}
            since = max((st.eta_s for st in rp.timed.stops if st.id in passed_ids), default=0.0)
            traj = rp.timed.trajectory
            ahead = traj.t >= since
            if ahead.any() and (distance(polygon, traj.x[ahead], traj.y[ahead]) <= rp.robot.radius).any():
                out.setdefault(mission, []).append(rp.robot.id)
    return {m: tuple(r) for m, r in out.items()}


def reached(robot: str, prog: RobotProgress, st) -> list:
    """The nodes the robot's state says it has reached, added to its progress: every planned node
    up to the last one it reports, also those passed while the service could not hear it (the
    service or the link down), but none it was never released; a note for each stop, and its
    progress saved."""
    ahead = marks(st)
    prog.acked = acked(ahead, prog.acked, prog.released.get(st.orderUpdateId, -1), done=not ahead and actions_done(prog, st))
    new = reached_nodes(prog.stops, {n.seq for n in prog.reached}, st.lastNodeId, st.lastNodeSequenceId,
                        passed_through(st.lastNodeSequenceId, ahead, prog.acked))
    prog.reached.extend(new)
    stops = [n for n in prog.stops if not is_via_node(n.id)]  # (the vias the precedence added are no stops to report)
    done = sum(1 for n in prog.reached if not is_via_node(n.id))
    seen = [n for n in new if not is_via_node(n.id)]
    out: list = [Note(prog.mission, robot, "reached", f"{n.id} ({done - len(seen) + k + 1}/{len(stops)})") for k, n in enumerate(seen)]
    return out + ([Save(robot)] if new else [])


def acknowledged(robot: str, prog: RobotProgress, st, now: float) -> list:
    """Has the robot's state echoed its current order? If not in ``ACK_TIMEOUT_S``, it is sent
    again (the same orderId and orderUpdateId: a vehicle that has it ignores it), at most
    ``MAX_RESENDS`` times; a refusal is handled as one, never resent."""
    if prog.sent_at is None or prog.finished or prog.lost:
        return []
    if st.orderId == prog.order_id and st.orderUpdateId >= prog.update_id:
        prog.sent_at, prog.unsent = None, False
        return []
    if prog.unsent:  # (not yet put on the link: nothing to wait for yet, unless it never went: then as any order unacknowledged)
        if now - prog.sent_at < UNSENT_WAIT_S:
            return []
        prog.unsent = False
    if prog.update_id in refused_updates(prog):  # (a refusal is the robot's answer: nothing more to wait for, or resend)
        prog.sent_at = None
        return []
    if now - prog.sent_at < ACK_TIMEOUT_S:
        return []
    if prog.resends >= MAX_RESENDS:
        prog.sent_at = None
        return [Alarm(prog.mission, robot, f"{robot} has not acknowledged orderUpdateId {prog.update_id} of {prog.mission} "
                                            f"after {MAX_RESENDS} resends")]
    prog.resends += 1
    prog.sent_at = now
    return [Resend(prog.mission, robot, prog.update_id),
            Note(prog.mission, robot, "order resent", f"orderUpdateId {prog.update_id} not acknowledged within {ACK_TIMEOUT_S:g} s "
                                                       f"(resend {prog.resends} of {MAX_RESENDS})")]


def ready(core: ServiceCore, runs) -> list:
    """Of queued patrols ``runs`` ((run, robot ids) in the order they were due), those whose
    robots are all back; of two sharing a robot, the earlier one."""
    taken: set = set()
    out = []
    for run, ids in runs:
        if core.busy(ids) or set(ids) & taken:
            continue
        taken |= set(ids)
        out.append(run)
    return out


def unserved(core: ServiceCore, plan: Plan) -> None:
    """The points a plan (or route update) of a mission could not serve: why they may go unread."""
    for u in plan.limits.unserved:
        core.findings.kept_from(plan.mission_id, [u.id], f"not served: {u.reason}")

