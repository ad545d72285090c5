"""The site: what a site is, read from its files (the lowest wing: it imports no other).

- ``config``: the site file's models and its loading (``load_site``: validated, every error
  naming the file, key and id); ``measure`` and ``units``: what a point measures, in which unit;
- ``schedule``: when patrols run, in the site's time zone; ``factsheets``: a vehicle against the site;
- ``nodes``: the ids of the nodes of a robot's orders, and a robot's progress as kept (``RobotRow``);
- ``sitegen``: generated sites (tests, benchmarks); ``text``: text as it enters and leaves.

All pure but for the reading of files in ``config`` and the writing in ``sitegen``.
"""
