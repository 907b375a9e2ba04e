"""The one-to-one matching of least total cost (the linear assignment problem).

Eigenvalue sets are compared by matching them one to one (the sampled loop's against
the continuous one's, the placed poles against the requested, a pole map's tracks).
:func:`min_cost_assignment` solves that matching by shortest augmenting paths
(Jonker and Volgenant 1987, in the rectangular form of D. F. Crouse, *On implementing
2D rectangular assignment algorithms*, IEEE Trans. AES 52(4), 2016): one Dijkstra
search per row over reduced costs ``C[i, j] - u[i] - v[j]``, whose dual prices
``u, v`` certify the optimum. Each search step is one vectorised pass over the
columns, so a matching of ``n`` eigenvalues costs ``O(n^2)`` NumPy operations of
length ``n``. It lives here so that a design does not import ``scipy.optimize`` (see
:mod:`ude_design.design.scalar`); the tests check it against
``scipy.optimize.linear_sum_assignment`` and against every permutation.
"""

from __future__ import annotations

import numpy as np

__all__ = ["min_cost_assignment"]


def min_cost_assignment(cost) -> tuple[np.ndarray, np.ndarray]:
    """``(rows, cols)``: the pairs ``cost[rows[k], cols[k]]`` of a matching of least
    total cost, with ``min(n_rows, n_cols)`` pairs, ``rows`` increasing (the convention
    of ``scipy.optimize.linear_sum_assignment``).

    ``cost`` is a real 2-D array; an entry of ``+inf`` is a pair that may not be matched.
    Raises ``ValueError`` for NaN or ``-inf`` entries, and when no matching avoids the
    forbidden pairs (the cost matrix is infeasible), as SciPy does.
    """
    C = np.asarray(cost, dtype=float)
    if C.ndim != 2:
        raise ValueError(f"the cost matrix must be 2-D, not of shape {C.shape}")
    if np.any(np.isnan(C)) or np.any(C == -np.inf):
        raise ValueError("the cost matrix has a NaN or -inf entry")
    flip = C.shape[0] > C.shape[1]
    if flip:
        C = C.T
    n_rows, n_cols = C.shape
    u = np.zeros(n_rows)
    v = np.zeros(n_cols)
    col_of = np.full(n_rows, -1)
    row_of = np.full(n_cols, -1)
    for start in range(n_rows):
        dist = np.full(n_cols, np.inf)     # shortest reduced path cost to each column
        via = np.full(n_cols, -1)          # the row it is reached from
        row_seen = np.zeros(n_rows, bool)
        col_done = np.zeros(n_cols, bool)
        i, reach, sink = start, 0.0, -1
        while sink < 0:
            row_seen[i] = True
            through = reach + C[i] - u[i] - v     # +inf on a forbidden pair (u, v finite)
            better = ~col_done & (through < dist)
            dist[better] = through[better]
            via[better] = i
            open_dist = np.where(col_done, np.inf, dist)
            j = int(np.argmin(open_dist))
            # among the nearest columns, a free one ends the search at once
            near = np.flatnonzero(open_dist == open_dist[j])
            free = near[row_of[near] < 0]
            if free.size:
                j = int(free[0])
            reach = float(open_dist[j])
            if reach == np.inf:
                raise ValueError("the cost matrix is infeasible: every matching takes a "
                                 "forbidden (+inf) pair")
            col_done[j] = True
            if row_of[j] < 0:
                sink = j
            else:
                i = int(row_of[j])
        # new prices keep every reduced cost >= 0 and the matched ones at 0
        u[start] += reach
        others = row_seen.copy()
        others[start] = False
        u[others] += reach - dist[col_of[others]]
        v[col_done] -= reach - dist[col_done]
        j = sink                           # augment along the path back to ``start``
        while True:
            i = int(via[j])
            row_of[j] = i
            col_of[i], j = j, col_of[i]
            if i == start:
                break
    rows = np.arange(n_rows)
    if not flip:
        return rows, col_of.copy()
    order = np.argsort(col_of, kind="stable")
    return col_of[order], rows[order]
