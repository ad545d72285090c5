"""What people look at: the wing that turns plans, records and readings into pages and files.

- ``report``: a mission's report (report.html, report.pdf, results.csv, map.png, trends.png),
  built from the state file and the mission's record; written whole or not at all.

It sits above the service, the audit and the results (it reads what they keep) and below the
CLI; nothing below it imports it (``pyproject.toml``'s import contracts). The plan's pictures,
the Foxglove scene and the live view are to follow it here (issue 35).
"""
