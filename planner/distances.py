"""Shortest path lengths between many cells of a grid (the cost matrices of the ordering): one
multi-target Dijkstra per cell, 8-connected without corner cutting, with the moves and
constants of ``planner.search``'s A*; or, for many cells, searches that stop at each cell's
nearest (``near_distance_matrix``)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from planner.grid import Grid
from planner.search import _CARD_A, _CARD_B, _DX, _DY, _EPS, _STEP, _check_cell, _ix, _padded_free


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


def warm() -> None:
    """Compile, or load from numba's cache, both kinds of cost matrix search on a small map of
    its own: one search per cell (64 cells or fewer: a blockage's re-plan of a robot's points)
    and the nearest-points search (more). ``patrol serve`` calls it on a thread at its start,
    so that the first blockage after an install does not compile them (4.9 s, measured) while
    the robots wait for its update; loading them takes 0.1-0.3 s."""
    grid = Grid(np.zeros((12, 12), dtype=bool), 1.0, (0.0, 0.0, 0.0), "warm")
    cells = np.argwhere(~grid.occ)[::2][:70, ::-1]
    distance_matrix(grid, cells[:3])
    distance_matrix(grid, cells, nearest=32)


def near_distance_matrix(grid: Grid, cells: np.ndarray, nearest: int, on_progress=None) -> np.ndarray:
    """``distance_matrix`` for many cells: the search out of each cell stops once its
    ``nearest`` nearest cells are settled, so each covers the neighbourhood that holds them, not
    the whole map. Those lengths are exact; every other pair gets the shortest way through
    them (Dijkstra on the graph of the exact lengths: never shorter than the true length, and
    equal to it wherever the true path passes that close to other cells). Where that graph
    falls apart into more pieces than the map's free space does (cells whose nearest all lie
    on their own side), one full search from a cell of that free region joins them all. Symmetric; np.inf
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
