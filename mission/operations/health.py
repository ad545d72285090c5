"""What is wrong with the service (``/healthz``) and whether it is alive (systemd's watchdog): pure rules.

``problems`` reads a ``mission.operations.metrics.Snapshot`` and names each thing an IT person
should act on, one ``Problem`` per thing, with the check it belongs to (``store``, ``disk``,
``robot``, ``link``, ``thread``, ``claim``). A service with problems still runs: health is what
it says, not what restarts it. ``stalled`` is the watchdog's narrower rule: the service is
stuck (its lock held too long, a thread it cannot do without dead), and only then does it stop
pinging, so that systemd restarts it.
"""

from __future__ import annotations

from dataclasses import dataclass

DISK_LOW_BYTES = 500 * 1024 * 1024  # free space under this on the records' disk is a problem (the service refuses to start under 50 MB)
CHECKS = ("store", "disk", "robot", "link", "thread", "claim")


@dataclass(frozen=True)
class Problem:
    check: str  # one of CHECKS
    text: str


def problems(snap, disk_low_bytes: int = DISK_LOW_BYTES) -> list[Problem]:
    """Everything wrong in ``snap`` (a metrics.Snapshot), in the order of ``CHECKS``."""
    out: list[Problem] = []
    if snap.store_failing:
        out.append(Problem("store", f"the state store cannot be written: {snap.store_failing}"))
    elif not snap.store_writable:
        out.append(Problem("store", "the state store cannot be written: its file or folder is read-only for this user"))
    if snap.disk_free_bytes is not None and snap.disk_free_bytes < disk_low_bytes:
        out.append(Problem("disk", f"disk low: {snap.disk_free_bytes / 1e6:.0f} MB free on the records' disk, under "
                                   f"{disk_low_bytes / 1e6:.0f} MB (the service stops recording under 50 MB)"))
    for r in snap.status.get("robots", []):
        out += robot_problems(r)
    for name, alive in sorted(snap.threads.items()):
        if not alive:
            out.append(Problem("thread", f"the {name} thread is dead: restart the service"))
    if snap.status.get("claim_conflict"):
        out.append(Problem("claim", snap.status["claim_conflict"]))
    return sorted(out, key=lambda p: CHECKS.index(p.check))


def robot_problems(row: dict) -> list[Problem]:
    """What is wrong with one robot of the site's status (``mission.sites.status.robot_row``)."""
    rid, mission = row["id"], row.get("mission_id", "")
    on = f" on mission {mission}" if mission else ""
    if row.get("lost"):
        return [Problem("robot", f"robot {rid} is lost{on}: no liveliness and no state for the grace period")]
    if not row["alive"]:
        if mission:
            return [Problem("link", f"link to robot {rid} down{on}: no liveliness, its grace period running")]
        return [Problem("link", f"robot {rid} is not on the link (no liveliness): switched off, or its link is down")]
    return []


def verdict(found: list[Problem]) -> tuple[int, str]:
    """The HTTP status and body of ``/healthz``: 200 ``ok``, or 503 with one line per problem."""
    if not found:
        return 200, "ok\n"
    return 503, "".join(f"{p.check}: {p.text}\n" for p in found)


def stalled(threads: dict, lock_free: bool, lock_wait_s: float) -> str:
    """Why the watchdog must not ping ("" when the service is alive): ``threads`` name -> alive,
    ``lock_free``: the service's lock could be taken within ``lock_wait_s``."""
    dead = sorted(name for name, alive in threads.items() if not alive)
    if dead:
        return f"thread {', '.join(dead)} dead"
    if not lock_free:
        return f"the service's lock was not free within {lock_wait_s:g} s (stuck)"
    return ""


def loop_stalled(last_tick: float | None, now: float, max_age_s: float) -> str:
    """Why a command whose main loop ticks (``patrol mqtt-bridge``) is stuck ("" when it is
    not): its last tick older than ``max_age_s`` (monotonic seconds)."""
    if last_tick is not None and now - last_tick > max_age_s:
        return f"its loop has not turned for {now - last_tick:.0f} s"
    return ""
