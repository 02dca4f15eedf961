"""Walker/Vose alias tables, built in float64 (a float32 build loses lights' probability
when there are millions of them: see tests/test_numerics.py).

The device draws a cell uniformly and keeps it when a 24-bit coin is below the cell's
`prob`, else takes its alias. `prob` is rounded to that coin's grid (never to 0 for a cell
with mass), and the pmf stored for each light is the one the rounded table realises, so the
pmf the sampler reports is its true selection probability.
"""

from __future__ import annotations

import numpy as np

from manylights.renderer.records import ALIAS_DTYPE

COIN_BITS = 24


def build_alias_table(weights: np.ndarray) -> np.ndarray:
    """ALIAS_DTYPE records for lights chosen with probability proportional to `weights`
    (non-negative, finite). All-zero weights give a table whose every draw is NO_LIGHT (-1)."""
    w = np.asarray(weights, np.float64)
    n = w.shape[0]
    table = np.zeros(max(n, 1), ALIAS_DTYPE)
    if n == 0:
        return table
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        raise ValueError("alias table weights must be finite and non-negative")
    total = w.sum(dtype=np.float64)
    if total == 0:
        table["alias"] = -1
        return table
    q = w * (n / total)                      # mean 1
    prob = np.ones(n)
    alias = np.arange(n, dtype=np.int64)
    small = [int(i) for i in np.flatnonzero(q < 1.0)]
    large = [int(i) for i in np.flatnonzero(q >= 1.0)]
    ql = q.tolist()
    # Vose (1991): pair each under-full cell with an over-full one; the loop is O(N) in plain
    # Python floats (numpy scalar access would be ten times slower).
    while small and large:
        s = small.pop()
        g = large[-1]
        prob[s] = ql[s]
        alias[s] = g
        ql[g] = (ql[g] + ql[s]) - 1.0
        if ql[g] < 1.0:
            large.pop()
            small.append(g)
    # Whatever is left is full up to rounding.
    prob[small] = 1.0
    prob[large] = 1.0
    # Round to the coin's grid: keep when coin < prob, coin in {k 2^-24}.
    grid = float(1 << COIN_BITS)
    prob_q = np.round(prob * grid) / grid
    prob_q = np.where((prob > 0) & (prob_q == 0), 1.0 / grid, prob_q)
    prob_q = np.where(prob_q >= 1.0, 1.0, prob_q)
    alias = np.where(prob_q >= 1.0, np.arange(n), alias)
    realised = prob_q.copy()
    np.add.at(realised, alias, 1.0 - prob_q)
    realised /= n
    table["prob"][:n] = prob_q
    table["alias"][:n] = alias
    table["pmf"][:n] = realised
    return table


def alias_pmf(table: np.ndarray, n: int) -> np.ndarray:
    """The selection probability each light gets from a table (float64)."""
    prob = table["prob"][:n].astype(np.float64)
    alias = table["alias"][:n].astype(np.int64)
    p = prob.copy()
    ok = alias >= 0
    np.add.at(p, alias[ok], (1.0 - prob)[ok])
    return p / n
