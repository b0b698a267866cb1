"""Communication graphs of leader-follower and containment studies: adjacency, Laplacians, checks.

Convention (paper P1 §2.A): ``A[i, j] = a_ij > 0`` means robot j sends its state to robot i
(edge j → i, i listens to j). Leaders only transmit (their rows are zero). Errors are plain
``ValueError``s with a clear message; studies turn them into one-line ``ConfigError``s.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

Array = NDArray[np.float64]


def adjacency_from_matrix(rows: ArrayLike, names: Sequence[str] | None = None) -> Array:
    """Validate a square weighted adjacency matrix (finite, ≥ 0, zero diagonal) and return it."""
    try:
        A = np.array(rows, dtype=float)
    except (TypeError, ValueError):
        raise ValueError("the adjacency matrix must be a list of rows of numbers") from None
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"the adjacency matrix must be square, got shape {A.shape}")
    if names is not None and len(names) != A.shape[0]:
        raise ValueError(f"the adjacency matrix has {A.shape[0]} rows but there are "
                         f"{len(names)} robots ({', '.join(names)})")
    if not np.all(np.isfinite(A)):
        raise ValueError("the adjacency matrix has non-finite entries")
    if np.any(A < 0):
        i, j = np.argwhere(A < 0)[0]
        raise ValueError(f"negative weight a[{_nm(names, i)}][{_nm(names, j)}] = {A[i, j]:g}")
    if np.any(np.diag(A) != 0):
        i = int(np.flatnonzero(np.diag(A))[0])
        raise ValueError(f"self-loop a[{_nm(names, i)}][{_nm(names, i)}] must be 0")
    return A


def adjacency_from_edges(names: Sequence[str],
                         edges: Iterable[tuple[str, str] | tuple[str, str, float]]) -> Array:
    """Adjacency from ``(sender, receiver[, weight])`` edges over robots ``names``."""
    index = {n: k for k, n in enumerate(names)}
    if len(index) != len(names):
        raise ValueError("duplicate robot names in the graph")
    A = np.zeros((len(names), len(names)))
    for edge in edges:
        if len(edge) not in (2, 3):
            raise ValueError(f"an edge is (sender, receiver[, weight]), got {edge!r}")
        src, dst = edge[0], edge[1]
        weight = float(edge[2]) if len(edge) == 3 else 1.0  # type: ignore[misc]
        for n in (src, dst):
            if n not in index:
                raise ValueError(f"edge {src} -> {dst}: unknown robot '{n}'")
        if src == dst:
            raise ValueError(f"edge {src} -> {dst}: self-loop")
        if not (np.isfinite(weight) and weight > 0):
            raise ValueError(f"edge {src} -> {dst}: weight must be > 0, got {weight:g}")
        if A[index[dst], index[src]] != 0:
            raise ValueError(f"edge {src} -> {dst} given twice")
        A[index[dst], index[src]] = weight
    return A


def laplacian(A: ArrayLike) -> Array:
    """L = D − A with D the in-degree matrix (row sums)."""
    A = np.asarray(A, dtype=float)
    return np.asarray(np.diag(A.sum(axis=1)) - A)


def follower_laplacian(A: ArrayLike, followers: Sequence[int]) -> Array:
    """L̄ = D̄ − Ā of the follower subgraph (degrees counted among followers only)."""
    A = np.asarray(A, dtype=float)
    idx = list(followers)
    return laplacian(A[np.ix_(idx, idx)])


def pinning(A: ArrayLike, followers: Sequence[int], leaders: Sequence[int]) -> Array:
    """Leader-to-follower weights, shape (n_followers, n_leaders): column l is b_i = a_{i,l}.

    For one leader, ``np.diag(pinning(...)[:, 0])`` is the paper's B.
    """
    A = np.asarray(A, dtype=float)
    return np.asarray(A[np.ix_(list(followers), list(leaders))])


def reachable_from(A: ArrayLike, sources: Iterable[int]) -> set[int]:
    """Nodes reached along information flow (j → i when a_ij > 0) from any of ``sources``."""
    A = np.asarray(A, dtype=float)
    flow = csr_matrix((A.T > 0).astype(float))  # flow[j, i] = 1 when j sends to i
    reached: set[int] = set()
    for s in sources:
        order = breadth_first_order(flow, int(s), directed=True, return_predecessors=False)
        reached.update(int(k) for k in np.atleast_1d(order))
    return reached


def has_spanning_tree_from(A: ArrayLike, root: int) -> bool:
    """True when every node is reachable from ``root`` (a directed spanning tree rooted there)."""
    A = np.asarray(A, dtype=float)
    return len(reachable_from(A, [root])) == A.shape[0]


def unreachable_followers(A: ArrayLike, followers: Sequence[int],
                          leaders: Sequence[int]) -> list[int]:
    """Followers with no directed path from any leader (in the order given)."""
    reached = reachable_from(A, leaders)
    return [f for f in followers if f not in reached]


def follower_components(A: ArrayLike, followers: Sequence[int]) -> list[list[int]]:
    """Connected components (links taken undirected) of the follower subgraph, as node indices.

    Each component is sorted in the order of ``followers``; components are ordered by their
    first member. In P1 (eq. 35) each component's follower commands solve one linear system.
    """
    A = np.asarray(A, dtype=float)
    idx = list(followers)
    if not idx:
        return []
    sub = A[np.ix_(idx, idx)]
    n_comp, labels = connected_components(csr_matrix(sub > 0), directed=True,
                                          connection="weak")
    comps: dict[int, list[int]] = {}
    for pos, lab in enumerate(labels):
        comps.setdefault(int(lab), []).append(idx[pos])
    return sorted(comps.values(), key=lambda c: idx.index(c[0]))


def check_leader_follower(A: ArrayLike, followers: Sequence[int], leaders: Sequence[int],
                          names: Sequence[str] | None = None) -> None:
    """Raise ``ValueError`` unless leaders only transmit and every follower hears a leader.

    For one leader this is the paper's condition "the graph has a spanning tree rooted at the
    leader", which makes L̄ + B invertible (eq. 36).
    """
    A = np.asarray(A, dtype=float)
    for lead in leaders:
        senders = np.flatnonzero(A[lead] > 0)
        if senders.size:
            raise ValueError(f"the leader {_nm(names, lead)} must only transmit, but it listens "
                             f"to {', '.join(_nm(names, int(j)) for j in senders)}")
    lost = unreachable_followers(A, followers, leaders)
    if lost:
        who = ", ".join(_nm(names, f) for f in lost)
        srcs = ", ".join(_nm(names, ld) for ld in leaders)
        raise ValueError(f"no spanning tree from the leader: follower(s) {who} have no path "
                         f"from {srcs}")


def pinned_laplacian(A: ArrayLike, followers: Sequence[int], leader: int) -> Array:
    """L̄ + B for a single leader; invertible iff every follower has a path from the leader."""
    b = pinning(A, followers, [leader])[:, 0]
    return np.asarray(follower_laplacian(A, followers) + np.diag(b))


def _nm(names: Sequence[str] | None, i: int) -> str:
    return str(names[i]) if names is not None else str(i)
