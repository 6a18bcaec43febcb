"""Who is whose neighbour: everyone within radius r (inclusive), eq. (4)'s N_i.

The fast search is a cell grid in numpy (near-linear in N, ~200 ns per agent at
the paper's density of ~12 neighbours, one core): cells of side r/2 (a hair
more, so rounding never separates a pair by more than two cells), agents sorted
into row-major cell order by two stable radix passes, and for each agent the
agents after it in its own cell and the next two cells of its row, and in five
consecutive cells of each of the next two rows: a half stencil, so every pair is
tested once. Those candidate ranges are contiguous in the sorted order, so they
are generated with np.repeat, tested in chunks of agents that stay in cache, and
kept if |p_j - p_i| <= r exactly as the dense oracle decides it. A swarm spread
so thin that the grid would have more than 16 cells per agent (or a radius of 0,
or non-finite positions), and a swarm of fewer than 256 agents, where the tree is
faster, go to scipy's k-d tree instead.
"""

from __future__ import annotations

import numpy as np

_CELLS_PER_RADIUS = 2  # cell side r/2: 12.5 candidates per agent at ~6 pairs (side r: 18)
_MAX_CELLS_PER_AGENT = 16  # sparser than this: the k-d tree
_CHUNK = 4096  # agents per block of candidate generation (temporaries stay in L2)
_KDTREE_BELOW = 256  # fewer agents: the k-d tree is faster (the grid costs ~40 us of numpy calls)


def neighbour_pairs(positions_m: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Directed pairs (owner, other) of distinct agents at distance <= radius_m.

    positions_m is (N, 2). Each unordered pair appears twice, once per direction:
    first every pair (i, j), then the same pairs as (j, i). Near-linear in N.
    """
    positions_m = np.ascontiguousarray(positions_m, dtype=np.float64).reshape(-1, 2)
    n = len(positions_m)
    if n < 2:
        empty = np.empty(0, dtype=np.intp)
        return empty, empty
    found = None if n < _KDTREE_BELOW else _grid_half_pairs(positions_m, radius_m)
    if found is None:
        # Imported here: scipy costs every agent process ~30 MB, and the live
        # agent only ever needs within_radius.
        from scipy.spatial import cKDTree

        return _both_directions(cKDTree(positions_m).query_pairs(radius_m, output_type="ndarray"))
    # Write each output once: the pairs (i, j), then the same pairs reversed.
    order, parts_i, parts_j = found
    half = sum(len(p) for p in parts_i)
    owner = np.empty(2 * half, dtype=np.intp)
    other = np.empty(2 * half, dtype=np.intp)
    s = 0
    for i, j in zip(parts_i, parts_j):
        e = s + len(i)
        np.take(order, i, out=owner[s:e])
        np.take(order, j, out=other[s:e])
        s = e
    owner[half:] = other[:half]
    other[half:] = owner[:half]
    return owner, other


def dense_neighbour_pairs(positions_m: np.ndarray, radius_m: float) -> tuple[np.ndarray, np.ndarray]:
    """The O(N^2) oracle for neighbour_pairs, kept for tests."""
    positions_m = np.asarray(positions_m, dtype=float)
    diff = positions_m[:, None, :] - positions_m[None, :, :]
    dist = np.sqrt((diff**2).sum(axis=2))
    within = dist <= radius_m
    np.fill_diagonal(within, False)
    i, j = np.nonzero(np.triu(within))
    return _both_directions(np.stack((i, j), axis=1))


def within_radius(own_ne_m: np.ndarray, others_ne_m: np.ndarray, radius_m: float) -> np.ndarray:
    """Boolean mask of the rows of others_ne_m (K, 2) within radius_m of own_ne_m (2,)."""
    others = np.asarray(others_ne_m, dtype=float).reshape(-1, 2)
    diff = others - np.asarray(own_ne_m, dtype=float).reshape(1, 2)
    return np.sqrt((diff**2).sum(axis=1)) <= radius_m


def pair_offsets(positions_m: np.ndarray, owner: np.ndarray, other: np.ndarray) -> np.ndarray:
    """(K, 2) offsets p_other - p_owner for the pairs."""
    z = _as_complex(positions_m)  # one 16-byte gather per pair instead of a row gather
    dz = z[other]
    dz -= z[owner]
    return dz.view(np.float64).reshape(-1, 2)


def _as_complex(positions_m: np.ndarray) -> np.ndarray:
    """(N,) complex view north + j east of (N, 2) float positions (a copy if not contiguous)."""
    p = np.ascontiguousarray(positions_m, dtype=np.float64).reshape(-1, 2)
    return p.view(np.complex128).reshape(-1)


def _both_directions(pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pairs = pairs.astype(np.intp, copy=False).reshape(-1, 2)
    owner = np.concatenate((pairs[:, 0], pairs[:, 1]))
    other = np.concatenate((pairs[:, 1], pairs[:, 0]))
    return owner, other


def _radius_sq_limit(radius_m: float) -> float:
    """The largest double t with sqrt(t) <= radius_m: d2 <= t exactly when sqrt(d2) <= r."""
    t = radius_m * radius_m
    while np.sqrt(t) > radius_m:
        t = float(np.nextafter(t, -np.inf))
    while np.sqrt(np.nextafter(t, np.inf)) <= radius_m:
        t = float(np.nextafter(t, np.inf))
    return t


def _grid_half_pairs(positions_m: np.ndarray, radius_m: float):
    """Unordered pairs within radius_m on the cell grid (see the module docstring).

    Returns (order, i parts, j parts) where i < j index the agents sorted by
    cell (order maps them back); or None when the grid does not suit the input (the caller uses the k-d tree).
    """
    n = len(positions_m)
    k = _CELLS_PER_RADIUS
    if not radius_m > 0.0 or not np.isfinite(positions_m).all():
        return None
    cell_m = radius_m / k * (1.0 + 1e-9)
    x = positions_m[:, 0]
    y = positions_m[:, 1]
    cx = ((x - x.min()) / cell_m).astype(np.int64)
    cy = ((y - y.min()) / cell_m).astype(np.int64) + k  # k empty columns on the left,
    n_cols = int(cy.max()) + 1 + k  # and on the right: ranges never wrap into a neighbour row
    n_rows = int(cx.max()) + 1 + k  # k empty rows at the end
    n_cells = n_rows * n_cols
    if n_cells > _MAX_CELLS_PER_AGENT * n + 1024:
        return None
    if n_rows < 65536 and n_cols < 65536:  # LSD radix sort: by column, then stably by row
        by_col = np.argsort(cy.astype(np.uint16), kind="stable")
        order = by_col[np.argsort(cx.astype(np.uint16)[by_col], kind="stable")]
    else:
        order = np.argsort(cx * n_cols + cy, kind="stable")
    cell_id = cx[order] * n_cols + cy[order]
    start = np.zeros(n_cells + 1, dtype=np.intp)  # sorted agents of cell c: start[c]:start[c+1]
    np.cumsum(np.bincount(cell_id, minlength=n_cells), out=start[1:])
    z = _as_complex(positions_m)[order]
    limit = _radius_sq_limit(radius_m)
    parts_i: list[np.ndarray] = []
    parts_j: list[np.ndarray] = []
    for a0 in range(0, n, _CHUNK):
        a1 = min(n, a0 + _CHUNK)
        cid = cell_id[a0:a1]
        me = np.arange(a0, a1, dtype=np.intp)
        # One candidate range [lo, hi) of sorted indices per agent and stencil row.
        lo = [me + 1]
        hi = [start[cid + (k + 1)]]
        for row in range(1, k + 1):
            base = cid + row * n_cols
            lo.append(start[base - k])
            hi.append(start[base + (k + 1)])
        lo_all = np.concatenate(lo)
        length = np.concatenate(hi) - lo_all
        np.maximum(length, 0, out=length)
        total = int(length.sum())
        first = np.cumsum(length) - length
        i = np.repeat(np.tile(me, k + 1), length)
        j = np.repeat(lo_all - first, length)
        j += np.arange(total, dtype=np.intp)
        dz = z[j]
        dz -= z[i]
        d2 = dz.real * dz.real
        d2 += dz.imag * dz.imag
        keep = np.flatnonzero(d2 <= limit)
        parts_i.append(i[keep])
        parts_j.append(j[keep])
    return order, parts_i, parts_j
