"""The A* family on an 8-connected occupancy grid: one compiled kernel, presets as data.

Evaluation (DESIGN.md §2):  f(n) = g(n) + w(n) * h(n),
    w(n) = 1 + (W - 1) * min(1, h(n) / h(start))      (Pohl's dynamic weighting, W = weight_max)
so the returned cost is at most W x optimal. Step costs are 1 (cardinal) and sqrt(2) (diagonal)
cells. Without corner cutting a diagonal step needs both cardinal cells it passes free (the
MovingAI rule). Ties on f go to the smaller h (tie_break="h"; with f and h equal, g is equal too,
so "then smaller g" holds by construction), then to the first inserted; tie_break="fifo" uses
insertion order alone. f is compared after rounding to 2^-20 cells, so paths of equal length
summed in another order tie exactly instead of differing in the last bit; f and h share one
63-bit heap key (``_key_layout``), h rounded to 2^-10 cells, or coarser on maps so large that
f needs more of the bits (1/8 cell on a 6000 x 4000 grid; h only breaks ties).

A node whose g improves is pushed again even if it was expanded (re-opening): that is what keeps
the W bound for the non-consistent weighted heuristic. An open node whose g improves has its heap
entry moved up in place (decrease-key), so the heap never holds stale entries and never more than
one entry per cell: its storage is sized once per grid and never grows, which keeps the compiled
loop free of reference counting. The search mutates nothing it is given and has no per-node
Python objects.
"""

from __future__ import annotations

import functools
import math
import threading
import time
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit

from planner.errors import PlanningError
from planner.grid import Grid

from planner.presets import HEURISTICS, PRESETS, TIE_BREAKS, WEIGHT_MAX_LIMIT, SearchOptions, resolve_options  # noqa: F401  (re-exported)


@dataclass(frozen=True, eq=False)
class PathResult:
    """A found path.

    cells: Shape (N, 2) int64, (col, row) from start to goal inclusive.
    cost: path length in cells (sum of steps of 1 and sqrt(2)).
    length_m: cost x resolution.
    expanded: node expansions (a re-opened node counts each time).
    seconds: wall time of the search kernel.
    turns: direction changes along ``cells``.
    visited: Shape (rows, cols) uint8 or None: 0 untouched, 1 generated, 2 expanded.
    """

    cells: np.ndarray
    cost: float
    length_m: float
    expanded: int
    seconds: float
    turns: int
    algorithm: str
    options: SearchOptions
    visited: np.ndarray | None = None

    def summary(self) -> dict:
        """JSON-ready fields (everything but the cell arrays)."""
        return {
            "algorithm": self.algorithm,
            "options": asdict(self.options),
            "cost": self.cost,
            "length_m": self.length_m,
            "expanded": self.expanded,
            "seconds": self.seconds,
            "turns": self.turns,
            "n_cells": int(len(self.cells)),
        }


def path_cost(cells) -> float:
    """Sum of step lengths of a cell path, in cells: cardinal steps 1, diagonal steps sqrt(2)."""
    return _stats_of(cells)[0]


def count_turns(cells) -> int:
    """Number of direction changes along a cell path (the paper's turning points)."""
    return int(_stats_of(cells)[1])


def _stats_of(cells) -> tuple[float, int]:
    return _path_stats(np.ascontiguousarray(cells, dtype=np.int64).reshape(-1, 2))


def plan_path(grid: Grid, start, goal, algorithm: str = "improved", record: bool = False, **options) -> PathResult:
    """Find a path on ``grid`` from cell ``start`` to cell ``goal`` ((col, row) each).

    algorithm: a preset name ("traditional", "improved", "optimal"); options override its
    SearchOptions fields. record: keep the generated/expanded cells in ``visited``.
    Raises PlanningError if start or goal is outside the grid or blocked, or no path exists.
    """
    opts = resolve_options(algorithm, **options) if options or algorithm not in PRESETS else PRESETS[algorithm]
    s = _check_cell(grid, start, "start")
    t = _check_cell(grid, goal, "goal")
    cols_p = grid.cols + 2
    s_idx = (s[1] + 1) * cols_p + (s[0] + 1)
    t_idx = (t[1] + 1) * cols_p + (t[0] + 1)
    h_bits, h_scale = _key_layout(grid.cols, grid.rows, opts.weight_max) if opts.tie_break == "h" else (0, 0.0)
    ws = _take_workspace(grid)
    try:
        t0 = time.perf_counter()
        cells, expanded, state = _astar(  # Python ints and floats reach numba as int64 and float64
            cols_p,
            s_idx,
            t_idx,
            HEURISTICS.index(opts.heuristic),
            float(opts.weight_max),
            opts.corner_cutting,
            h_bits,
            h_scale,
            opts.reopen,
            *ws,
            bool(record),
        )
        seconds = time.perf_counter() - t0
    finally:
        _give_back(grid, ws)
    if len(cells) == 0:
        raise PlanningError(
            f"no path from start {tuple(s)} to goal {tuple(t)} on {grid.source}: they are not connected "
            f"({expanded} cells searched)"
        )
    cost, turns = _path_stats(cells)
    visited = None
    if record:  # kernel cell codes 0 blocked, 1 untouched, 2 generated, 3 expanded -> 0/1/2
        visited = np.maximum(state.reshape(grid.rows + 2, cols_p)[1:-1, 1:-1].astype(np.uint8), 1) - 1
    return PathResult(
        cells=cells,
        cost=cost,
        length_m=cost * grid.resolution,
        expanded=int(expanded),
        seconds=seconds,
        turns=int(turns),
        algorithm=algorithm,
        options=opts,
        visited=visited,
    )


def _check_cell(grid: Grid, cell, name: str) -> tuple[int, int]:
    try:
        col, row = (int(v) for v in cell)
    except (TypeError, ValueError):
        raise PlanningError(f"{name} must be a cell (col, row) of integers, got {cell!r}") from None
    if not grid.in_bounds(col, row):
        raise PlanningError(f"{name} {(col, row)} is outside the {grid.cols} x {grid.rows} grid of {grid.source}")
    if grid.occ[row, col]:
        raise PlanningError(f"{name} {(col, row)} is on a blocked cell of {grid.source}")
    return col, row


@functools.lru_cache(maxsize=64)
def _key_layout(cols: int, rows: int, weight_max: float) -> tuple[int, float]:
    """How the heap key (f << h_bits | h) of a search on a cols x rows grid splits its 63 bits.

    f takes what its largest possible value needs at 2^-20 cells: a tree path visits each cell
    at most once, so g <= sqrt(2) x cells, and every heuristic is at most cols + rows. The rest
    is h's, at 2^-10 cells or as fine as its largest value leaves room for.
    Returns (h_bits, h_scale): h enters the key as min(round(h x h_scale), 2^h_bits - 1).
    """
    span = cols + rows + 4
    f_bits = int(math.ceil((math.sqrt(2.0) * (cols + 2) * (rows + 2) + weight_max * span) * _F_SCALE)).bit_length()
    h_bits = 63 - f_bits
    return h_bits, math.ldexp(1.0, min(_H_FINEST, h_bits - span.bit_length()))


_WORKSPACE_LOCK = threading.Lock()


def _take_workspace(grid: Grid) -> tuple:
    """The per-cell arrays of one search on ``grid`` (see ``_new_workspace``): from the pool kept
    per grid (so a search costs what it touches, not the map's size), or made anew when every
    pooled one is in use by another thread. Give it back with ``_give_back``."""
    with _WORKSPACE_LOCK:
        pool = grid.derived("search workspaces", list)
        if pool:
            return pool.pop()
    return _new_workspace(_padded_free(grid))


def _give_back(grid: Grid, ws: tuple) -> None:
    with _WORKSPACE_LOCK:
        grid.derived("search workspaces", list).append(ws)


def hand_over(old: Grid, new: Grid) -> None:
    """Move the search workspaces pooled with ``old`` to ``new``, a grid of the same shape that
    differs from it in a few cells (the same map with a blockage drawn in), their cell codes
    set to ``new``'s where the two differ (a workspace between searches is its grid's padded
    cells and g all inf): the first searches on ``new`` do not make the map-sized arrays again.
    ``new``'s padded cells are made from ``old``'s the same way. Nothing moves between grids of
    other shapes."""
    if new is old or new.occ.shape != old.occ.shape:
        return
    with _WORKSPACE_LOCK:
        pool = old.derived("search workspaces", list)
        moved, pool[:] = list(pool), []
    if not moved:  # (none made on it yet: nothing to save)
        return
    rows, cols = np.nonzero(old.occ != new.occ)
    at = (rows + 1) * (new.cols + 2) + cols + 1
    free = _padded_free(old).copy()
    free[at] = ~new.occ[rows, cols]
    free = new.derived("padded free", lambda: free)
    for ws in moved:
        ws[1][at] = free[at]
    with _WORKSPACE_LOCK:
        new.derived("search workspaces", list).extend(moved)


def _new_workspace(free: np.ndarray) -> tuple:
    """(g, cell, came, pos, heap, touched) for a padded grid ``free`` of n cells: g all inf,
    cell a copy of ``free`` (the search's cell codes), came the step into each cell, pos each
    open cell's heap slot, heap room for one entry per cell, touched the generated cells.
    pos, heap and touched are left uninitialised: the kernel writes before it reads, and
    untouched pages cost no memory, so a search on a large map holds what it reaches."""
    n = free.size
    return (
        np.full(n, np.inf),
        free.copy(),
        np.zeros(n, dtype=np.int8),
        np.empty(n, dtype=np.int32),
        np.empty(2 * n, dtype=np.int64),
        np.empty(n, dtype=np.int64),
    )


def _padded_free(grid: Grid) -> np.ndarray:
    """Flat uint8 array of the grid with a one-cell blocked border (1 = free), so the kernel
    needs no bounds checks. Kept with the grid (grids are immutable)."""
    return grid.derived("padded free", lambda: np.pad(~grid.occ, 1, constant_values=False).astype(np.uint8).ravel())


# --- the compiled kernel ------------------------------------------------------------------------
_F_SCALE = float(1 << 20)  # f compared in units of 2^-20 cells
_H_FINEST = 10  # h compared in units of 2^-10 cells at best (tie-breaking only)
_EPS = 1e-9  # an improvement of g must exceed this to count (equal paths summed differently)

# Directions: 0..3 cardinal E, S, W, N; 4..7 diagonal SE, SW, NW, NE (y grows downwards).
_DX = np.array([1, 0, -1, 0, 1, -1, -1, 1], dtype=np.int64)
_DY = np.array([0, 1, 0, -1, 1, 1, -1, -1], dtype=np.int64)
_CARD_A = np.array([0, 0, 0, 0, 0, 2, 2, 0], dtype=np.int64)  # the two cardinals a diagonal passes
_CARD_B = np.array([0, 0, 0, 0, 1, 1, 3, 3], dtype=np.int64)
_STEP = np.array([1.0, 1.0, 1.0, 1.0, math.sqrt(2.0), math.sqrt(2.0), math.sqrt(2.0), math.sqrt(2.0)])


@njit(cache=True)
def _path_stats(cells):
    """(cost, turns) of a cell path, Shape (N, 2) int64: steps of 1 and sqrt(2) cells summed as
    (cardinal count) + (diagonal count) x sqrt(2); turns = steps unlike the one before."""
    diagonal = 0
    turns = 0
    for i in range(1, cells.shape[0]):
        dx = cells[i, 0] - cells[i - 1, 0]
        dy = cells[i, 1] - cells[i - 1, 1]
        if abs(dx) == 1 and abs(dy) == 1:
            diagonal += 1
        if i >= 2 and (dx != cells[i - 1, 0] - cells[i - 2, 0] or dy != cells[i - 1, 1] - cells[i - 2, 1]):
            turns += 1
    steps = max(cells.shape[0] - 1, 0)
    return (steps - diagonal) + diagonal * math.sqrt(2.0), turns


@njit(cache=True)
def _heuristic(kind, dx, dy):
    if kind == 0:
        return math.sqrt(dx * dx + dy * dy)
    if kind == 1:
        if dx > dy:
            return dx + (math.sqrt(2.0) - 1.0) * dy
        return dy + (math.sqrt(2.0) - 1.0) * dx
    if kind == 2:
        return dx + dy
    return dx if dx > dy else dy


_ix = np.uint64  # an index known to be >= 0: numba then skips its negative-index wraparound


@njit(cache=True)
def _node_mask(n):
    """(bits, mask) that hold any of ``n`` cell indices: a heap record's second word is
    (insertion number << bits) | node, so the insertion number decides and the node rides along.
    The insertion number keeps 63 - bits bits: at least 2^33 pushes (8 per cell) on grids below
    2^30 cells, whose workspace alone would already take over 10 GB."""
    bits = np.int64(1)
    while (np.int64(1) << bits) < n:
        bits += 1
    return bits, (np.int64(1) << bits) - 1


@njit(cache=True)
def _put(heap, pos, i, key, seq_node, mask):
    """Write record (key, seq_node) into slot ``i`` and note the slot in ``pos``."""
    heap[_ix(2 * i)] = key
    heap[_ix(2 * i + 1)] = seq_node
    pos[_ix(seq_node & mask)] = i


@njit(cache=True)
def _sift_up(heap, pos, i, key, seq_node, mask):
    """Place record (key, seq_node) at hole ``i`` of a binary min-heap and move it up. The heap
    is flat, record i at [2i, 2i + 1]; ``pos`` follows every node's slot (decrease-key calls
    this with the node's current slot)."""
    while i > 0:
        p = (i - 1) >> 1
        pk = heap[_ix(2 * p)]
        ps = heap[_ix(2 * p + 1)]
        if key < pk or (key == pk and seq_node < ps):
            _put(heap, pos, i, pk, ps, mask)
            i = p
        else:
            break
    _put(heap, pos, i, key, seq_node, mask)


@njit(cache=True)
def _pop(heap, pos, size, mask):
    """Take the root of a heap of ``size`` records; returns its node. The old last record
    moves down from the root."""
    top = heap[1] & mask
    size -= 1
    if size == 0:
        return top
    lk = heap[_ix(2 * size)]
    ls = heap[_ix(2 * size + 1)]
    i = 0
    c = 1
    while c < size:
        ck = heap[_ix(2 * c)]
        cs = heap[_ix(2 * c + 1)]
        if c + 1 < size:  # the smaller child, chosen without a branch (it is unpredictable)
            dk = heap[_ix(2 * c + 2)]
            ds = heap[_ix(2 * c + 3)]
            c += np.int64((dk < ck) | ((dk == ck) & (ds < cs)))
            ck = heap[_ix(2 * c)]
            cs = heap[_ix(2 * c + 1)]
        if ck < lk or (ck == lk and cs < ls):
            _put(heap, pos, i, ck, cs, mask)
            i = c
            c = 2 * i + 1
        else:
            break
    _put(heap, pos, i, lk, ls, mask)
    return top


@njit(cache=True)
def _astar(cols_p, start, goal, heuristic, weight_max, corner_cutting, h_bits, h_scale, reopen, g, cell, came, pos, heap, touched, record):
    """A* over a padded flat grid.

    Workspace (one per grid, reused; see ``_new_workspace``): ``cell`` is the padded grid
    (0 blocked, 1 free; the border blocked) and ``g`` all inf on entry; the search marks cells
    2 open and 3 expanded, and restores both arrays before it returns, touching only the cells
    it generated (listed in ``touched``). ``came``, ``pos`` and ``heap`` need no restoring.
    Returns (path as cells (col, row) of the unpadded grid, start..goal, Shape (N, 2), or
    empty; expanded; the cell codes of the whole grid if ``record``, else an empty array).
    The heap holds one record per open cell: key = quantised f << h_bits | quantised h
    (``_key_layout``; h_bits = 0 for ties by insertion order alone), then the insertion number
    and node (``_node_mask``); the node's g lives in ``g`` only.
    """
    off = _DX + _DY * cols_p
    node_bits, mask = _node_mask(g.size)
    touched[0] = start
    ntouched = 1

    gx = goal % cols_p
    gy = goal // cols_p
    h0 = _heuristic(heuristic, float(abs(start % cols_p - gx)), float(abs(start // cols_p - gy)))
    weighted = weight_max > 1.0 and h0 > 0.0
    inv_h0 = 1.0 / h0 if weighted else 0.0

    h_top = (np.int64(1) << h_bits) - 1
    g[start] = 0.0
    cell[start] = 2
    hq = min(np.int64(h0 * h_scale + 0.5), h_top)
    sk = (np.int64(h0 * (weight_max if weighted else 1.0) * _F_SCALE + 0.5) << h_bits) | hq
    _sift_up(heap, pos, 0, sk, np.int64(start), mask)
    size = 1
    seq = 1

    expanded = 0
    found = False
    # The best newly pushed successor of the last expansion waits in registers (ck, cs): if it
    # beats the heap's top it is expanded next without a push and a pop. The order of
    # expansions is exactly that of pushing every successor; this only saves heap traffic.
    have_c = False
    ck = np.int64(0)
    cs = np.int64(0)
    while size > 0 or have_c:
        if have_c and (size == 0 or ck < heap[0] or (ck == heap[0] and cs < heap[1])):
            node = cs & mask
        else:
            if have_c:  # the waiting successor loses to the top: it joins the heap
                _sift_up(heap, pos, size, ck, cs, mask)
                size += 1
            node = _pop(heap, pos, size, mask)
            size -= 1
        have_c = False
        expanded += 1
        cell[_ix(node)] = 3
        if node == goal:
            found = True
            break
        gnode = g[_ix(node)]
        x = node % cols_p
        y = node // cols_p
        for d in range(8):
            nb = node + off[d]
            cnb = cell[_ix(nb)]
            if cnb == 0:
                continue
            if d >= 4 and not corner_cutting:
                if cell[_ix(node + off[_CARD_A[d]])] == 0 or cell[_ix(node + off[_CARD_B[d]])] == 0:
                    continue
            if cnb == 3 and not reopen:
                continue
            ng = gnode + _STEP[d]
            if ng >= g[_ix(nb)] - _EPS:
                continue
            if cnb == 1:  # first time generated: remember it for the reset
                touched[_ix(ntouched)] = nb
                ntouched += 1
            g[_ix(nb)] = ng
            came[_ix(nb)] = d
            cell[_ix(nb)] = 2
            h = _heuristic(heuristic, float(abs(x + _DX[d] - gx)), float(abs(y + _DY[d] - gy)))
            if weighted:
                r = h * inv_h0
                if r > 1.0:
                    r = 1.0
                f = ng + (1.0 + (weight_max - 1.0) * r) * h
            else:
                f = ng + h
            nk = (np.int64(f * _F_SCALE + 0.5) << h_bits) | min(np.int64(h * h_scale + 0.5), h_top)
            ns = (np.int64(seq) << node_bits) | nb
            seq += 1
            if cnb == 2:  # open, so in the heap: its record moves up in place; a better g
                # that rounds to the same key keeps the older record (a lazy heap pops it first)
                slot = pos[_ix(nb)]
                if nk < heap[_ix(2 * slot)]:
                    _sift_up(heap, pos, slot, nk, ns, mask)
                continue
            if not have_c or nk < ck or (nk == ck and ns < cs):
                if not have_c:
                    ck, cs = nk, ns
                    have_c = True
                    continue
                nk, ck = ck, nk  # the previous best successor is pushed instead
                ns, cs = cs, ns
            _sift_up(heap, pos, size, nk, ns, mask)
            size += 1

    snapshot = cell.copy() if record else np.empty(0, dtype=np.uint8)
    if found:
        length = 1
        node = goal
        while node != start:
            node -= off[came[_ix(node)]]
            length += 1
        path = np.empty((length, 2), dtype=np.int64)
        node = goal
        for j in range(length - 1, -1, -1):
            path[j, 0] = node % cols_p - 1
            path[j, 1] = node // cols_p - 1
            if j > 0:
                node -= off[came[_ix(node)]]
    else:
        path = np.empty((0, 2), dtype=np.int64)
    for k in range(ntouched):  # restore the workspace
        i = touched[k]
        g[_ix(i)] = np.inf
        cell[_ix(i)] = 1
    return path, expanded, snapshot
