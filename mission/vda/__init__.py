"""VDA 5050 on the master's side, as values: a robot plan's orders and trajectory messages
(``orders``) and the rules for what a robot's reports mean (``reports``: which states to
believe, one robot one stream, progress reconciled from lastNodeSequenceId).

Pure. Below the planning (which asks for a plan's order nodes), above ``traffic`` and ``site``.
"""
