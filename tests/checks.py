"""Checks shared by several test modules."""

from __future__ import annotations

import numpy as np

from planner.timing import MotionLimits


def check_trajectory(timed, limits: MotionLimits):
    traj = timed.trajectory
    assert np.all(np.diff(traj.t) > 0), "time must be strictly increasing"
    assert np.allclose(np.diff(traj.t)[:-1], traj.dt)
    # limits at every sample, from the leg each sample lies on
    offsets = timed.leg_offsets_s
    moving = traj.v > 1e-9
    for i in np.nonzero(moving)[0]:
        k = int(np.searchsorted(offsets, traj.s[i], side="right") - 1)
        prof = timed.profiles[k]
        local = traj.s[i] - offsets[k]
        v_lim = np.interp(local, prof.leg.s, prof.limits["v_lim"])
        kappa = np.interp(local, prof.leg.s, prof.leg.kappa)
        assert traj.v[i] <= v_lim * 1.01 + 1e-9, f"v {traj.v[i]:.4f} > limit {v_lim:.4f} at s = {traj.s[i]:.2f}"
        assert traj.v[i] ** 2 * abs(kappa) <= limits.alat_max * 1.03 + 1e-9
    assert traj.a.min() >= -limits.bmax * 1.01 and traj.a.max() <= limits.amax * 1.01
    assert traj.v.max() <= limits.vmax * 1.01
    # s grows as v says: ds = (v0 + v1)/2 dt for piecewise-constant acceleration (up to switches)
    ds = np.diff(traj.s)
    assert np.all(ds >= -1e-9)
    assert np.abs(ds - 0.5 * (traj.v[1:] + traj.v[:-1]) * np.diff(traj.t)).max() < 0.01
    # the positions follow the path: a chord is never longer than the arc
    chord = np.hypot(np.diff(traj.x), np.diff(traj.y))
    assert np.all(chord <= ds + 1e-6)
    # at rest at every stop, from arrival to departure
    for st in timed.stops:
        during = (traj.t >= st.eta_s - 1e-9) & (traj.t <= st.depart_s + 1e-9)
        assert np.all(traj.v[during] == 0.0)
        near = np.argmin(np.abs(traj.t - st.eta_s))  # at most dt/2 before arrival, braking at <= bmax
        assert traj.v[near] <= 0.5 * limits.bmax * traj.dt * 1.01 + 1e-6
