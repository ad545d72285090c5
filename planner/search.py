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
from numba import njit, prange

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


# --- distances between many cells: one multi-target Dijkstra per source ---------------------------
def distance_matrix(grid: Grid, cells, on_progress=None, nearest: int | None = None) -> np.ndarray:
    """Shortest path lengths in cells between every pair of ``cells`` (Shape (n, 2), (col, row)),
    8-connected without corner cutting; np.inf where not connected. With ``nearest`` (and more
    cells than twice as many), ``near_distance_matrix``: exact to each cell's nearest, the rest
    through them (an upper bound), in time that grows with the map rather than n times it.

    The moves are symmetric, so each length is computed once and the matrix is exactly
    symmetric: the cells are taken in order of their column, and the search out of the k-th
    stops once every later one is settled (the last searches cover a corner of the map, not all
    of it). Steps cost 1 or sqrt(2) and nothing else, so the search needs no heap: one
    first-in-first-out queue per step length stays sorted by itself (``_dijkstra_targets``).
    The searches run on all cores.
    on_progress(done, total) is called after each batch of sources."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    for k, c in enumerate(cells):
        _check_cell(grid, c, f"point {k}")
    if nearest is not None and len(cells) > 2 * nearest:
        return near_distance_matrix(grid, cells, nearest, on_progress)
    cols_p = grid.cols + 2
    free = _padded_free(grid)
    idx = (cells[:, 1] + 1) * cols_p + (cells[:, 0] + 1)
    n = len(idx)
    order = np.lexsort((cells[:, 1], cells[:, 0])).astype(np.int64)  # by column, then row
    out = np.empty((n, n))
    batch = max(2, min(n, 16))
    for lo in range(0, n, batch):
        hi = min(n, lo + batch)
        out[order[lo:hi]] = _dijkstra_rows(free, np.int64(cols_p), idx, order, np.int64(lo), np.int64(hi))
        if on_progress is not None:
            on_progress(hi, n)
    upper = np.zeros((n, n), dtype=bool)  # (i, j) with j later than i in the order: searched from i
    rank = np.empty(n, dtype=np.int64)
    rank[order] = np.arange(n)
    upper[rank[:, None] < rank[None, :]] = True
    out = np.where(upper, out, out.T)
    np.fill_diagonal(out, 0.0)
    return out


def near_distance_matrix(grid: Grid, cells: np.ndarray, nearest: int, on_progress=None) -> np.ndarray:
    """``distance_matrix`` for many cells: the search out of each cell stops once its
    ``nearest`` nearest cells are settled, so each covers the neighbourhood that holds them, not
    the whole map. Those lengths are exact; every other pair gets the shortest way through
    them (Dijkstra on the graph of the exact lengths: never shorter than the true length, and
    equal to it wherever the true path passes that close to other cells). Where that graph
    falls apart into more pieces than the map's free space does (cells whose nearest all lie
    on their own side), one full search from a cell of each piece joins them. Symmetric; np.inf
    only between cells the map does not connect."""
    from scipy import ndimage
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components, shortest_path

    cols_p = grid.cols + 2
    free = _padded_free(grid)
    idx = (cells[:, 1] + 1) * cols_p + (cells[:, 0] + 1)
    n = len(idx)
    exact = np.full((n, n), np.inf)
    batch = max(64, -(-n // 8))  # (eight reports of progress; each batch sets up its workspaces once)
    for lo in range(0, n, batch):
        hi = min(n, lo + batch)
        exact[lo:hi] = _dijkstra_near(free, np.int64(cols_p), idx, np.int64(lo), np.int64(hi), np.int64(nearest))
        if on_progress is not None:
            on_progress(hi, n)
    exact = np.minimum(exact, exact.T)
    np.fill_diagonal(exact, 0.0)
    region = ndimage.label(~grid.occ)[0][cells[:, 1], cells[:, 0]]  # (4-connected: the same pieces as 8 without corner cutting)
    _pieces, piece = connected_components(csr_matrix(np.where(np.isfinite(exact), exact + 1e-300, 0.0)), directed=False)
    for r in sorted(set(region.tolist())):
        mine = np.nonzero(region == r)[0]
        if len(set(piece[mine].tolist())) > 1:  # (one full search from one of its cells reaches every other)
            k = int(mine[0])
            exact[k] = np.minimum(exact[k], _dijkstra_targets(free, np.int64(cols_p), idx[k], idx))
            exact[:, k] = exact[k]
    graph = csr_matrix(np.where(np.isfinite(exact), exact + 1e-300, 0.0))  # (+ a hair: a zero entry is no edge to scipy)
    out = shortest_path(graph, method="D", directed=False)
    out = np.minimum(out, out.T)  # (sums taken in the two orders may differ in their last bit)
    known = np.isfinite(exact)
    out[known] = exact[known]  # (the exact lengths as they are, without the hair)
    np.fill_diagonal(out, 0.0)
    return out


@njit(cache=True, parallel=True)
def _dijkstra_near(free, cols_p, idx, lo, hi, nearest):
    """Rows lo..hi of ``near_distance_matrix``'s exact lengths: from cell k to its ``nearest``
    nearest cells (the others np.inf). Each core takes a share of the rows with one workspace
    of its own, put back after each search where it was touched (a search covers a
    neighbourhood: clearing the whole map each time would cost n times the map again)."""
    n = len(idx)
    rows = np.full((hi - lo, n), np.inf)
    parts = min(hi - lo, 8)
    for part in prange(parts):
        g = np.full(free.size, np.inf)
        state = np.zeros(free.size, dtype=np.uint8)  # 1: settled; 2: a target not settled; 3: a target settled
        touched = np.empty(1024, dtype=np.int64)
        for k in range(lo + part, hi, parts):
            for m in range(n):
                state[idx[m]] = 2
            ntouched = _near_search(free, cols_p, idx[k], nearest + 1, g, state, touched)  # (+ 1: itself, settled first)
            touched = ntouched[1]
            for m in range(n):
                if state[idx[m]] == 3:
                    rows[k - lo, m] = g[idx[m]]
            for t in range(ntouched[0]):
                g[touched[t]] = np.inf
                state[touched[t]] = 0
            for m in range(n):
                state[idx[m]] = 0
    return rows


@njit(cache=True)
def _near_search(free, cols_p, source, stop_after, g, state, touched):
    """Lengths from ``source``, on a workspace kept between searches: ``g`` (np.inf where not
    reached) and ``state``, which marks the targets (2) and settled cells (1, or 3 for a
    target); it stops once ``stop_after`` targets are settled. Two FIFO queues, one per step
    length: the cells a settled cell reaches by a cardinal step enter the first with its length
    + 1, by a diagonal one the second with + sqrt(2); cells are settled in order of length, so
    each queue's keys only grow, and the smaller of the two heads is the next to settle. A
    better length counts only if it is shorter by more than _EPS (equal paths summed in another
    order): of equal paths, the first found stays. Returns (how many cells it touched, the
    touched list, grown if it had to be), to put the workspace back."""
    cap = 1024
    q1, k1 = np.empty(cap, dtype=np.int64), np.empty(cap)
    q2, k2 = np.empty(cap, dtype=np.int64), np.empty(cap)
    h1 = t1 = h2 = t2 = 0
    off = _DX + _DY * cols_p
    ntouched = 0
    g[source] = 0.0
    touched[0] = source
    ntouched = 1
    q1[0], k1[0], t1 = source, 0.0, 1
    remaining = stop_after
    while remaining > 0:
        if h1 < t1 and (h2 >= t2 or k1[h1] <= k2[h2]):
            node, key = q1[h1], k1[h1]
            h1 += 1
        elif h2 < t2:
            node, key = q2[h2], k2[h2]
            h2 += 1
        else:
            break
        st = state[_ix(node)]
        if st == 1 or st == 3 or key > g[_ix(node)]:
            continue
        if st == 2:
            state[_ix(node)] = 3
            remaining -= 1
        else:
            state[_ix(node)] = 1
        gnode = g[_ix(node)]
        for d in range(8):
            nb = node + off[d]
            if free[_ix(nb)] == 0 or state[_ix(nb)] == 1 or state[_ix(nb)] == 3:
                continue
            if d >= 4 and (free[_ix(node + off[_CARD_A[d]])] == 0 or free[_ix(node + off[_CARD_B[d]])] == 0):
                continue
            ng = gnode + _STEP[d]
            if ng >= g[_ix(nb)] - _EPS:
                continue
            if g[_ix(nb)] == np.inf:
                if ntouched == len(touched):
                    grown = np.empty(2 * len(touched), dtype=np.int64)
                    grown[:ntouched] = touched
                    touched = grown
                touched[ntouched] = nb
                ntouched += 1
            g[_ix(nb)] = ng
            if d < 4:
                if t1 == len(q1):
                    q1, k1, t1, h1 = _compact(q1, k1, h1, t1)
                q1[t1], k1[t1] = nb, ng
                t1 += 1
            else:
                if t2 == len(q2):
                    q2, k2, t2, h2 = _compact(q2, k2, h2, t2)
                q2[t2], k2[t2] = nb, ng
                t2 += 1
    return ntouched, touched


@njit(cache=True)
def _dijkstra_targets(free, cols_p, source, targets, stop_after=-1):
    """Lengths from ``source`` to each of ``targets`` (np.inf if unreachable); stops when all
    are settled, or the nearest ``stop_after`` of them (when >= 0: the others left np.inf).
    The search is ``_near_search``'s, on a workspace of its own."""
    g = np.full(free.size, np.inf)
    state = np.zeros(free.size, dtype=np.uint8)
    remaining = 0
    for t in targets:
        if state[t] == 0:
            state[t] = 2
            remaining += 1
    if stop_after >= 0:
        remaining = min(remaining, stop_after)
    _near_search(free, cols_p, source, remaining, g, state, np.empty(1024, dtype=np.int64))
    out = np.empty(len(targets))
    for k in range(len(targets)):
        out[k] = g[targets[k]] if state[targets[k]] == 3 else np.inf
    return out


@njit(cache=True)
def _compact(q, k, head, tail):
    """A full queue: its live entries moved to the front of one twice as large (or as large, if
    half of it is spent)."""
    live = tail - head
    size = len(q) if live <= len(q) // 2 else 2 * len(q)
    nq, nk = np.empty(size, dtype=q.dtype), np.empty(size)
    nq[:live] = q[head:tail]
    nk[:live] = k[head:tail]
    return nq, nk, live, 0


@njit(cache=True, parallel=True)
def _dijkstra_rows(free, cols_p, idx, order, lo, hi):
    """Rows order[lo:hi] of the matrix: from the k-th cell in ``order`` to every later one (the
    entries of the cells before it are left to their own rows)."""
    n = len(idx)
    rows = np.full((hi - lo, n), np.inf)
    for i in prange(hi - lo):
        k = lo + i
        later = order[k + 1:]
        g = _dijkstra_targets(free, cols_p, idx[order[k]], idx[later])
        for m in range(len(later)):
            rows[i, later[m]] = g[m]
    return rows
