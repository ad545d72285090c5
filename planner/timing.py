"""Time along a smooth route: TOPP-RA per rest-to-rest leg, in-place turns and dwells between.

Each leg is a 1-DOF TOPP-RA problem in arc length s (the path is q(s) = s, so q' = 1, q'' = 0
and the joint velocity and acceleration are the robot's speed v = ds/dt and tangential
acceleration a = d2s/dt2):

    |v| <= v_lim(s) = min(vmax, v_narrow(clearance(s)), sqrt(alat_max / |kappa(s)|))
    -bmax <= a <= amax

(``JointVelocityConstraintVarying`` and ``JointAccelerationConstraint``), rest to rest,
``ParametrizeConstAccel``. TOPP-RA enforces the limits at its gridpoints and the parametrizer
keeps a constant between them, so v^2 is linear in s between two gridpoints. The limit handed to
TOPP-RA at a gridpoint is therefore the minimum of v_lim over the two intervals beside it: v then
stays below v_lim everywhere, not only at the gridpoints. The gridpoints include every joint of
line and curve and every boundary of a narrow-passage zone.

Narrow passages: below ``narrow_clearance_m`` of clearance the speed limit falls linearly with
the clearance, from vmax down to ``narrow_speed_min`` where the clearance equals the radius.
"""

from __future__ import annotations

import functools
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numba import njit

from planner.errors import ConfigError, PlanningError
from planner.smooth import Leg, SmoothRoute

logging.getLogger("toppra").setLevel(logging.ERROR)

_LINE_GRID_M = 0.25  # gridpoint spacing where the limit is constant
_VARYING_GRID_M = 0.1  # gridpoint spacing in curves and narrow zones
STILL_M = 1e-3  # a leg shorter than this is no motion (gridpoints closer than it are merged: it would have one)
_MIN_GRIDPOINTS = 40  # rest to rest: the speed-up / brake switch falls within 1/40 of the leg


@dataclass(frozen=True)
class MotionLimits:
    """A robot's motion limits. vmax m/s; amax (speeding up) and bmax (braking, given positive)
    m/s^2; alat_max m/s^2 lateral; yaw_rate_max rad/s for in-place turns; radius m; below
    narrow_clearance_m of clearance the speed falls linearly to narrow_speed_min m/s."""

    vmax: float
    amax: float
    bmax: float
    alat_max: float
    yaw_rate_max: float
    radius: float = 0.0
    narrow_clearance_m: float = 1.0
    narrow_speed_min: float = 0.2
    speed_zones: tuple = ()  # ((polygon, max_speed), ...): the speed is capped wherever the footprint overlaps one

    def __post_init__(self) -> None:
        for name in ("vmax", "amax", "bmax", "alat_max", "yaw_rate_max", "narrow_speed_min"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"{name} must be a positive number, got {value!r}")
        if not math.isfinite(self.radius) or self.radius < 0:
            raise ConfigError(f"radius must be >= 0 m, got {self.radius!r}")
        if self.narrow_speed_min > self.vmax:
            raise ConfigError(f"narrow_speed_min ({self.narrow_speed_min}) must not exceed vmax ({self.vmax})")


def rest_to_rest_s(length_m, vmax: float, amax: float, bmax: float):
    """The straight-line motion model: time to drive ``length_m`` from rest to rest under
    (vmax, amax, bmax), trapezoidal, or triangular when too short to reach vmax (what TOPP-RA
    gives on a straight leg with no other limit). Works on arrays; inf stays inf."""
    d = np.asarray(length_m, dtype=float)
    ramp = vmax * vmax / (2 * amax) + vmax * vmax / (2 * bmax)
    with np.errstate(invalid="ignore"):
        trapezoid = d / vmax + vmax / (2 * amax) + vmax / (2 * bmax)
        peak = np.sqrt(2 * np.maximum(d, 0.0) * amax * bmax / (amax + bmax))
        triangle = peak / amax + peak / bmax
    out = np.where(d >= ramp, trapezoid, triangle)
    return float(out) if out.ndim == 0 else out


def speed_limits(leg: Leg, limits: MotionLimits) -> dict[str, np.ndarray]:
    """Per sample of ``leg``: the limits 'vmax', 'narrow', 'lateral' and their minimum 'v_lim'."""
    n = len(leg.s)
    vmax = np.full(n, limits.vmax)
    span = limits.narrow_clearance_m - limits.radius
    if span > 0:
        frac = np.clip((leg.clearance - limits.radius) / span, 0.0, 1.0)
        narrow = limits.narrow_speed_min + (limits.vmax - limits.narrow_speed_min) * frac
    else:
        narrow = vmax.copy()
    with np.errstate(divide="ignore"):
        lateral = np.where(np.abs(leg.kappa) > 1e-12, np.sqrt(limits.alat_max / np.abs(leg.kappa)), np.inf)
    zones = _zone_caps(leg, limits)
    return {"vmax": vmax, "narrow": narrow, "lateral": lateral, "zones": zones,
            "v_lim": np.minimum(np.minimum(np.minimum(vmax, narrow), lateral), zones)}


def _zone_caps(leg: Leg, limits: MotionLimits) -> np.ndarray:
    """Per sample: the lowest max_speed of the speed zones the footprint (a disc of the robot's
    radius) overlaps there, inf where it overlaps none."""
    from planner.polygons import distance

    cap = np.full(len(leg.s), np.inf)
    for polygon, max_speed in limits.speed_zones:
        over = distance(polygon, leg.x, leg.y) <= limits.radius
        cap[over] = np.minimum(cap[over], max_speed)
    return cap


def _gridpoints(leg: Leg, limits: MotionLimits, caps: np.ndarray) -> np.ndarray:
    """The TOPP-RA gridpoints of a leg; ``caps``: the speed zones' cap per sample (``_zone_caps``)."""
    length = leg.length_m
    varying = (np.abs(leg.kappa) > 1e-12) | (leg.clearance < limits.narrow_clearance_m)
    zone_edges = leg.s[1:][np.diff(varying.astype(np.int8)) != 0]
    if limits.speed_zones:  # both samples beside each speed-zone boundary are gridpoints
        change = np.nonzero(caps[1:] != caps[:-1])[0]
        zone_edges = np.concatenate([zone_edges, leg.s[change], leg.s[change + 1]])
    n_uniform = max(_MIN_GRIDPOINTS, int(math.ceil(length / _LINE_GRID_M)) + 1)
    # points closer than 1 mm, or an eighth of a leg of a few mm, are merged (they make TOPP-RA's
    # steps ill-conditioned); the uniform ones are spaced over that, so that a leg of a few
    # centimetres keeps its gridpoints (TOPP-RA needs 3 at least, or it cannot start from rest)
    merge = min(STILL_M, length / 8)
    n_uniform = min(n_uniform, math.ceil(length / merge))
    pts = [np.linspace(0.0, length, n_uniform), leg.knots, zone_edges]
    if varying.any():
        vs = leg.s[varying]
        keep = np.concatenate([[True], np.diff(np.floor(vs / _VARYING_GRID_M)) != 0])
        pts.append(vs[keep])
    grid = np.unique(np.clip(np.concatenate(pts), 0.0, length))
    keep = np.concatenate([[True], np.diff(grid) > merge])
    grid = grid[keep]
    grid[-1] = length
    return grid


def _interval_limits(leg: Leg, v_lim: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Limit at each gridpoint: the minimum of v_lim over the samples of the two intervals beside it."""
    idx = np.searchsorted(leg.s, grid)  # first sample at or after each gridpoint
    idx = np.clip(idx, 0, len(leg.s) - 1)
    n = len(grid)
    interval = _interval_min(np.ascontiguousarray(v_lim, dtype=np.float64), idx)
    at = np.empty(n)
    at[0], at[-1] = interval[0], interval[-1]
    at[1:-1] = np.minimum(interval[:-1], interval[1:])
    return at


@njit(cache=True)
def _interval_min(v_lim, idx):
    """The least of v_lim over each interval's samples, and the sample before it (the limit is
    linear in between)."""
    out = np.empty(len(idx) - 1)
    for i in range(len(idx) - 1):
        lo = max(idx[i] - 1, 0)
        hi = min(idx[i + 1] + 1, len(v_lim))
        m = v_lim[lo]
        for j in range(lo + 1, hi):
            m = min(m, v_lim[j])
        out[i] = m
    return out


@dataclass(frozen=True, eq=False)
class LegProfile:
    """A timed leg: ``trajectory(t, order)`` gives s, v or a at times t in [0, duration]."""

    leg: Leg
    duration: float
    trajectory: object | None  # toppra's parametrized path; None for a zero-length leg
    gridpoints: np.ndarray
    limits: dict[str, np.ndarray]

    def sample(self, t: np.ndarray):
        """(s, v, a) at leg-local times t."""
        if self.trajectory is None:
            z = np.zeros(len(t))
            return z, z, z
        t = np.clip(t, 0.0, self.duration)
        s, v, a = _evaluated(self.trajectory, t)
        s, v = np.clip(s, 0.0, self.leg.length_m), np.maximum(v, 0.0)
        done = t >= self.duration - 1e-9  # (times summed along the route round in the last bits)
        v[(t <= 0.0) | done] = 0.0  # rest to rest: exactly at rest at both ends
        s[done] = self.leg.length_m
        return s, v, a


def _evaluated(traj, t: np.ndarray):
    """(s, v, a) of TOPP-RA's ``ParametrizeConstAccel`` at times t (Shape (T,)): what
    ``traj(t, 0)``, ``traj(t, 1)`` and ``traj(t, 2)`` give, their shared step (where in which
    interval each time falls) done once and over arrays rather than time by time."""
    ts, us, vel, ss = traj._ts, traj._us, traj._velocities, traj._ss
    idx = np.searchsorted(ts, t, side="right") - 1
    idx[idx == len(us)] -= 1
    dt = t - ts[idx]
    u = us[idx]
    sd = vel[idx] + dt * u
    s = ss[idx] + dt * vel[idx] + 0.5 * dt ** 2 * u
    d1 = traj._path(s, 1)[:, 0]
    return traj._path(s)[:, 0], d1 * sd, traj._path(s, 2)[:, 0] * sd ** 2 + d1 * u


def _problem(leg: Leg, limits: MotionLimits, where: str) -> tuple[dict, np.ndarray, np.ndarray]:
    """The leg's TOPP-RA problem: its ``speed_limits``, its gridpoints and the limit at each."""
    lims = speed_limits(leg, limits)
    if lims["v_lim"].min() <= 0.0:
        raise PlanningError(f"{where}: the speed limit is zero at s = {leg.s[np.argmin(lims['v_lim'])]:.2f} m")
    grid = _gridpoints(leg, limits, lims["zones"])
    if len(grid) < 3:  # (cannot happen for a leg over STILL_M; said by name rather than as an IndexError)
        raise PlanningError(f"{where}: the {leg.length_m * 1000:.1f} mm leg has {len(grid)} gridpoints, too few to time")
    return lims, grid, _interval_limits(leg, lims["v_lim"], grid)


@njit(cache=True)
def _greedy_s(grid, vlim, amax, bmax):
    """Rest to rest along gridpoints ``grid`` under speed limits ``vlim``: the controllable sets
    backwards (x = v^2 at most vlim^2 and what braking at bmax can bring to rest), the greedy
    step forwards (at most amax), each interval at constant acceleration."""
    n = grid.shape[0]
    reach = np.empty(n)
    reach[n - 1] = 0.0
    for i in range(n - 2, -1, -1):
        reach[i] = min(vlim[i] * vlim[i], reach[i + 1] + 2.0 * (grid[i + 1] - grid[i]) * bmax)
    t, x = 0.0, 0.0
    for i in range(n - 1):
        ds = grid[i + 1] - grid[i]
        nxt = max(min(x + 2.0 * ds * amax, reach[i + 1]), 0.0)
        speed = math.sqrt(x) + math.sqrt(nxt)
        if speed <= 0.0:  # (a leg too short to move along at all: TOPP-RA fails on it too)
            return np.inf
        t += 2.0 * ds / speed
        x = nxt
    return t


def drive_s(leg: Leg, limits: MotionLimits, where: str = "leg") -> float:
    """The duration ``time_leg`` finds for ``leg``, without TOPP-RA: on a path that is its own
    arc length, TOPP-RA's problem has the closed form of ``_greedy_s`` (the same gridpoints and
    limits; they agree to TOPP-RA's solver tolerance, 1e-7 typically and 1e-5 at most in the
    tests), about 15x faster. For what a leg costs the ordering."""
    if leg.length_m < STILL_M:
        return 0.0
    _, grid, vlim = _problem(leg, limits, where)
    return float(_greedy_s(grid, vlim, float(limits.amax), float(limits.bmax)))


@functools.cache
def _toppra():
    """TOPP-RA, imported when the first leg is timed: it imports matplotlib's pyplot and scipy's
    interpolation (0.9 s), which a command that times nothing (``patrol missions``, ``patrol
    records``, the console) does not need, though it imports the planner's values."""
    import toppra
    import toppra.algorithm
    import toppra.constraint

    return toppra


@functools.cache
def _grid_velocity():
    """``_GridVelocity`` on TOPP-RA's ``JointVelocityConstraintVarying`` (made at first use)."""
    return type("_GridVelocity", (_GridVelocity, _toppra().constraint.JointVelocityConstraintVarying), {})


class _GridVelocity:
    """``JointVelocityConstraintVarying`` (``_grid_velocity`` puts it under it) with the limit a
    step function of s: ``vlim[i]`` from gridpoint ``grid[i]`` on (Shape (N,) both). Its
    parameters are computed in one go over the gridpoints rather than by a call per gridpoint:
    the same numbers."""

    def __init__(self, grid: np.ndarray, vlim: np.ndarray):
        self.grid, self.vlim = grid, vlim
        super().__init__(self._at)

    def _at(self, s):
        """(dof, 2) = [[-v, v]] at one s, as the parent asks."""
        return self._many(np.array([s], dtype=float))[0]

    def _many(self, ss: np.ndarray) -> np.ndarray:
        """Shape (len(ss), 1, 2): [[-v, v]] at each s (the gridpoint at or just before it)."""
        v = self.vlim[np.minimum(np.searchsorted(self.grid, ss - 1e-9), len(self.grid) - 1)]
        return np.stack([-v, v], axis=1)[:, None, :]

    def compute_constraint_params(self, path, gridpoints):
        if path.dof != self.get_dof():
            raise ValueError(f"wrong dimension: constraint dof {self.get_dof()} against path dof {path.dof}")
        from toppra.constraint.linear_joint_velocity import _create_velocity_constraint_varying

        _, _, xbound_ = _create_velocity_constraint_varying(path(gridpoints, 1), self._many(np.asarray(gridpoints, dtype=float)))
        xbound = np.array(xbound_)
        xbound[:, 0] = xbound_[:, 1]
        xbound[:, 1] = -xbound_[:, 0]
        return None, None, None, None, None, None, xbound


@functools.lru_cache(maxsize=16)
def _acceleration(amax: float, bmax: float):
    """-bmax <= a <= amax as TOPP-RA's constraint, one object per pair of limits: it keeps no
    state between problems, and making one formats its limits as text (a millisecond a leg)."""
    return _toppra().constraint.JointAccelerationConstraint(np.array([[-bmax, amax]]))


def time_leg(leg: Leg, limits: MotionLimits, where: str = "leg") -> LegProfile:
    """Time-optimal rest-to-rest motion along ``leg``. Raises PlanningError with TOPP-RA's return
    code and ``where`` if the problem has no solution."""
    if leg.length_m < STILL_M:
        return LegProfile(leg, 0.0, None, np.array([0.0]), speed_limits(leg, limits))
    lims, grid, vlim = _problem(leg, limits, where)
    length = leg.length_m
    toppra = _toppra()
    path = toppra.SplineInterpolator([0.0, length], [[0.0], [length]])

    constraints = [_grid_velocity()(grid, vlim), _acceleration(float(limits.amax), float(limits.bmax))]
    algo = toppra.algorithm.TOPPRA(constraints, path, gridpoints=grid, parametrizer="ParametrizeConstAccel")
    traj = algo.compute_trajectory(0.0, 0.0)
    if traj is None or not math.isfinite(traj.duration):
        code = algo.problem_data.return_code
        raise PlanningError(f"{where}: TOPP-RA could not parameterise the {length:.2f} m leg: {code.value} ({code.name})")
    return LegProfile(leg, float(traj.duration), traj, grid, lims)


# --- a whole route: legs, turns, dwells ------------------------------------------------------------
@dataclass(frozen=True)
class Stop:
    """Where a route ends: an id, the dwell in seconds, and the heading to face there (None:
    keep the arrival heading)."""

    id: str
    dwell_s: float = 0.0
    yaw: float | None = None


@dataclass(frozen=True)
class StopTime:
    """When the robot is at a stop: arrival (ETA), in-place turn to its heading, dwell, a wait
    (to let another robot pass), departure = eta + turn + dwell + wait; ``s_m`` how far along
    the route (metres) the stop lies."""

    id: str
    x: float
    y: float
    eta_s: float
    turn_s: float
    dwell_s: float
    depart_s: float
    wait_s: float = 0.0
    s_m: float = 0.0


@dataclass(frozen=True, eq=False)
class Trajectory:
    """Samples at a fixed dt: t s, x/y m, yaw rad in [-pi, pi), v m/s, a m/s^2, s m (all Shape (T,))."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    a: np.ndarray
    s: np.ndarray
    dt: float


@dataclass(frozen=True, eq=False)
class TimedRoute:
    """The timeline (one StopTime per stop), the sampled trajectory, and the timed legs."""

    stops: tuple[StopTime, ...]
    trajectory: Trajectory
    profiles: tuple[LegProfile, ...]
    leg_offsets_s: np.ndarray = field(repr=False)  # route arc length at the start of each profile
    duration_s: float = 0.0
    length_m: float = 0.0


def with_wait(timed: TimedRoute, stop_index: int, wait_s: float) -> TimedRoute:
    """``timed`` with the robot waiting ``wait_s`` more seconds (rounded up to whole samples)
    before it leaves stop ``stop_index`` (-1: before it leaves its start); everything after
    moves later by that much."""
    traj = timed.trajectory
    n = int(math.ceil(wait_s / traj.dt - 1e-9))
    if n <= 0:
        return timed
    delay = n * traj.dt
    depart = timed.stops[stop_index].depart_s if stop_index >= 0 else 0.0
    cut = int(np.searchsorted(traj.t, depart + 1e-9))  # samples up to the departure stay
    hold = {k: np.full(n, getattr(traj, k)[cut - 1]) for k in ("x", "y", "yaw", "s")}
    fields = {}
    for k in ("x", "y", "yaw", "s"):
        fields[k] = np.concatenate([getattr(traj, k)[:cut], hold[k], getattr(traj, k)[cut:]])
    for k in ("v", "a"):
        fields[k] = np.concatenate([getattr(traj, k)[:cut], np.zeros(n), getattr(traj, k)[cut:]])
    t = np.concatenate([traj.t[:cut], traj.t[cut - 1] + traj.dt * np.arange(1, n + 1), traj.t[cut:] + delay])
    stops = list(timed.stops)
    if stop_index >= 0:
        st = stops[stop_index]
        stops[stop_index] = replace(st, wait_s=st.wait_s + delay, depart_s=st.depart_s + delay)
    for j in range(stop_index + 1, len(stops)):
        stops[j] = replace(stops[j], eta_s=stops[j].eta_s + delay, depart_s=stops[j].depart_s + delay)
    new = Trajectory(t=t, dt=traj.dt, **fields)
    return replace(timed, stops=tuple(stops), trajectory=new, duration_s=timed.duration_s + delay)


def _wrap(a):
    return (np.asarray(a) + math.pi) % (2.0 * math.pi) - math.pi


def _turn(yaw0: float, yaw1: float, limits: MotionLimits) -> tuple[float, float]:
    """(signed shortest rotation, its duration at yaw_rate_max)."""
    delta = float(_wrap(yaw1 - yaw0))
    return delta, abs(delta) / limits.yaw_rate_max


def leg_seconds(route: SmoothRoute, stop: Stop, limits: MotionLimits, start_yaw: float | None = None) -> float:
    """What one stop-to-stop route adds to a timeline, as ``time_route`` counts it: the in-place
    turn onto each of its legs, the legs driven rest to rest (``drive_s``: TOPP-RA's time), the
    turn to the stop's heading and the dwell there (without sampling the trajectory)."""
    t, yaw = 0.0, start_yaw
    for j, leg in enumerate(route.legs):
        if leg.length_m < STILL_M:
            continue
        if yaw is not None:
            t += _turn(yaw, float(leg.heading[0]), limits)[1]
        t += drive_s(leg, limits, f"route to stop {stop.id!r}, leg {j}")
        yaw = float(leg.heading[-1])
    if stop.yaw is not None and yaw is not None:
        t += _turn(yaw, stop.yaw, limits)[1]
    return t + stop.dwell_s


def time_route(
    routes: Sequence[SmoothRoute],
    stops: Sequence[Stop],
    limits: MotionLimits,
    start_yaw: float | None = None,
    dt: float = 0.1,
    cache: dict | None = None,
) -> TimedRoute:
    """Chain ``routes[i]`` (from the previous stop, or the start, to ``stops[i]``): turn in place
    to each leg's heading, drive it (TOPP-RA), at each stop turn to its heading, dwell, go on.
    ``cache``: Leg -> LegProfile of legs timed before (the same leg object is not timed again;
    new ones are added)."""
    if len(routes) != len(stops):
        raise PlanningError(f"{len(routes)} routes for {len(stops)} stops: need one route per stop")
    if not dt > 0:
        raise ConfigError(f"dt must be > 0 s, got {dt!r}")
    events = []  # (kind, t0, t1, payload)
    t = 0.0
    s_total = 0.0
    yaw = start_yaw
    profiles, offsets, stop_times = [], [], []
    for i, (route, stop) in enumerate(zip(routes, stops)):
        for j, leg in enumerate(route.legs):
            where = f"route to stop {stop.id!r}, leg {j}"
            if leg.length_m < STILL_M:
                continue
            x0, y0, h0 = float(leg.x[0]), float(leg.y[0]), float(leg.heading[0])
            if yaw is not None:
                delta, dur = _turn(yaw, h0, limits)
                if dur > 0:
                    events.append(("turn", t, t + dur, (x0, y0, yaw, delta, s_total)))
                    t += dur
            prof = cache.get(leg) if cache is not None else None
            if prof is None:
                prof = time_leg(leg, limits, where)
                if cache is not None:
                    cache[leg] = prof
            events.append(("move", t, t + prof.duration, (prof, s_total)))
            profiles.append(prof)
            offsets.append(s_total)
            t += prof.duration
            s_total += leg.length_m
            yaw = float(leg.heading[-1])
        last = route.legs[-1]
        x, y = float(last.x[-1]), float(last.y[-1])
        eta = t
        turn_s = 0.0
        if stop.yaw is not None and yaw is not None:
            delta, turn_s = _turn(yaw, stop.yaw, limits)
            if turn_s > 0:
                events.append(("turn", t, t + turn_s, (x, y, yaw, delta, s_total)))
                t += turn_s
        if stop.yaw is not None:
            yaw = stop.yaw
        if stop.dwell_s > 0:
            events.append(("dwell", t, t + stop.dwell_s, (x, y, yaw if yaw is not None else 0.0, s_total)))
            t += stop.dwell_s
        stop_times.append(StopTime(stop.id, x, y, eta, turn_s, float(stop.dwell_s), t, s_m=s_total))
    traj = _sample(events, t, dt, routes, start_yaw)
    return TimedRoute(tuple(stop_times), traj, tuple(profiles), np.asarray(offsets), t, s_total)


def _sample(events, total: float, dt: float, routes, start_yaw) -> Trajectory:
    n = int(math.floor(total / dt + 1e-9)) + 1
    ts = np.arange(n) * dt
    if total - ts[-1] > 1e-9:
        ts = np.append(ts, total)
    out = {k: np.zeros(len(ts)) for k in ("x", "y", "yaw", "v", "a", "s")}
    first_leg = routes[0].legs[0] if routes else None
    x0 = float(first_leg.x[0]) if first_leg is not None else 0.0
    y0 = float(first_leg.y[0]) if first_leg is not None else 0.0
    out["x"][:], out["y"][:] = x0, y0
    out["yaw"][:] = start_yaw if start_yaw is not None else (float(first_leg.heading[0]) if first_leg is not None else 0.0)
    if events:
        starts = np.array([e[1] for e in events])
        which = np.clip(np.searchsorted(starts, ts, side="right") - 1, 0, len(events) - 1)
        for k, (kind, t0, t1, payload) in enumerate(events):
            sel = which == k
            if not sel.any():
                continue
            local = np.clip(ts[sel] - t0, 0.0, t1 - t0)
            if kind == "move":
                prof, s_off = payload
                s, v, a = prof.sample(local)
                x, y, h = prof.leg.at(s)
                out["x"][sel], out["y"][sel], out["yaw"][sel] = x, y, h
                out["v"][sel], out["a"][sel], out["s"][sel] = v, a, s_off + s
            elif kind == "turn":
                x, y, yaw0, delta, s_off = payload
                frac = local / (t1 - t0)
                out["x"][sel], out["y"][sel], out["yaw"][sel], out["s"][sel] = x, y, yaw0 + delta * frac, s_off
            else:
                x, y, yaw, s_off = payload
                out["x"][sel], out["y"][sel], out["yaw"][sel], out["s"][sel] = x, y, yaw, s_off
    return Trajectory(t=ts, x=out["x"], y=out["y"], yaw=_wrap(out["yaw"]), v=out["v"], a=out["a"], s=out["s"], dt=dt)
