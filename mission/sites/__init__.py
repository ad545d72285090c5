"""Many substations, one control room (docs/deployment.md).

Each site runs its service and its robots beside a router of its own, every process of the site
under the site's Zenoh namespace (``--namespace``), so a robot id need only be unique within its
site: two sites' ``dog-1`` are two different keys on the wire. The site routers link to the
control room's router; what crosses is what someone asks for. The site's service answers, on
keys of its site, what a control room asks: its status (``patrol/{site}/fleet``) and its
history (``patrol/{site}/history``), and holds a liveliness token (``patrol/{site}/service``).
The site's own store is the one source of both, so a control room that was cut off sees,
once the link is back, everything that happened meanwhile, once.

- ``status``: pure: a site's status and history documents, the control room's view of them;
- ``adapter``: the site's token and queryables, and the control room's questions.
"""
