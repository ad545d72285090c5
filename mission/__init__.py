"""The domain and the composition root: sites, ordering, plans, the service, records, the CLI.

``mission.plan_mission(site_path) -> Plan`` (**fixed**) plans one patrol of a site file; it
loads on first use, so importing ``mission`` (and ``patrol --help``) stays quick.
"""


def __getattr__(name: str):
    if name in ("plan_mission", "plan_site", "Plan"):
        from mission import plan

        return getattr(plan, name)
    raise AttributeError(f"module 'mission' has no attribute {name!r}")


__all__ = ["plan_mission", "plan_site", "Plan"]
