"""Pictures people would rather look at than read: maps with routes, search footprints, stops.

Everything here writes PNG files with matplotlib's Agg backend (no display needed). Inputs are
values (grids, cell paths); nothing here plans.
"""

from __future__ import annotations

import functools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.patches  # noqa: E402
import matplotlib.ticker  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Patch  # noqa: E402

from planner.grid import Grid  # noqa: E402


def _map_axes(grid: Grid, title: str, inflated: Grid | None = None):
    w_m, h_m = grid.size_m
    aspect = h_m / w_m if w_m else 1.0
    width_in = 10.0
    fig, ax = plt.subplots(figsize=(width_in, max(3.0, min(14.0, width_in * aspect + 0.8))), dpi=120)
    ox, oy, _ = grid.origin
    rgb, (rows, cols) = map_image(grid.occ, inflated.occ if inflated is not None else None)
    padded = (ox, ox + cols * grid.resolution, oy + h_m - rows * grid.resolution, oy + h_m)  # (a block-padded image: a little wider)
    ax.imshow(rgb, extent=padded, origin="upper", interpolation="nearest")
    extent = (ox, ox + w_m, oy, oy + h_m)
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    return fig, ax, extent


MAP_PX = 2400  # the map's picture, at most this many pixels on its long side (the figure is 1200 wide)


def map_image(occ: np.ndarray, inflated: np.ndarray | None = None, max_px: int = MAP_PX):
    """The map as an RGB uint8 image at the picture's resolution, not the grid's: blocks of
    cells pooled so that a block with any blocked cell is drawn blocked (a wall one cell thick
    stays), and ((rows, cols) in cells the image covers, padding included)."""
    f = max(1, -(-max(occ.shape) // max_px))
    rows, cols = -(-occ.shape[0] // f) * f, -(-occ.shape[1] // f) * f

    def pooled(a):
        if f == 1:
            return a
        padded = np.zeros((rows, cols), dtype=bool)
        padded[:a.shape[0], :a.shape[1]] = a
        # (the rows of each block or-ed, then its columns: what .any over the blocks' axes
        # gives, which numpy reduces element by element, about ten times slower)
        lines = functools.reduce(np.logical_or, (padded[i::f] for i in range(f)))
        return functools.reduce(np.logical_or, (lines[:, j::f] for j in range(f)))

    blocked = pooled(occ)
    rgb = np.full((*blocked.shape, 3), 255, dtype=np.uint8)
    if inflated is not None:
        rgb[pooled(inflated)] = 217  # inflation band: blocked for the robot's centre
    rgb[blocked] = 38
    return rgb, (rows, cols)


def draw_route(
    path,
    grid: Grid,
    cells: np.ndarray,
    title: str,
    visited: np.ndarray | None = None,
    inflated: Grid | None = None,
) -> Path:
    """Map, expanded/generated cells (if ``visited`` is given), the cell path, start and goal.

    cells: Shape (N, 2) (col, row) on ``grid``. visited: Shape (rows, cols), 1 generated,
    2 expanded. Written to ``path`` atomically.
    """
    fig, ax, extent = _map_axes(grid, title, inflated)
    if visited is not None:
        overlay = np.zeros((*visited.shape, 4))
        overlay[visited == 1] = (0.55, 0.75, 1.0, 0.35)
        overlay[visited == 2] = (0.2, 0.45, 0.95, 0.45)
        ax.imshow(overlay, extent=extent, origin="upper", interpolation="nearest")
    x, y = grid.cell_to_world(cells[:, 0], cells[:, 1])
    ax.plot(x, y, color="#d62728", lw=1.8, label=f"path ({len(cells)} cells)")
    ax.plot(x[0], y[0], "o", color="#2ca02c", ms=8, label="start")
    ax.plot(x[-1], y[-1], "*", color="#ff7f0e", ms=13, label="goal")
    if visited is not None:
        ax.plot([], [], "s", color=(0.2, 0.45, 0.95), alpha=0.6, label=f"expanded ({int((visited == 2).sum())})")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.85)
    return _save(fig, path)


def draw_day(path, rows, title: str) -> Path:
    """A day's fleet timeline: rows (label, stop_times in seconds since midnight, start in
    seconds since midnight); driving, turning, inspecting and waiting. Only the hours with
    patrols are drawn: patrols more than two hours apart go in panels of their own, each
    spanning whole hours, so a 5-minute patrol is still a bar one can read."""
    spans = _busy_spans(rows)
    widths = [hi - lo for lo, hi in spans]
    fig, axes = plt.subplots(1, len(spans), figsize=(12, 1.4 + 0.5 * max(1, len(rows))), dpi=120, sharey=True,
                             gridspec_kw={"width_ratios": widths, "wspace": 0.06}, squeeze=False)
    axes = axes[0]
    h = 1 / 3600.0
    for ax, (lo, hi) in zip(axes, spans):
        for k, (label, stops, start) in enumerate(rows):
            y = len(rows) - 1 - k
            end = stops[-1].depart_s if stops else start
            ax.barh(y, (end - start) * h, left=start * h, height=0.5, color="#aec7e8")
            for st in stops:
                ax.barh(y, st.turn_s * h, left=st.eta_s * h, height=0.5, color="#7f7f7f")
                ax.barh(y, st.dwell_s * h, left=(st.eta_s + st.turn_s) * h, height=0.5, color="#ff7f0e")
                ax.barh(y, st.wait_s * h, left=(st.eta_s + st.turn_s + st.dwell_s) * h, height=0.5, color="#d62728")
        ax.set_xlim(lo, hi)
        ticks = np.arange(lo, hi + 1e-9, 0.25 if hi - lo <= 2 else (0.5 if hi - lo <= 5 else 1))
        ax.set_xticks(ticks)
        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda t, _p: f"{int(t) % 24:02d}:{int(round(t % 1 * 60)):02d}"))
        ax.tick_params(axis="x", labelsize=7, rotation=45)
        ax.grid(axis="x", color="#dddddd", lw=0.6)
        ax.set_xlabel("time of day", fontsize=8)
    axes[0].set_yticks(range(len(rows)))
    axes[0].set_yticklabels([r[0] for r in reversed(rows)])
    fig.suptitle(title)
    handles = [Patch(color=c, label=l) for c, l in (("#aec7e8", "driving"), ("#7f7f7f", "turning"), ("#ff7f0e", "inspecting"),
                                                    ("#d62728", "waiting"))]
    axes[-1].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    return _save(fig, path)


def _busy_spans(rows, gap_h: float = 2.0) -> list[tuple[int, int]]:
    """Whole-hour spans (h, h) that cover the rows' patrols; patrols more than ``gap_h`` hours
    apart get spans of their own."""
    if not rows:
        return [(0, 24)]
    h = 1 / 3600.0
    intervals = sorted((start * h, (stops[-1].depart_s if stops else start) * h) for _l, stops, start in rows)
    merged = [list(intervals[0])]
    for a, b in intervals[1:]:
        if a - merged[-1][1] > gap_h:
            merged.append([a, b])
        else:
            merged[-1][1] = max(merged[-1][1], b)
    return [(int(np.floor(a)), max(int(np.floor(a)) + 1, int(np.ceil(b - 1e-9)))) for a, b in merged]


def _save(fig, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.png")
    try:
        fig.savefig(tmp, bbox_inches=_tight_box(fig))
        tmp.replace(path)
    finally:
        plt.close(fig)
        tmp.unlink(missing_ok=True)
    return path


def _tight_box(fig):
    """The box ``savefig(bbox_inches="tight")`` crops to, found with the figure's images hidden
    (or "tight" itself for a figure without images or with a layout engine). To find the box,
    savefig lays the figure out once without rendering, and then draws it; laying out still
    resamples every image, the map's 2000 x 1334 pixels on plan.png. An image clipped to its
    axes cannot widen the box, so without it the box is the same, and savefig given a box
    skips that pass: the same file, one resampling fewer."""
    images = [im for ax in fig.axes for im in ax.images if im.get_visible()]
    if not images or fig.get_layout_engine() is not None or not all(im.get_clip_on() for im in images):
        return "tight"
    for im in images:
        im.set_visible(False)
    try:
        fig.draw_without_rendering()
        box = fig.get_tightbbox()
    finally:
        for im in images:
            im.set_visible(True)
    return box.padded(matplotlib.rcParams["savefig.pad_inches"])


ROBOT_COLOURS = ("#1f77b4", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f")


def _joined(parts) -> np.ndarray:
    """Arrays one after the other, a NaN between them: one line drawn in pieces, one artist."""
    parts = [np.append(np.asarray(p, dtype=float), np.nan) for p in parts]
    return np.concatenate(parts) if parts else np.array([])


def _draw_routes(ax, routes, colour: str, label: str, mark_curves: bool) -> None:
    """Each robot's routes as one line (legs apart by gaps), its in-place turns as one set of
    hollow squares; with ``mark_curves``, the rounded corners in red."""
    legs = [leg for r in routes for leg in r.legs]
    if not legs:
        return
    ax.plot(_joined(leg.x for leg in legs), _joined(leg.y for leg in legs), color=colour, lw=2.0, label=label)
    if mark_curves:
        curved = [np.abs(leg.kappa) > 1e-9 for leg in legs]
        ax.plot(_joined(np.where(c, leg.x, np.nan) for c, leg in zip(curved, legs)),
                _joined(np.where(c, leg.y, np.nan) for c, leg in zip(curved, legs)), color="#d62728", lw=2.4)
    turns = [(leg.x[0], leg.y[0]) for r in routes for leg in r.legs[1:]]
    if turns:
        tx, ty = zip(*turns)
        ax.plot(tx, ty, "s", mfc="none", mec=colour, ms=8, mew=1.6, ls="none")


def _draw_stops(ax, stops, colour: str, arrow_m: float = 2.0, labels: bool = True) -> None:
    """Stops in order: a disc each (one set of markers), its number on it, and the heading the
    robot inspects in as an arrow (one quiver); its id beside it unless ``labels`` is False
    (``_stop_labels`` then places the ids of all robots' stops together)."""
    if not stops:
        return
    xs = np.array([st[1] for st in stops])
    ys = np.array([st[2] for st in stops])
    headed = [(st[1], st[2], st[3]) for st in stops if len(st) > 3]
    if headed:
        hx, hy, yaw = (np.array(v) for v in zip(*headed))
        ax.quiver(hx, hy, arrow_m * np.cos(yaw), arrow_m * np.sin(yaw), angles="xy", scale_units="xy", scale=1.0, color="k",
                  width=0.0022, headwidth=4.5, headlength=5, headaxislength=4.5, zorder=6)
    ax.plot(xs, ys, "o", color=colour, ms=STOP_PT, mec="k", alpha=0.9, ls="none", zorder=5)
    for i, (_label, x, y, *_yaw) in enumerate(stops, start=1):
        ax.text(x, y, str(i), ha="center", va="center", fontsize=6.5, fontweight="bold", color="white", zorder=6)
    if labels:
        _stop_labels(ax, [(label, x, y) for label, x, y, *_yaw in stops])


STOP_PT = 11  # a stop's disc, points across
LABEL_PT = 6  # a stop id's font size


def _stop_labels(ax, stops) -> int:
    """Each stop's id beside its disc, where it fits: a label that would cover another label or
    the middle of another stop's disc (its number) is left out (on a crowded map the discs keep their numbers, and the ids
    that can be read are drawn). ``stops``: (label, x, y) in the order to place them. Returns
    how many were drawn."""
    from matplotlib.transforms import offset_copy

    if not stops:
        return 0
    ax.apply_aspect()  # (the axes' box as it will be drawn: an image keeps its aspect)
    px = ax.figure.dpi / 72.0
    at = ax.transData.transform(np.array([(x, y) for _l, x, y in stops], dtype=float))
    r = STOP_PT * px / 4  # (half a disc's radius: an id may touch another disc's rim, never its number)
    discs = np.column_stack([at[:, 0] - r, at[:, 1] - r, at[:, 0] + r, at[:, 1] + r])
    dx, dy, h = 6 * px, 5 * px, LABEL_PT * px * 1.2
    beside = offset_copy(ax.transData, fig=ax.figure, x=6, y=5, units="points")
    placed = np.empty((0, 4))
    for k, (label, x, y) in enumerate(stops):
        box = np.array([at[k, 0] + dx, at[k, 1] + dy - 0.2 * h, at[k, 0] + dx + 0.62 * LABEL_PT * px * len(label), at[k, 1] + dy + h])
        others = np.vstack([placed, np.delete(discs, k, axis=0)])
        if len(others) and np.any((others[:, 0] < box[2]) & (others[:, 2] > box[0]) & (others[:, 1] < box[3]) & (others[:, 3] > box[1])):
            continue
        ax.text(x, y, label, transform=beside, fontsize=LABEL_PT, zorder=6)
        placed = np.vstack([placed, box])
    return len(placed)


def _direction_arrows(ax, routes, colour: str, every_m: float, size_m: float | None = None) -> None:
    """Small arrowheads along the routes every ``every_m`` metres, the driving direction: one
    collection of triangles ``size_m`` long (default a little under a 100th of the map's span)."""
    from matplotlib.collections import PolyCollection

    xs, ys, hs = [], [], []
    for r in routes:
        for leg in r.legs:
            marks = np.arange(every_m / 2, leg.length_m, every_m)
            if len(marks):
                x, y, heading = leg.at(marks)
                xs.append(x)
                ys.append(y)
                hs.append(heading)
    if not xs:
        return
    x, y, h = np.concatenate(xs), np.concatenate(ys), np.concatenate(hs)
    if size_m is None:
        x0, x1 = ax.get_xlim()
        y0, y1 = ax.get_ylim()
        size_m = max(x1 - x0, y1 - y0) / 110
    c, s_ = np.cos(h), np.sin(h)
    tip = np.stack([x + 0.6 * size_m * c, y + 0.6 * size_m * s_], axis=1)
    left = np.stack([x - 0.4 * size_m * c - 0.35 * size_m * s_, y - 0.4 * size_m * s_ + 0.35 * size_m * c], axis=1)
    right = np.stack([x - 0.4 * size_m * c + 0.35 * size_m * s_, y - 0.4 * size_m * s_ - 0.35 * size_m * c], axis=1)
    ax.add_collection(PolyCollection(np.stack([tip, left, right], axis=1), facecolors=colour, edgecolors="none", zorder=3))


def _draw_start(ax, x: float, y: float, yaw: float, colour: str) -> None:
    ax.plot(x, y, "^", color=colour, ms=12, mec="k")
    ax.annotate("", xy=(x + 2.0 * np.cos(yaw), y + 2.0 * np.sin(yaw)), xytext=(x, y), arrowprops={"arrowstyle": "->", "color": colour})


def draw_smooth_route(path, grid: Grid, route, cells: np.ndarray | None, title: str, stops=(), inflated: Grid | None = None) -> Path:
    """Map with the grid path (thin grey; ``cells`` as (col, row) ints or (x, y) metres), the
    smoothed route, its rounded corners (red), kept corners (squares) and numbered stops."""
    fig, ax, _ = _map_axes(grid, title, inflated)
    if cells is not None:
        cx, cy = grid.cell_to_world(cells[:, 0], cells[:, 1]) if cells.dtype.kind == "i" else (cells[:, 0], cells[:, 1])
        ax.plot(cx, cy, color="#7f7f7f", lw=0.8, label="grid path")
    _draw_routes(ax, [route], "#1f77b4", "smoothed route", mark_curves=True)
    ax.plot([], [], color="#d62728", lw=2.4, label="rounded corners")
    if len(route.legs) > 1:
        ax.plot([], [], "s", mfc="none", mec="#1f77b4", ms=8, mew=1.6, label="turn in place")
    ax.plot(route.legs[0].x[0], route.legs[0].y[0], "^", color="#2ca02c", ms=11, mec="k", label="start")
    _draw_stops(ax, stops, "#ff7f0e")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.85)
    return _save(fig, path)


def draw_plan(path, grid: Grid, robots, title: str, unserved=(), zones=(), waits=()) -> Path:
    """The mission on the map: keep-out zones (red, hatched) and speed zones (amber, with their
    limit), per robot its routes (arrows: the driving direction), numbered stops with the
    heading the robot inspects in, and its start pose; points not served as red crosses; where
    a robot waits for another to leave a shared space, a red octagon with the wait.

    robots: sequence of (robot_id, routes, stops, start) with stops (label, x, y, yaw) in order
    and start (x, y, yaw); unserved: (label, x, y); zones: mission.site.models.ZoneConfig; waits:
    (x, y, label).
    """
    fig, ax, _ = _map_axes(grid, title)
    span = max(grid.size_m)
    for z in zones:
        keepout = z.kind == "keepout"
        colour = "#d62728" if keepout else "#ff9f1c"
        ax.add_patch(matplotlib.patches.Polygon(z.polygon, closed=True, fc=colour, ec=colour, alpha=0.25, hatch="//" if keepout else None,
                                                zorder=2))
        label = f"{z.id}: keep out" if keepout else f"{z.id}: {z.max_speed:g} m/s"
        if z.robots is not None:
            label += f" ({', '.join(z.robots)})"
        cx, cy = (sum(p[0] for p in z.polygon) / len(z.polygon), sum(p[1] for p in z.polygon) / len(z.polygon))
        ax.annotate(label, (cx, cy), fontsize=6, color=colour, ha="center", zorder=6)
    for k, (robot_id, routes, stops, start) in enumerate(robots):
        colour = ROBOT_COLOURS[k % len(ROBOT_COLOURS)]
        n = len(stops)
        _draw_routes(ax, routes, colour, f"{robot_id} ({n} stop{'s' if n != 1 else ''})", mark_curves=False)
        _direction_arrows(ax, routes, colour, every_m=max(2.0, span / 25))
        _draw_stops(ax, stops, colour, arrow_m=max(1.5, span / 28), labels=False)
        _draw_start(ax, *start, colour)
    _stop_labels(ax, [(label, x, y) for _r, _routes, stops, _s in robots for label, x, y, *_yaw in stops])
    for x, y, label in waits:
        ax.plot(x, y, "8", color="#d62728", ms=9, mec="k", zorder=6)
        ax.annotate(label, (x, y), xytext=(6, 6), textcoords="offset points", fontsize=6, color="#d62728", zorder=6)
    if waits:
        ax.plot([], [], "8", color="#d62728", mec="k", ms=8, ls="none", label=f"hold: waits for another robot ({len(waits)})")
    for label, x, y in unserved:
        ax.plot(x, y, "X", color="#d62728", ms=12, mec="k", zorder=5)
        ax.annotate(f"{label} (not served)", (x, y), xytext=(6, -9), textcoords="offset points", fontsize=6, color="#d62728")
    ax.plot([], [], "^", color="w", mec="k", ms=10, label="robot start")
    ax.plot([], [], marker=r"$\rightarrow$", color="k", ls="none", ms=10, label="inspection heading")
    ax.plot([], [], "s", mfc="none", mec="k", ms=8, label="turn in place")
    if unserved:
        ax.plot([], [], "X", color="#d62728", mec="k", ms=10, ls="none", label=f"not served ({len(unserved)})")
    for kind, colour, text in (("keepout", "#d62728", "keep-out zone"), ("speed", "#ff9f1c", "speed zone")):
        n = sum(1 for z in zones if z.kind == kind)
        if n:
            ax.fill([], [], fc=colour, alpha=0.25, hatch="//" if kind == "keepout" else None, label=f"{text} ({n})")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.85)
    return _save(fig, path)


def draw_timeline(path, robots, title: str, start=None, holds=None) -> Path:
    """Fleet timeline: per robot, driving (blue), turning in place (grey), inspecting (orange) and
    waiting for another robot to pass (red); each arrival labelled with its stop id, a hold of
    the precedence with whom it waits for (in red), the way back with "home".

    robots: sequence of (robot_id, stop_times) or (robot_id, stop_times, start_wait_s) with
    planner.timing.StopTime values (start_wait_s: how long it waits before it leaves its start).
    start: a datetime for clock times on the axis (seconds from dispatch without it).
    holds: (robot_id, stop id) -> the label of a hold at that via ("hold for dog-2").
    """
    from mission.site.nodes import stop_kind

    holds = holds or {}
    fig, ax = plt.subplots(figsize=(12, 1.6 + 0.9 * len(robots)), dpi=120)
    for k, (robot_id, stops, *first) in enumerate(robots):
        y = len(robots) - 1 - k
        end = stops[-1].depart_s if stops else 0.0
        ax.barh(y, end, left=0, height=0.5, color="#aec7e8")
        if first and first[0] > 0:
            ax.barh(y, first[0], left=0, height=0.5, color="#d62728")
        # (each kind of span one collection, the arrivals one set of markers: a few artists per robot)
        for colour, spans in (("#7f7f7f", [(st.eta_s, st.turn_s) for st in stops if st.turn_s > 0]),
                              ("#ff7f0e", [(st.eta_s + st.turn_s, st.dwell_s) for st in stops if st.dwell_s > 0]),
                              ("#d62728", [(st.eta_s + st.turn_s + st.dwell_s, st.wait_s) for st in stops if st.wait_s > 0])):
            if spans:
                ax.broken_barh(spans, (y - 0.25, 0.5), color=colour)
        if stops:
            ax.plot([st.eta_s for st in stops], [y + 0.3] * len(stops), "v", color="k", ms=3, ls="none")
        for st in stops:
            kind = stop_kind(st.id)
            held = holds.get((robot_id, st.id)) if kind == "via" else None
            label = held or (st.id if kind == "inspect" else kind)
            ax.text(st.eta_s, y + 0.32, label, rotation=60, fontsize=5.5, ha="left", va="bottom", rotation_mode="anchor",
                    color="#d62728" if held else "k")
    ax.set_yticks(range(len(robots)))
    ax.set_yticklabels([r[0] for r in reversed(robots)])
    ax.set_ylim(-0.6, len(robots) + 0.3)
    if start is not None:
        import datetime as _dt

        ax.xaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(
            lambda t, _pos: (start + _dt.timedelta(seconds=float(t))).strftime("%H:%M:%S")))
        ax.set_xlabel(f"time of day (dispatch {start:%Y-%m-%d %H:%M:%S})")
    else:
        ax.set_xlabel("time from dispatch [s]")
    ax.set_title(title)
    handles = [Patch(color=c, label=l) for c, l in (("#aec7e8", "driving"), ("#7f7f7f", "turning in place"), ("#ff7f0e", "inspecting"),
                                           ("#d62728", "waiting for another robot"))]
    handles.append(plt.Line2D([], [], marker="v", color="k", ls="none", ms=4, label="arrival (ETA)"))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def draw_speed_profile(path, timed, limits, title: str) -> Path:
    """Two panels: v(s) against its limits (vmax, narrow passage, lateral acceleration), and
    a(t) against [-bmax, amax]. timed: planner.timing.TimedRoute; limits: MotionLimits."""
    fig, (ax_v, ax_a) = plt.subplots(2, 1, figsize=(10, 6.5), dpi=120)
    if timed.profiles:  # (every leg in one line each, legs apart by a gap: a few artists, not a few per leg)
        def joined(values):
            return np.concatenate([np.append(np.asarray(v, dtype=float), np.nan) for v in values])

        s = joined(prof.leg.s + off for prof, off in zip(timed.profiles, timed.leg_offsets_s))
        ax_v.plot(s, joined(np.minimum(p.limits["lateral"], limits.vmax * 1.5) for p in timed.profiles), color="#ff7f0e", lw=0.9,
                  label="lateral limit")
        ax_v.plot(s, joined(p.limits["narrow"] for p in timed.profiles), color="#9467bd", lw=0.9, label="narrow-passage limit")
        v_lim = joined(p.limits["v_lim"] for p in timed.profiles)
        ax_v.fill_between(s, 0, np.nan_to_num(v_lim), where=np.isfinite(v_lim), color="#2ca02c", alpha=0.12, label="allowed")
    traj = timed.trajectory
    ax_v.axhline(limits.vmax, color="k", ls="--", lw=0.8, label="vmax")
    moving = traj.v > 1e-9
    ax_v.plot(np.where(moving, traj.s, np.nan), np.where(moving, traj.v, np.nan), color="#1f77b4", lw=1.6, label="v (TOPP-RA)")
    ax_v.set_xlabel("s [m]")
    ax_v.set_ylabel("v [m/s]")
    ax_v.set_ylim(0, limits.vmax * 1.25)
    ax_v.set_title(title)
    ax_v.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax_a.plot(traj.t, traj.a, color="#1f77b4", lw=1.0, label="a")
    ax_a.axhline(limits.amax, color="#d62728", ls="--", lw=0.8, label="amax")
    ax_a.axhline(-limits.bmax, color="#d62728", ls=":", lw=0.8, label="-bmax")
    ax_a.broken_barh([(st.eta_s, st.depart_s - st.eta_s) for st in timed.stops], (0, 1), transform=ax_a.get_xaxis_transform(),
                     color="#ff7f0e", alpha=0.15)  # (the stops: one collection)
    ax_a.set_xlabel("t [s]")
    ax_a.set_ylabel("a [m/s²]")
    ax_a.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


STATUS_COLOURS = {"ok": "#2ca02c", "warn": "#ff9f1c", "alarm": "#d62728", "not-read": "#7f7f7f", "not visited": "#ffffff"}


def draw_findings(path, grid: Grid, points, routes=(), title: str = "") -> Path:
    """What a patrol found, on the map: each point (id, x, y, status) a disc coloured by its
    status (green ok, amber warn, red alarm, grey not read, white not visited), the ones not ok
    labelled; the robots' routes (lists of (x, y) arrays) faint beneath."""
    fig, ax, _ = _map_axes(grid, title)
    for k, route in enumerate(routes):
        xy = np.asarray(route)
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], color=ROBOT_COLOURS[k % len(ROBOT_COLOURS)], lw=0.8, alpha=0.35, zorder=3)
    counts: dict = {}
    for ident, x, y, status in points:
        counts[status] = counts.get(status, 0) + 1
        ax.plot(x, y, "o", color=STATUS_COLOURS.get(status, "#7f7f7f"), mec="k", ms=9 if status != "ok" else 7, zorder=5)
        if status != "ok":
            ax.annotate(f"{ident} {status}", (x, y), xytext=(7, 5), textcoords="offset points", fontsize=7, zorder=6,
                        color="k", bbox={"boxstyle": "round,pad=0.15", "fc": "w", "ec": STATUS_COLOURS.get(status, "k"), "alpha": 0.9})
    for status, colour in STATUS_COLOURS.items():
        if counts.get(status):
            ax.plot([], [], "o", color=colour, mec="k", ms=8, ls="none", label=f"{status} ({counts[status]})")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.85)
    return _save(fig, path)


def draw_trends(path, series, columns: int = 3) -> Path:
    """Small charts, one per measured point: its values over its last patrols (the latest
    marked by its status colour) with its limits as lines. series: (point id, unit, [(label,
    value, status)], {limit name: value})."""
    from mission.site.units import shown

    n = max(1, len(series))
    rows = (n + columns - 1) // columns
    fig, axes = plt.subplots(rows, columns, figsize=(3.3 * columns, 2.1 * rows), dpi=110, squeeze=False)
    for ax in axes.flat[n:]:
        ax.axis("off")
    styles = {"alarm": ("#d62728", "-"), "alarm_below": ("#d62728", "-"), "warn": ("#ff9f1c", "--"), "warn_below": ("#ff9f1c", "--")}
    for ax, (ident, unit, points, limits) in zip(axes.flat, series):
        xs = list(range(len(points)))
        ys = [v for _l, v, _s in points]
        ax.plot(xs, ys, "-", color="#1f77b4", lw=1.2)
        ax.scatter(xs, ys, c=[STATUS_COLOURS.get(s, "#7f7f7f") for _l, _v, s in points], edgecolors="k", s=22, zorder=3)
        for name, value in limits.items():
            colour, ls = styles[name]
            ax.axhline(value, color=colour, ls=ls, lw=0.9)
        ax.set_title(f"{ident} [{shown(unit)}]", fontsize=8)
        ax.set_xticks(xs, [l for l, _v, _s in points], fontsize=6, rotation=30)
        ax.tick_params(axis="y", labelsize=6)
        if len(xs) == 1:
            ax.set_xlim(-0.5, 0.5)
    fig.tight_layout()
    return _save(fig, path)
