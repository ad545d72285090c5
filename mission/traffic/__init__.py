"""Execution by precedence: robots kept apart by what they really do, not by the clock.

Pure code, no sockets or clocks: ``spaces`` (where two routes come too close), ``precedence``
(who passes each first, gates and marks; acyclic, so no delay can make robots meet or wait for
each other for ever), ``routes`` (gates and marks as VDA 5050 nodes), ``execution`` (the plan's
schedule with no delay; a simulation under delays), ``planning`` (the plan's side: precedence,
rests, the timeline) and ``release`` (the service's side: how far each robot may be released,
who holds whom, when to switch an order). The mission service (``mission.service``) carries the
release out over VDA 5050's base and horizon.
"""
