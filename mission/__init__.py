"""The domain and the composition root, in wings, each a folder (top to bottom; a wing imports
only those below it, held by the contracts in pyproject.toml):

    cli       the ``patrol`` command: parses, calls one library function, prints
    sim       a simulated robot and its readings, soaks, fuzzing
    views     pictures, the plan's outputs, the report, the live view
    service   the mission service: its pure core and its adapter (Zenoh, SQLite, MCAP), the client
    sites     many sites and one control room
    audit     a mission's record and its audit
    results   what the patrol read: grading, ledger, summary
    planning  from a site to a Plan: ordering, legs, routes, the workers
    vda       VDA 5050 as values: orders from plans, what a robot's reports mean
    traffic   keeping robots apart: conflicts, precedence, release
    site      the site file, its models and validation, schedules, nodes, generated sites

``mission.plan_mission(site_path) -> Plan`` (**fixed**) plans one patrol of a site file; it
loads on first use, so importing ``mission`` (and ``patrol --help``) stays quick.
"""


def __getattr__(name: str):
    if name in ("plan_mission", "plan_site", "Plan"):
        from mission.planning import plan

        return getattr(plan, name)
    raise AttributeError(f"module 'mission' has no attribute {name!r}")


__all__ = ["plan_mission", "plan_site", "Plan"]
