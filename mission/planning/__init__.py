"""From a site to a Plan: the cost matrices and the order of the stops (``ordering``, ``vrp``
with OR-Tools / PyVRP), the improved-A* legs between them (``legs``), the chained, smoothed and
time-parameterised routes and the Plan value (``plan``: ``plan_site``, ``plan_mission``), and the
worker processes the timing runs on (``workers``).

Below the service and the audit, above ``vda``, ``traffic`` and ``site``. Pure computation (the
workers aside); nothing here talks to a robot.
"""
