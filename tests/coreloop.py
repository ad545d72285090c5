"""The mission service's pure core driving simulated robots, without sockets: what the adapter
would carry out of its decisions (orders and base extensions, instant actions) delivered at
once, the robots' states fed back, every robot's position watched from outside."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from mission.sim.motion import RobotSim

from mission.sim.robot import simulated
from mission.site.nodes import is_via_node
from mission.service import core as c
from mission.vda.orders import build_order
from transport.messages import InstantActions, timestamp

NOW = 1_800_000_000.0  # service time at dispatch


class CoreLoop:
    """A core that dispatched ``plan`` to simulated robots (``sims``: robot id -> RobotSim, made
    with ``sim_of`` if not given); ``run`` steps them all and returns what an observer saw."""

    def __init__(self, site, plan, sims: dict | None = None, **sim_options):
        self.site, self.plan = site, plan
        self.core = c.ServiceCore(tuple((r.id, r.manufacturer) for r in site.config.robots), release_s=site.config.planner.release_ahead_s,
                                  points={p.id: p for p in site.config.inspection})
        self.sims = sims or {rp.robot.id: sim_of(rp.robot, site, **sim_options.get(rp.robot.id, {})) for rp in plan.robots}
        self.headers = {rid: 0 for rid in self.sims}
        self.decisions: list = []
        self.closest: dict = {}
        self.finished_at: dict = {}  # robot -> mission time the core saw it finish
        self.t = 0.0
        ids = self.core.dispatched(plan, plan.robots, False, NOW)
        for rp in plan.robots:
            self._send(plan.mission_id, rp, ids[rp.robot.id], 0.0)

    def next_mission(self, plan) -> None:
        """Dispatch ``plan`` now (``self.t``), as the mission after the one before, and send its orders."""
        self.plan = plan
        ids = self.core.dispatched(plan, plan.robots, False, NOW + self.t)
        for rp in plan.robots:
            self._send(plan.mission_id, rp, ids[rp.robot.id], self.t)

    def _send(self, mission: str, rp, update_id: int, t: float) -> None:
        prog = self.core.progress[rp.robot.id]
        order, traj = build_order(rp, mission, update_id, 1, timestamp(NOW + t), self.site.config.site,
                                  from_node=prog.from_node, through=prog.through)
        sim = self.sims[rp.robot.id]
        sim.accept_trajectory(traj, t)  # (first, as the service sends them: a route update is refused without its trajectory)
        sim.accept_order(order, t)

    def deliver(self, decisions, t: float) -> None:
        for d in decisions:
            if isinstance(d, (c.Extend, c.Resend)):
                rp = next(rp for rp in self.core.plans[d.mission].robots if rp.robot.id == d.robot)
                self._send(d.mission, rp, d.update_id, t)
            elif isinstance(d, c.Instant):
                sim = self.sims[d.robot]
                msg = InstantActions(headerId=1, timestamp=timestamp(NOW + t), manufacturer=sim.manufacturer, serialNumber=sim.serial,
                                     actions=tuple({"actionType": k, "actionId": a, "blockingType": "HARD"} for k, a in d.actions))
                sim.instant_actions(msg.actions, t)

    def step(self, dt: float) -> None:
        self.t += dt
        t = self.t
        for rid, sim in self.sims.items():
            self.headers[rid] += 1
            st = sim.state(t, timestamp(NOW + t)).model_copy(update={"headerId": self.headers[rid]})
            out = self.core.state(rid, st, "conn", NOW + t)
            self.decisions += out
            self.finished_at.update({d.robot: t for d in out if isinstance(d, c.Finished)})
            self.deliver(out, t)
        pos = {rid: sim.pose[:2] for rid, sim in self.sims.items()}
        ids = sorted(pos)
        for k, a in enumerate(ids):
            for b in ids[k + 1:]:
                d = float(np.hypot(pos[a][0] - pos[b][0], pos[a][1] - pos[b][1]))
                self.closest[(a, b)] = min(self.closest.get((a, b), np.inf), d)

    def update(self, points, robots, between_s: float = 0.0, dt: float = 0.1, alone: bool = False):
        """A route update of the mission as the service's dispatcher makes it
        (``mission.service.dispatching``): where it starts (``updates.begin``, tried again while
        a robot has not acknowledged its last order), the plan, ``between_s`` of the robots'
        states taken while it is planned, then the update dispatched and sent. ``alone``: one
        robot's update that yields to the others (``passage.yield_gates``; None is returned
        where it cannot). Returns the plan."""
        from dataclasses import replace

        from mission.planning.plan import plan_site
        from mission.service.common import merged
        from mission.service.passage import yield_gates
        from mission.service.updates import NotYet

        core, mission = self.core, self.plan.mission_id
        while True:
            try:
                upd = core.updates.begin(mission, points, robots, alone=alone)
                break
            except NotYet:
                self.step(dt)
        plan = plan_site(self.site, points=upd.points, robots=sorted(r for r in upd.starts if r not in (upd.fixed or {})),
                         starts=upd.starts, mission_id=mission, fixed=upd.fixed)
        end = self.t + between_s
        while self.t < end - 1e-9:
            self.step(dt)
        old = core.plans[mission]
        if alone:
            rp = yield_gates(core, mission, plan.robots[0])
            if rp is None:
                core.updates.planned(upd.starts)
                return None
            plan = replace(plan, robots=(rp,))
        core.findings.withdraw(mission, core.updates.withdrawn(mission, points, robots))
        sent = core.updates.worth_sending(plan)
        if not sent:  # (nothing worth sending: as the dispatcher, the points left out said, nothing dispatched)
            c.unserved(core, plan)
            core.updates.planned(upd.starts)
            return plan
        whole = merged(old, replace(plan, robots=sent))
        ids = core.dispatched(replace(whole, fleet=old.fleet) if alone else whole, sent, True, NOW + self.t, alone=alone)
        core.updates.planned(upd.starts)
        for rp in sent:
            self._send(mission, rp, ids[rp.robot.id], self.t)
        return plan

    def run(self, until: float, dt: float = 0.2) -> bool:
        """Step until the mission ended or ``until`` (mission seconds); True if it ended."""
        while self.t < until:
            self.step(dt)
            if self.plan.mission_id in self.core.ended:
                return True
        return False

    def ended(self):
        return next((d for d in self.decisions if isinstance(d, c.Ended)), None)

    def of_kind(self, kind) -> list:
        return [d for d in self.decisions if isinstance(d, kind)]


def sim_of(robot, site, **options) -> RobotSim:
    """A simulated robot of the site's ``robot`` at speed 1 (mission seconds), with ``options``
    (``slow``, ``stops``) as RobotSim takes them."""
    return simulated(site, robot.id, speed=1.0, **options)


def without_precedence(full):
    """A plan without its precedence (its vias kept, its timeline the routes as driven): for the
    service's own rules; the precedence has its tests in tests/traffic/test_precedence.py."""
    return replace(full, fleet=replace(full.fleet, passages=()) if full.fleet is not None else None,
                   robots=tuple(replace(rp, gates=(), timed=rp.drive or rp.timed) for rp in full.robots))


def stops(rp):
    """The robot plan's timeline stops that are not vias (its points and its way home)."""
    return [st for st in rp.timed.stops if not is_via_node(st.id)]


class Fleet:
    """A core that dispatched ``plan``, and one simulated robot per robot plan that took its order."""

    def __init__(self, site, plan):
        self.site, self.plan = site, plan
        self.core = c.ServiceCore(tuple((r.id, r.manufacturer) for r in site.config.robots), points={p.id: p for p in site.config.inspection})
        ids = self.core.dispatched(plan, plan.robots, False, NOW)
        self.sims, self.headers = {}, {}
        for rp in plan.robots:
            r = rp.robot
            sim = self.sims[r.id] = simulated(site, r.id, speed=1.0)
            prog = self.core.progress[r.id]
            order, traj = build_order(rp, plan.mission_id, ids[r.id], 1, timestamp(NOW), site.config.site, through=prog.through)
            assert sim.accept_order(order, 0.0) and sim.errors == []
            sim.accept_trajectory(traj, 0.0)
            self.headers[r.id] = 0

    def state(self, robot: str, t: float, header: int | None = None, connection: str = "conn"):
        """The robot's state at mission time ``t`` (its next headerId unless given)."""
        self.headers[robot] = header if header is not None else self.headers[robot] + 1
        st = self.sims[robot].state(t, timestamp(NOW + t)).model_copy(update={"headerId": self.headers[robot]})
        return st

    def report(self, robot: str, t: float, **kw) -> list:
        out = self.core.state(robot, self.state(robot, t, **kw), "conn", NOW + t)
        self.deliver(out, t)
        return out

    def deliver(self, decisions, t: float) -> None:
        """What the adapter would send for the core's decisions: the base extensions (order updates)."""
        for d in decisions:
            if isinstance(d, c.Extend):
                prog = self.core.progress[d.robot]
                rp = next(rp for rp in self.core.plans[d.mission].robots if rp.robot.id == d.robot)
                order, traj = build_order(rp, d.mission, d.update_id, 1, timestamp(NOW + t), self.site.config.site,
                                          from_node=prog.from_node, through=prog.through)
                sim = self.sims[d.robot]
                assert sim.accept_order(order, t), sim.errors[-1]
                sim.accept_trajectory(traj, t)

    def run(self, robots, until: float, dt: float = 0.5) -> list:
        out, t = [], 0.0
        while t < until:
            t += dt
            for rid in robots:
                out += self.report(rid, t)
        return out


def kinds(decisions, kind):
    return [d for d in decisions if isinstance(d, kind)]
