"""Imported once by the worker processes' fork server (``mission.planning.workers.PRELOAD``): TOPP-RA,
matplotlib and their fonts loaded and used once, so that every worker forked from the server
starts warm. Nothing else imports it.
"""

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

import mission.views.figures  # noqa: F401  (the drawing functions the workers are sent)
from planner.smooth import Leg, SmoothRoute
from planner.timing import MotionLimits, Stop, time_route

_fig = Figure(figsize=(1, 1), dpi=50)
_fig.text(0.1, 0.5, "0 P1", fontsize=6, fontweight="bold")
_fig.text(0.1, 0.2, "P1.1-CB", fontsize=6)
FigureCanvasAgg(_fig).draw()
_s = np.linspace(0.0, 2.0, 21)
_zero = np.zeros_like(_s)
time_route([SmoothRoute((Leg(_s, _s.copy(), _zero, _zero, _zero, _zero + 5.0, np.array([0.0, 2.0])),), np.array([[0.0, 0.0], [2.0, 0.0]]), 0, 0, 0, 0)],
           [Stop("b", 0.0, 0.0)], MotionLimits(1.0, 0.5, 0.5, 1.0, 1.0))
del _fig, _s, _zero
