"""The precedence as the service carries it out, pure: part of the core (``ServiceCore.passage``),
under the same lock.

Per running mission it keeps the precedence (``mission.traffic.release.Precedence``, rebuilt
from every dispatch and route update; an update's also keeps each robot out of the rest of the
base another still drives before the update takes over, ``lead_ins``) and, on every state any
robot sends, decides for each robot of the mission: how far its base goes (``Extend``: an order
update that releases more of its route, up to its next gate whose needs are not met and no
further than its window), whether it now stands held at a gate (a ``Hold`` note for the log,
the record, ``patrol missions`` and the live view, naming whom it waits for) or was let go, and
whether a passage order is switched because the robot it waits for has stood still too long
(``mission.traffic.release``).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import math

import numpy as np

from mission.site.nodes import is_point
from mission.service.decisions import Alarm, Extend, Hold, Instant, Note, Reserve, Save
from mission.traffic import release as tr
from mission.vda.reports import reached_index

RESERVE_AHEAD_M = 10.0  # of a lost robot's released base, this much is kept out of beside where it was last seen


@dataclass
class Passage:
    """The precedence of the core's running missions (see the module docstring)."""

    core: object  # the ServiceCore
    missions: dict = field(default_factory=dict)  # mission id -> Precedence, or None (nothing shared)
    freed: set = field(default_factory=set)  # (mission, robot): an operator released the space a robot out of it held
    counts: Counter = field(default_factory=Counter)  # holds and switches so far
    barriers: dict = field(default_factory=dict)  # (mission, robot) -> (node, blockage id): not released past that node
    paused_for: set = field(default_factory=set)  # (mission, robot) paused because a blockage was already in its base
    holds_of: dict = field(default_factory=dict)  # (mission, robot) -> the others' holds before its yielding update (``yield_gates``)
    leads: dict = field(default_factory=dict)  # (mission, robot) -> (sequenceId, Path): its lead-in to that node, its plan's first, when it was sent (``lead_ins``)
    _seen: dict = field(default_factory=dict, repr=False)  # robot -> (what ``_placed`` read, its result): one look per state

    def planned(self, plan, sent: tuple, update: bool, leads: dict | None = None, alone: bool = False) -> None:
        """A dispatch or route update: the precedence of the robots it sent (an update covers
        every robot of the mission still driving, and ``leads``, what each still drives before
        its update begins: ``lead_ins``). ``alone``: an update of one robot that yields to the
        others (``yielded``): the mission's precedence stands, that robot's part replaced."""
        from mission.vda.orders import order_nodes

        _keep_leads(self.leads, plan.mission_id, sent, leads or {})
        if alone and self.missions.get(plan.mission_id) is not None:
            (rp,) = sent
            passed = max((n.seq for n in self.core.progress[rp.robot.id].reached), default=-1)  # (on its old route, as reported)
            yielded(self.missions[plan.mission_id], rp, order_nodes, self.holds_of.pop((plan.mission_id, rp.robot.id), ()), passed)
            return
        pre = tr.Precedence.of(plan, order_nodes)
        if update:  # (a merged plan: the precedence is that of the robots the last revision planned)
            mine = {rp.robot.id for rp in sent}
            if all(self.core.progress[r].lost for r in mine):
                return  # a lost robot sent home (for when it comes back): the others' precedence stands
            if pre is not None:
                keep = (set(plan.request.robots) | {r for r, _ps in plan.request.fixed}) & {rp.robot.id for rp in plan.robots}
                pre.nodes = {r: n for r, n in pre.nodes.items() if r in keep}
                pre.gates = {r: g for r, g in pre.gates.items() if r in keep}
            pre = _guarded(pre, plan, sent, leads or {}, order_nodes)
        self.missions[plan.mission_id] = pre

    def forget(self, mission: str) -> None:
        """An ended mission forgotten (``ServiceCore.forget_ended``): its precedence, barriers and releases."""
        self.missions.pop(mission, None)
        self._seen.clear()  # (the robots' places on their plans: worked out again from their next state)
        for kept in (self.freed, self.paused_for):
            kept -= {k for k in kept if k[0] == mission}
        for kept in (self.barriers, self.holds_of, self.leads):
            for k in [k for k in kept if k[0] == mission]:
                del kept[k]

    def holds(self) -> dict:
        return {"precedence": len(self.missions), "freed": len(self.freed), "barriers": len(self.barriers), "paused_for": len(self.paused_for),
                "leads": len(self.leads)}

    def window(self, mission: str, robot: str) -> float | None:
        return tr.window_of(self.missions.get(mission), robot, self.core.release_s)

    def horizon(self, mission: str, robot: str) -> bool:
        """Is the robot released a part at a time (its orders have a horizon)?"""
        return self.window(mission, robot) is not None or self.missions.get(mission) is not None

    def where(self, mission: str, now: float) -> dict:
        """What the rules need of each robot of the mission (``release.Where``)."""
        plan = self.core.plans[mission]
        out = {}
        for rp in plan.robots:
            rid = rp.robot.id
            prog = self.core.progress[rid]
            if prog.mission != mission:
                out[rid] = tr.Where(out="finished")
                continue
            kind = ("stopped" if prog.cancelled or prog.dropped else "lost" if prog.lost else "finished" if prog.finished else "")
            standing = now - prog.still_since if prog.still_since is not None else 0.0
            reached, at, factor = _placed(self._seen, rp, prog)
            barrier = self.barriers.get((mission, rid), (None, ""))[0]
            out[rid] = tr.Where(reached, prog.through, kind, standing, (mission, rid) in self.freed, at, barrier, factor)
        return out

    def first_through(self, mission: str, rp, now: float) -> int:
        """The base of a robot's new order: from its node 0, as far as the precedence lets it."""
        from mission.vda.orders import order_nodes

        pre = self.missions.get(mission)
        return tr.next_through(pre, rp.robot.id, order_nodes(rp), 0, self.where(mission, now), self.window(mission, rp.robot.id))

    def moved(self, prog, st, now: float) -> None:
        """Keep when the robot last moved (a leader standing still long enough may be overtaken)."""
        p = st.agvPosition
        xy = (p.x, p.y) if p is not None else None
        if xy is None:
            return
        if prog.last_xy is None or abs(xy[0] - prog.last_xy[0]) + abs(xy[1] - prog.last_xy[1]) > 0.05 or st.driving:
            prog.last_xy, prog.still_since = xy, now
        elif prog.still_since is None:
            prog.still_since = now

    def release(self, mission: str, now: float) -> list:
        """For each robot of ``mission``: holds begun or ended, switches, base extensions."""
        plan = self.core.plans.get(mission)
        if plan is None or mission in self.core.ended:
            return []
        from mission.vda.orders import order_nodes

        pre = self.missions.get(mission)
        out: list = []
        where = self.where(mission, now)
        for rp in plan.robots:
            rid = rp.robot.id
            prog = self.core.progress[rid]
            if prog.mission != mission or prog.finished or prog.lost or prog.cancel:
                continue
            if pre is not None and rid in pre.nodes:
                out += self._held(mission, rid, prog, pre, where, now)
            out += self._extend(mission, rp, prog, pre, where, now, order_nodes)
        return out

    def _held(self, mission: str, rid: str, prog, pre, where: dict, now: float) -> list:
        needs = tr.holding(pre, rid, where)
        out: list = []
        if needs and prog.held is None:
            node = pre.nodes[rid][prog.through]
            prog.held = (prog.through, now, tuple(needs))
            text = f"at {node.id}: {tr.held_text(pre, needs)}"
            spaces = tuple((sp, pre.spaces[sp].x, pre.spaces[sp].y) for _o, _m, sp in needs if sp in pre.spaces)
            out.append(Hold(mission, rid, text, (node.x, node.y), spaces))
            self.counts["holds"] += 1
        if needs and prog.held is not None:
            for space in tr.switchable(pre, rid, where, now - prog.held[1]):
                leader = pre.passages[space].robots[0]
                tr.switch(pre, space)
                self.counts["switches"] += 1
                out.append(Note(mission, rid, "switched", f"{rid} passes {pre.where_is(space)} before {leader}: "
                                                          f"{leader} has stood still {where[leader].standing_s:.0f} s"))
        return out

    def _extend(self, mission: str, rp, prog, pre, where: dict, now: float, order_nodes) -> list:
        st = prog.last_state
        if prog.replanning or prog.sent_at is not None or st is None or st.orderId != prog.order_id or st.orderUpdateId != prog.update_id:
            return []
        nodes = order_nodes(rp)
        rid = rp.robot.id
        if prog.through < 0:  # (resumed after a restart: its state says where its base ends)
            base = [n.sequenceId for n in st.nodeStates if n.released]
            prog.through = min(max(((max(base) if base else st.lastNodeSequenceId) - rp.start.sequence_id) // 2, 0), len(nodes) - 1)
            prog.from_node = max(where[rid].reached, 0)
        if prog.through >= len(nodes) - 1:
            return []
        window = self.window(mission, rid)
        gated = pre is not None and (prog.through in pre.gates.get(rid, {}) or prog.through in tr.entries(pre, rid))
        nxt = tr.next_through(pre, rid, nodes, prog.through, where, window)
        if nxt <= prog.through:
            return []
        if not gated and window is not None:  # the base ended where the window did: extend when half of it is left
            here = where[rid].at_s if where[rid].at_s is not None else nodes[max(where[rid].reached, 0)].depart_s
            left = nodes[prog.through].eta_s - here
            if left > window / 2 + tr.LINK_S * where[rid].factor:
                return []
        out: list = []
        if prog.held is not None:
            node, since, _needs = prog.held
            prog.held = None
            out.append(Note(mission, rid, "released", f"at {nodes[node].id} after {now - since:.1f} s"))
        prog.update_id += 1
        prog.sent_at, prog.resends, prog.from_node, prog.through = now, 0, prog.through, nxt
        prog.first_seq = nodes[prog.from_node].seq
        prog.released[prog.update_id] = nodes[nxt].seq
        return out + [Save(rid), Extend(mission, rid, prog.from_node, prog.update_id),  # (kept before it is sent: a restart resends what the robot has)
                      Note(mission, rid, "base extended", f"orderUpdateId {prog.update_id}: from {nodes[prog.from_node].id} to {nodes[nxt].id}")]

    def stop_before(self, mission: str, robot: str, ident: str, polygon) -> tuple[list, list[str]]:
        """A blockage (``ident``) the robot's route enters and that it cannot be planned around:
        it is released no further than the node before it enters, and if its base already
        reaches in, it is paused where it is; an alarm names the points it leaves unserved.
        Returns the decisions and those points."""
        from planner.polygons import distance
        from mission.vda.orders import order_nodes

        plan = self.core.plans.get(mission)
        prog = self.core.progress[robot]
        rp = next((rp for rp in plan.robots if rp.robot.id == robot), None) if plan is not None else None
        if rp is None or prog.mission != mission or prog.finished or prog.lost:
            return [], []
        nodes = order_nodes(rp)
        traj = (rp.drive or rp.timed).trajectory
        reached = reached_index(rp, prog)
        here = _at(rp, prog, reached)
        ahead = traj.t >= (here if here is not None else nodes[max(reached, 0)].depart_s)
        inside = np.nonzero(ahead & (distance(polygon, traj.x, traj.y) <= rp.robot.radius))[0]
        if not len(inside):
            return [], []
        s_in = float(traj.s[inside[0]])
        barrier = max((k for k, n in enumerate(nodes) if n.s_m < s_in - 1e-6), default=0)
        self.barriers[(mission, robot)] = (barrier, ident)
        left = [n.id for n in nodes[barrier + 1:] if is_point(n.id)]
        self.core.findings.kept_from(mission, left, f"behind blockage {ident}: no way around it")
        out: list = [Alarm(mission, robot, f"{robot} stops before blockage {ident}: no way around it; points left unserved: "
                                          + (", ".join(left) or "none") + f" (until {ident} is cleared)")]
        if prog.through > barrier or reached > barrier:  # it may be driving into it already: it stops where it is
            out.append(Instant(mission, robot, (("startPause", self.core.operator._action_id("startPause", robot)),)))
            self.core.operator.paused.add(robot)
            self.paused_for.add((mission, robot))
        return out, left

    def cleared(self, ident: str) -> list:
        """Blockage ``ident`` is gone: the robots it stopped may go on."""
        out: list = []
        for (mission, robot), (_node, b) in list(self.barriers.items()):
            if b != ident:
                continue
            del self.barriers[(mission, robot)]
            if (mission, robot) in self.paused_for:
                self.paused_for.discard((mission, robot))
                out += self.core.operator.resume([robot])
            out.append(Note(mission, robot, "blockage cleared", f"{ident}: it may go on"))
        return out

    def free(self, mission: str, robot: str) -> None:
        """An operator releases the space ``robot`` (out of the mission) held: others may pass."""
        self.freed.add((mission, robot))

    def reserve(self, mission: str, robot: str, ahead_m: float = RESERVE_AHEAD_M):
        """The space a lost robot may be in: where it was last seen, and its base ahead of it
        (it may drive on without being heard) up to ``ahead_m``, widened by its radius and the
        margin; a ``Reserve`` decision (None: it was never seen on this mission)."""
        from planner.polygons import around
        from mission.vda.orders import order_nodes

        prog = self.core.progress[robot]
        plan = self.core.plans.get(mission)
        st = prog.last_state
        if plan is None or st is None or st.agvPosition is None:
            return None
        rp = next(rp for rp in plan.robots if rp.robot.id == robot)
        pts = [(st.agvPosition.x, st.agvPosition.y)]
        nodes = order_nodes(rp)
        k = reached_index(rp, prog)
        if k >= 0 and 0 <= prog.through < len(nodes) and prog.through > k:
            traj = (rp.drive or rp.timed).trajectory
            here = _at(rp, prog, k)  # (from where it was last seen on: what it drove before is free)
            sel = (traj.t >= (here if here is not None else nodes[k].depart_s)) & (traj.t <= nodes[prog.through].eta_s)
            sel &= traj.s <= (traj.s[sel].min() if sel.any() else 0.0) + ahead_m
            pts += list(zip(traj.x[sel][::5].tolist(), traj.y[sel][::5].tolist()))
        # a plan keeps a robot's centre its radius and half a map cell off a blockage: the lost
        # robot's footprint and the margin, less that half cell and the polygon's corners, keep
        # another robot as far from it as the precedence does, and no further (a robot already
        # waiting at a gate before the lost one's space can still be planned from there)
        site = plan.site
        slack = site.grid.resolution * 0.7072 + 0.03 * (rp.robot.radius + site.config.planner.conflict_margin_m) + 0.02
        poly = tuple(around(pts, max(rp.robot.radius + site.config.planner.conflict_margin_m - slack, rp.robot.radius)))
        x, y = pts[0]
        return Reserve(mission, robot, poly, f"{robot} lost at ({x:.2f}, {y:.2f}): its space is kept out of until it is seen again "
                                             f"or an operator clears lost-{robot}")


def yield_gates(core, mission: str, rp):
    """``rp``, one robot's route update planned alone, with the gates that make it yield to the
    mission's other robots still driving, and their holds before it where it begins in their
    way (``mission.traffic.yielding``): they keep their orders. The holds are kept for
    ``Passage.planned`` (``core.passage.holds_of``). None where it cannot be done (the update
    then plans them all again)."""
    from dataclasses import replace

    from mission.traffic import yielding as ty
    from mission.traffic.routes import mark_node, place_vias, route_nodes
    from mission.traffic.spaces import path_of
    from mission.vda.orders import order_nodes

    rid = rp.robot.id
    if not may_yield(core, mission, rid):
        return None
    pre, plan = core.passage.missions[mission], core.plans[mission]
    if not any(n.seq == rp.start.sequence_id for n in pre.nodes[rid]):
        return None  # (the precedence holds another route of it than the one the update stitches to)
    others = []
    for o in _others(core, mission, rid):
        oid, prog = o.robot.id, core.progress[o.robot.id]
        reached = reached_index(o, prog)
        nodes = order_nodes(o)
        traj = (o.drive or o.timed).trajectory
        s0 = nodes[reached].s_m
        sel = traj.s >= s0 - 1e-9
        others.append(ty.Remaining(oid, path_of(oid, o.robot.radius, traj.s[sel] - s0, traj.x[sel], traj.y[sel]), s0,
                                   np.array([n.s_m for n in nodes]), reached, prog.through))
    traj = rp.timed.trajectory
    route = path_of(rid, rp.robot.radius, traj.s, traj.x, traj.y)
    moving = np.concatenate([[True], np.diff(traj.s) > 1e-9])
    speed = lambda s: float(np.interp(s, traj.s[moving], traj.v[moving]))  # noqa: E731  (the planned speed s metres along)
    rests = tuple(float(v) for v in np.unique(traj.s[np.abs(traj.v) <= 1e-9]))
    theirs = {o: g for o, g in pre.gates.items() if o != rid}
    found = ty.yield_gates(route, speed, rp.robot.bmax, others, plan.site.config.planner.conflict_margin_m, rests, theirs)
    if found is None:
        return None
    gates, holds = found
    vias = place_vias(rid, rp.timed, [(s, "gate") for s, _needs in gates] + [(m, "mark") for _o, _n, m, _sp in holds], route.at)
    nodes = route_nodes(rp.start.node_id, rp.start.pose[:2], rp.timed, vias)
    core.passage.holds_of[(mission, rid)] = tuple((o, n, mark_node(nodes, m), sp) for o, n, m, sp in holds)
    return replace(rp, vias=vias, gates=ty.in_node_terms(gates, [n.s_m for n in nodes]))


def _others(core, mission: str, rid: str) -> list:
    """The robot plans of the mission's robots still driving, but ``rid``'s."""
    return [o for o in core.plans[mission].robots if o.robot.id != rid and (p := core.progress[o.robot.id]).mission == mission
            and not (p.finished or p.lost or p.cancel or p.cancelled)]


def may_yield(core, mission: str, rid: str) -> bool:
    """May an update of ``rid`` alone yield to the others (``yield_gates``)? Not without a
    precedence, nor while another is not yet on its plan as far as the service knows (it has
    not reached its first node: it may still drive the rest of an earlier order)."""
    pre, plan = core.passage.missions.get(mission), core.plans.get(mission)
    if pre is None or plan is None or rid not in pre.nodes:
        return False
    return all(reached_index(o, core.progress[o.robot.id]) >= 0 and core.progress[o.robot.id].through >= 0
               for o in _others(core, mission, rid))


def yielded(pre, rp, order_nodes, holds=(), passed_seq: int = -1) -> None:
    """The precedence ``pre`` with robot plan ``rp`` (from ``yield_gates``) in place of the
    route its robot had: its nodes and gates; the spaces it shared with the others gone; their
    needs on its old route translated (``traffic.yielding.kept_needs``; those of nodes it has
    passed, the highest sequenceId ``passed_seq``, met for good and dropped), and their
    ``holds`` ((robot, node, its mark node, space), ...) added."""
    from mission.traffic import yielding as ty

    rid = rp.robot.id
    stitch = next((k for k, n in enumerate(pre.nodes[rid]) if n.seq == rp.start.sequence_id), 0)  # (``yield_gates`` makes sure it is there)
    passed = max((k for k, n in enumerate(pre.nodes[rid]) if n.seq <= passed_seq), default=-1)
    entered = {sp: p.entry[p.robots.index(rid)] for sp, p in pre.passages.items() if rid in p.robots}
    for oid in list(pre.gates):
        if oid != rid:
            pre.gates[oid] = ty.kept_needs(pre.gates[oid], rid, stitch, entered, passed)
    for oid, node, mark, space in holds:
        pre.gates.setdefault(oid, {}).setdefault(node, []).append((rid, mark, space))
    pre.nodes[rid] = order_nodes(rp)
    pre.gates[rid] = {k: list(needs) for k, needs in rp.gates}
    for sp in [sp for sp, p in pre.passages.items() if rid in p.robots]:
        del pre.passages[sp]


def snapshot(pre, rp) -> dict:
    """What a restarted service needs of a yielding update (``rp``, after ``yielded``) to take
    up the precedence as it is now (``restored``): the robot's vias, every robot's gates and
    the passages left, as JSON values (kept with the update's revision)."""
    return {"robot": rp.robot.id, "vias": [[v.id, v.s_m, v.x, v.y] for v in rp.vias],  # (unrounded: the same nodes again)
            "gates": {r: [[k, [list(n) for n in needs]] for k, needs in sorted(g.items())] for r, g in sorted(pre.gates.items())},
            "passages": [[p.space, list(p.robots), list(p.entry), list(p.leave), list(p.parks)] for p in pre.passages.values()]}


def restored(current, update, doc: dict):
    """The mission's plan after a yielding update as a restarted service re-plans it:
    ``current`` the plan before, ``update`` the update's plan again (its robot alone), ``doc``
    its ``snapshot``: the robot's vias and every robot's gates and the passages as they were
    (``MissionService`` then takes the precedence from the plan as a whole)."""
    from dataclasses import replace

    from mission.traffic.routes import Passage as NodePassage, Via

    gates = {r: tuple((k, tuple(tuple(n) for n in needs)) for k, needs in g) for r, g in doc["gates"].items()}
    rid = doc["robot"]
    mine = tuple(replace(rp, vias=tuple(Via(*v) for v in doc["vias"]), gates=gates.get(rid, ()))
                 for rp in update.robots if rp.robot.id == rid)
    robots = tuple(replace(rp, gates=gates.get(rp.robot.id, ())) for rp in current.robots if rp.robot.id != rid) + mine
    passages = tuple(NodePassage(sp, tuple(rs), tuple(e), tuple(lv), tuple(pk)) for sp, rs, e, lv, pk in doc["passages"])
    fleet = replace(current.fleet, passages=passages) if current.fleet is not None else None
    return replace(update, robots=robots, fleet=fleet)


def _keep_leads(kept: dict, mission: str, sent: tuple, leads: dict) -> None:
    """What each robot of ``sent`` still drives before its plan begins (``leads``: robot ->
    Path), kept in ``kept`` (``Passage.leads``) as the next update's lead-in while it is not there yet."""
    for rp in sent:
        key, lead = (mission, rp.robot.id), leads.get(rp.robot.id)
        if lead is not None:
            kept[key] = (rp.start.sequence_id, lead)
        else:
            kept.pop(key, None)


def lead_ins(core, old, sent: tuple) -> dict:
    """Robot -> what it still drives of its base before the node its route update (of ``sent``)
    begins at, from where the ServiceCore ``core`` has it on ``old`` (the mission's plan the
    update replaces): a ``traffic.spaces.Path``, for each robot not there yet. A robot that has
    not reached the first node of its plan on ``old`` (the update that sent it that plan began
    at the end of its base) still drives the base of an earlier order first: that update's
    lead-in (``Passage.leads``) from where the robot now is, then its plan's up to the node."""
    from mission.traffic.spaces import path_of
    from mission.vda.orders import order_nodes

    was = {rp.robot.id: rp for rp in old.robots} if old is not None else {}
    out = {}
    for rp in sent:
        rid, prog = rp.robot.id, core.progress[rp.robot.id]
        before = was.get(rid)
        if before is None or prog.mission != old.mission_id or prog.finished or prog.lost:
            continue
        nodes = order_nodes(before)
        stitch = next((k for k, n in enumerate(nodes) if n.seq == rp.start.sequence_id), None)
        reached = reached_index(before, prog)
        if stitch is None or reached >= stitch:
            continue
        traj = (before.drive or before.timed).trajectory
        kept = core.passage.leads.get((old.mission_id, rid))
        if reached < 0 and kept is not None and kept[0] == before.start.sequence_id:
            rest = _from_here(kept[1], prog.last_state)
            sel = traj.t <= nodes[stitch].eta_s + 1e-9
            s = np.concatenate([rest.s, rest.length_m + traj.s[sel] - traj.s[sel][0]])
            out[rid] = path_of(rid, rp.robot.radius, s, np.concatenate([rest.x, traj.x[sel]]), np.concatenate([rest.y, traj.y[sel]]))
            continue
        here = _at(before, prog, reached)
        sel = (traj.t >= (here if here is not None else nodes[max(reached, 0)].depart_s) - 1e-9) & (traj.t <= nodes[stitch].eta_s + 1e-9)
        if sel.any():
            out[rid] = path_of(rid, rp.robot.radius, traj.s[sel] - traj.s[sel][0], traj.x[sel], traj.y[sel])
    return out


FROM_HERE_M = 0.3  # a kept lead-in is cut at its first sample this much further from the robot than the nearest


def _from_here(lead, st):
    """A kept lead-in (``traffic.spaces.Path``) from where the robot's state ``st`` has it: from
    its first sample within ``FROM_HERE_M`` of the nearest one to the reported position (the
    earliest, where the lead-in passes the place twice), all of it without a position."""
    from mission.traffic.spaces import Path

    if st is None or st.agvPosition is None or len(lead.s) < 2:
        return lead
    d = np.hypot(lead.x - st.agvPosition.x, lead.y - st.agvPosition.y)
    k = int(np.nonzero(d <= float(d.min()) + FROM_HERE_M)[0][0])
    return Path(lead.robot, lead.s[k:] - lead.s[k], lead.x[k:], lead.y[k:], lead.radius)


def _guarded(pre, plan, sent: list, leads: dict, order_nodes):
    """``pre`` (None: the update shares no space) with the gates that keep each robot of the
    update ``sent`` out of what the others still drive before it (``leads``: robot -> Path)."""
    from mission.traffic.precedence import lead_in
    from mission.traffic.spaces import path_of

    if not leads:
        return pre
    found = []
    margin = plan.site.config.planner.conflict_margin_m
    for rp in sent:
        rid = rp.robot.id
        traj = (rp.drive or rp.timed).trajectory
        route = path_of(rid, rp.robot.radius, traj.s, traj.x, traj.y)
        moving = np.concatenate([[True], np.diff(traj.s) > 1e-9])
        speed = lambda s, t=traj, k=moving: float(np.interp(s, t.s[k], t.v[k]))  # noqa: E731  (the planned speed s metres along)
        for other, lead in sorted(leads.items()):
            got = lead_in(f"B{len(found) + 1}", lead, route, speed, rp.robot.bmax, margin) if other != rid else None
            found += [got] if got is not None else []
    if not found:
        return pre
    if pre is None:
        pre = tr.Precedence({rp.robot.id: order_nodes(rp) for rp in sent}, {}, {}, {})
    tr.lead_ins(pre, found)
    return pre


def _placed(seen: dict, rp, prog) -> tuple:
    """A robot's furthest node reached, its place on the drive timeline and its time factor:
    worked out again only when what they are made of changed (every state asks for every
    robot of its mission; most of them have not sent one since). ``seen``: robot -> (what they
    were made of, they)."""
    last = prog.reached[-1] if prog.reached else None
    made_of = (rp, prog.last_state, last, len(prog.reached), prog.order_id, prog.acked, prog.through)
    known = seen.get(rp.robot.id)
    if known is not None and all(a is b or (type(a) in (int, str) and a == b) for a, b in zip(known[0], made_of)):
        return known[1]
    reached = reached_index(rp, prog)
    got = (reached, _at(rp, prog, reached), _factor(prog.last_state))
    seen[rp.robot.id] = (made_of, got)
    return got


def _at(rp, prog, reached: int) -> float | None:
    """Where the robot is as a time of its drive timeline: its reported position, on its route
    between the last node it reached and the end of its base (None: no position, or before it
    reached its first node)."""
    from mission.vda.orders import order_nodes

    st = prog.last_state
    if st is None or st.agvPosition is None or reached < 0 or st.orderId != prog.order_id:
        return None
    nodes = order_nodes(rp)
    end = nodes[min(max(prog.through, reached), len(nodes) - 1)]
    traj = (rp.drive or rp.timed).trajectory
    lo = int(np.searchsorted(traj.t, nodes[reached].depart_s - 1e-9))
    hi = int(np.searchsorted(traj.t, end.eta_s + 1e-9, side="right"))
    if hi <= lo:
        return float(nodes[reached].depart_s)
    d = np.hypot(traj.x[lo:hi] - st.agvPosition.x, traj.y[lo:hi] - st.agvPosition.y)
    return float(max(traj.t[lo + int(np.argmin(d))], nodes[reached].depart_s))


def _factor(st) -> float:
    """A simulated robot's time factor (its ``information``), 1 for a robot that reports none."""
    from transport.messages import TIME_FACTOR_INFO

    for info in (st.information or ()) if st is not None else ():
        if info.infoType == TIME_FACTOR_INFO:
            try:
                value = float(info.infoDescription)
            except (TypeError, ValueError):
                return 1.0
            return min(max(value, 1.0), 1000.0) if math.isfinite(value) else 1.0
    return 1.0
