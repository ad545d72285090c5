"""Key expressions, built and parsed in this one place (no Zenoh import: audits and the ACL
use them too). VDA 5050's topic layout under our root:
``patrol/uagv/v2/{manufacturer}/{serial}/{topic}``, the service's queryables
``patrol/{site}/missions``, and robot liveliness tokens ``patrol/alive/{manufacturer}/{serial}``."""

from __future__ import annotations

ROOT = "patrol"
PREFIX = f"{ROOT}/uagv/v2"
ALIVE = f"{ROOT}/alive"
EVERYTHING = f"{ROOT}/**"  # every key of ours (the service's grant in the ACL)


def robot_key(manufacturer: str, serial: str, topic: str) -> str:
    """VDA 5050 topic layout: patrol/uagv/v2/{manufacturer}/{serial}/{topic}."""
    return f"{PREFIX}/{manufacturer}/{serial}/{topic}"


def robot_pattern(serial: str, topic: str) -> str:
    """A robot's topic under any manufacturer (for access control)."""
    return f"{PREFIX}/*/{serial}/{topic}"


def parse_robot_key(key: str) -> tuple[str, str, str] | None:
    """(manufacturer, serial, topic) of a robot key, or None for any other key."""
    head = PREFIX + "/"
    if not key.startswith(head):
        return None
    parts = key[len(head):].split("/")
    return (parts[0], parts[1], parts[2]) if len(parts) == 3 and all(parts) else None


def missions_key(site: str) -> str:
    return f"{ROOT}/{site}/missions"


def blockages_key(site: str) -> str:
    return f"{ROOT}/{site}/blockages"


def control_key(site: str) -> str:
    """The service's operator control queryable (cancel, pause, resume)."""
    return f"{ROOT}/{site}/control"


def alarms_key(site: str) -> str:
    """The site's findings: published as they come (warnings, alarms), and a queryable that
    lists them and takes an operator's answer (**fixed**)."""
    return f"{ROOT}/{site}/alarms"


def schedule_key(site: str) -> str:
    """The site's schedule: its daily patrols (on or switched off), the patrols booked for a
    time, and the requests that book, remove and switch them."""
    return f"{ROOT}/{site}/schedule"


def schedule_pattern() -> str:
    return f"{ROOT}/*/schedule"


def alarms_pattern() -> str:
    return f"{ROOT}/*/alarms"


def blockages_pattern() -> str:
    return f"{ROOT}/*/blockages"


def control_pattern() -> str:
    return f"{ROOT}/*/control"


def missions_pattern() -> str:
    return f"{ROOT}/*/missions"


def fleet_key(site: str) -> str:
    """The site's status for a control room: its missions, robots, open alarms, next patrols."""
    return f"{ROOT}/{site}/fleet"


def console_key(site: str) -> str:
    """What the site's service tells an operator's console (``patrol console``): the site as
    drawn, what moves on it, a point's history, the findings, reports and records."""
    return f"{ROOT}/{site}/console"


def history_key(site: str) -> str:
    """The site's missions' history, asked over the mesh (``patrol missions --site --connect``)."""
    return f"{ROOT}/{site}/history"


def service_key(site: str) -> str:
    """The site service's liveliness token."""
    return f"{ROOT}/{site}/service"


def claim_key(site: str, claimant: str) -> str:
    """A site service's claim on its site's keys: a liveliness token naming its process (its Zenoh
    session's id), so that two services answering for one site, or one site's service on
    another's keys, are seen as two (two tokens on ``service_key`` alone are one)."""
    return f"{service_key(site)}/{claimant}"


def claims_pattern(site: str = "*") -> str:
    """Every service's liveliness, with its claim or without (``service_key`` and ``claim_key``)."""
    return f"{service_key(site)}/**"


def parse_claim_key(key: str) -> tuple[str, str] | None:
    """(site, claimant) of a ``service_key`` ("" for the claimant) or ``claim_key``, or None."""
    parts = key.split("/")
    if len(parts) in (3, 4) and parts[0] == ROOT and parts[2] == "service" and parts[1] and all(parts):
        return parts[1], (parts[3] if len(parts) == 4 else "")
    return None


def anywhere(key: str) -> str:
    """``key`` under any namespace (``**/`` matches none too): what a control room asks for."""
    return f"**/{key}"


def split_namespace(key: str) -> tuple[str, str]:
    """(namespace, key) of a key seen from outside every namespace (a namespace is one chunk,
    never our root's name): "site-a/patrol/site-a/fleet" -> ("site-a", "patrol/site-a/fleet")."""
    head, _, rest = key.partition("/")
    return ("", key) if head == ROOT else (head, rest)


def alive_key(manufacturer: str, serial: str) -> str:
    return f"{ALIVE}/{manufacturer}/{serial}"


def alive_pattern(serial: str = "*") -> str:
    return f"{ALIVE}/*/{serial}"


def parse_alive_key(key: str) -> str:
    """The robot's serial number in a liveliness token's key."""
    return key.rsplit("/", 1)[-1]


def is_ours(key: str) -> bool:
    """A key under our root (what a record replays onto the link)."""
    return key.startswith(ROOT + "/")
