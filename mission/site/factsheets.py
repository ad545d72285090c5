"""A vehicle's factsheet against the site: pure. The master reads each robot's VDA 5050
``factsheet`` and will not send it orders when the site asks more than the vehicle says it can:
a limit above the factsheet's (``vmax`` over ``physicalParameters.speedMax``, ``amax`` over
``accelerationMax``, ``bmax`` over ``decelerationMax``), or an action it cannot do (``inspect``
at nodes; ``cancelOrder``, ``startPause``, ``stopPause`` as instant actions)."""

from __future__ import annotations

NEEDED = {"inspect": "NODE", "cancelOrder": "INSTANT", "startPause": "INSTANT", "stopPause": "INSTANT"}


def problems(site, robot_id: str, fs) -> list[str]:
    """What the site asks of ``robot_id`` that its factsheet ``fs`` (transport.messages.Factsheet)
    says it cannot do; each names the site file's key and the factsheet's."""
    k, r = next((k, r) for k, r in enumerate(site.config.robots) if r.id == robot_id)
    where = f"{site.path.name}: robots[{k}] ({r.id})"
    pp = fs.physicalParameters
    out = [f"{where}.{key} {mine:g} exceeds the vehicle's factsheet physicalParameters.{theirs} {limit:g}"
           for key, mine, theirs, limit in (("vmax", r.vmax, "speedMax", pp.speedMax), ("amax", r.amax, "accelerationMax", pp.accelerationMax),
                                            ("bmax", r.bmax, "decelerationMax", pp.decelerationMax))
           if mine > limit + 1e-9]
    can = {(a.actionType, scope) for a in fs.protocolFeatures.agvActions for scope in a.actionScopes}
    out += [f"{where}: the vehicle's factsheet protocolFeatures.agvActions has no {action!r} ({scope})"
            for action, scope in NEEDED.items() if (action, scope) not in can]
    return out
