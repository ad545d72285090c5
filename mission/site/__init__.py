"""The site: what a site is, read from its files (the lowest wing: it imports no other).

- ``models``: what a site is, the site file's frozen models and the loaded ``Site``; ``measure``
  and ``units``: what a point measures, in which unit;
- ``loading``: a site file read, validated and checked against its map (``load_site``: every
  error naming the file, key and id), its grids made, and made again for run-time blockages;
- ``cache``: what a map costs to derive, kept between runs: the keys and the checks of what is
  read back (pure), and ``cache_files``, the folder, entries written whole, the bound;
- ``schedule``: when patrols run, in the site's time zone; ``factsheets``: a vehicle against the site;
- ``nodes``: the ids of the nodes of a robot's orders, and a robot's progress as kept (``RobotRow``);
- ``sitegen``: generated sites (tests, benchmarks), ``yards``: yards of other layouts (fuzzing);
  ``text``: text as it enters and leaves.

The core is pure (``models`` and the rest: values in, values out, but for the host's time zone
read by ``models.site_zone``); the adapters are the reading of files in ``loading`` and
``cache_files`` (which also writes the cache) and the writing in ``sitegen`` and ``yards``. It may import ``planner`` (maps, grids, polygons, motion limits), never
another wing of ``mission``, nor ``transport``.
"""
