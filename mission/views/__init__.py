"""What people look at: the wing that turns plans, records and readings into pictures, pages and views.

- ``figures``: the drawings (matplotlib); ``pictures``: a plan's pictures, drawn on the workers;
  ``outputs``: what ``patrol plan`` leaves in its folder (plan.json and its pictures), written whole;
- ``report``: a mission's report (report.html, report.pdf, results.csv, map.png, trends.png);
- ``live``: the live view of a site (Foxglove); ``warmup``: the worker processes readied once.

Above the service, the audit and the results (it reads what they keep), below the simulation and
the CLI.
"""
