"""Communication networks: weighted digraphs, their Laplacian, and per-channel delays.

Convention (the paper's (2)): ``a_ij > 0`` when robot ``i`` *hears* robot ``j``, i.e.
there is a channel ``j -> i``. Edges given as pairs are ``(sender, receiver)``, arrows
from sender to receiver, as in a drawing of the digraph.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from flexsync._validation import as_float_array, check_finite, number, seed_value

if TYPE_CHECKING:  # networkx is imported by the conversions only (0.1 s at import)
    import networkx as nx

__all__ = ["Graph", "resolve_delays", "MAX_CHANNELS", "check_channel_count"]

#: Peak memory of a run per channel [bytes], measured on complete digraphs of 1,000
#: and 2,000 robots (the graph, its delays, the closed loop's and the kernel's copies).
BYTES_PER_CHANNEL = 400
#: Most channels a network may have (about 8 GB of channel data in a run).
MAX_CHANNELS = 20_000_000


def check_channel_count(count: float, what: str = "the network") -> None:
    """Refuse a network of more than :data:`MAX_CHANNELS` channels before it is built,
    naming the count and the memory it would take."""
    if count > MAX_CHANNELS:
        raise ValueError(
            f"{what} has {count:,.0f} channels, more than {MAX_CHANNELS:,}: a run would "
            f"need about {count * BYTES_PER_CHANNEL / 2**30:.0f} GiB for them "
            f"({BYTES_PER_CHANNEL} bytes per channel); use a sparser graph"
        )


@dataclass(frozen=True, eq=False)
class Graph:
    """A directed graph with non-negative channel weights, stored by receiver (CSR).

    Use the constructors :meth:`from_edges`, :meth:`from_adjacency`,
    :meth:`from_networkx` or the generators :meth:`cycle`, :meth:`path`,
    :meth:`complete`, :meth:`star`, :meth:`random_strongly_connected`.

    Attributes
    ----------
    n_agents : int
        Number of nodes ``N``.
    receivers, senders : ndarray of int, shape (E,)
        Channel ``e`` carries ``senders[e] -> receivers[e]``; sorted by receiver.
    weights : ndarray, shape (E,)
        Channel weights ``a_ij > 0``.
    indptr : ndarray of int, shape (N + 1,)
        Channels into receiver ``i`` are ``indptr[i]:indptr[i + 1]``.
    """

    n_agents: int
    receivers: np.ndarray
    senders: np.ndarray
    weights: np.ndarray
    indptr: np.ndarray

    @classmethod
    def from_edges(cls, n_agents: int, edges: Iterable[tuple[int, int]], weights=None) -> Graph:
        """Graph from ``(sender, receiver)`` pairs, with optional weights (default 1).

        Built sparse: memory and time grow with the number of edges, not ``N^2``.
        """
        n = _node_count(n_agents)
        try:
            listed = edges if isinstance(edges, np.ndarray) else list(edges)
        except TypeError:
            raise TypeError(f"edges must be (sender, receiver) pairs, got {edges!r}") from None
        check_channel_count(len(listed), "edges")
        pairs = as_float_array(listed, "edges")
        if pairs.size == 0:
            pairs = pairs.reshape(0, 2)
        if pairs.ndim != 2 or pairs.shape[1] != 2:
            raise ValueError(
                f"edges must be (sender, receiver) pairs, got an array of shape {pairs.shape}"
            )
        w = np.ones(len(pairs)) if weights is None else as_float_array(weights, "weights")
        if w.shape != (len(pairs),):
            raise ValueError(
                f"weights must have one entry per edge ({len(pairs)}), got shape {w.shape}"
            )
        bad = (pairs != np.round(pairs)) | (pairs < 0) | (pairs >= n) | ~np.isfinite(pairs)
        if np.any(bad):
            k, side = (int(v) for v in np.argwhere(bad)[0])
            role = ("sender", "receiver")[side]
            raise ValueError(
                f"edges[{k}]: {role} {pairs[k, side]:g} does not exist; agents are 0..{n - 1}"
            )
        loops = np.flatnonzero(pairs[:, 0] == pairs[:, 1])
        if loops.size:
            k = int(loops[0])
            raise ValueError(f"edges[{k}]: self-loop at node {int(pairs[k, 0])} is not allowed")
        check_finite(w, "weights")
        if np.any(w <= 0):
            k = int(np.argmax(w <= 0))
            raise ValueError(f"weights[{k}] must be > 0, got {float(w[k])!r}")
        senders, receivers = pairs.astype(np.int64).T
        key = receivers * n + senders
        order = np.argsort(key, kind="stable")
        twice = np.flatnonzero(np.diff(key[order]) == 0)
        if twice.size:
            k = int(order[twice[0] + 1])
            raise ValueError(f"edge ({senders[k]}, {receivers[k]}) is given twice")
        receivers, senders, w = receivers[order], senders[order], w[order]
        indptr = np.zeros(n + 1, dtype=np.int64)
        np.cumsum(np.bincount(receivers, minlength=n), out=indptr[1:])
        return cls(n_agents=n, receivers=receivers, senders=senders, weights=w, indptr=indptr)

    @classmethod
    def from_adjacency(cls, adjacency) -> Graph:
        """Graph from ``A`` with ``A[i, j] = a_ij``, the weight with which ``i`` hears ``j``."""
        a = np.array(adjacency, dtype=float)
        if a.ndim != 2 or a.shape[0] != a.shape[1]:
            raise ValueError(f"adjacency must be a square matrix, got shape {a.shape}")
        check_channel_count(np.count_nonzero(a), "adjacency")
        check_finite(a, "adjacency")
        if np.any(a < 0):
            i, j = np.argwhere(a < 0)[0]
            raise ValueError(f"adjacency[{i}, {j}] must be >= 0, got {float(a[i, j])!r}")
        if np.any(np.diag(a) != 0):
            i = int(np.flatnonzero(np.diag(a))[0])
            raise ValueError(f"adjacency[{i}, {i}] is a self-loop; the diagonal must be 0")
        m = csr_matrix(a)
        m.sort_indices()
        receivers = np.repeat(np.arange(a.shape[0]), np.diff(m.indptr))
        return cls(
            n_agents=_node_count(a.shape[0]),
            receivers=receivers,
            senders=m.indices.astype(np.int64),
            weights=m.data.astype(float),
            indptr=m.indptr.astype(np.int64),
        )

    @classmethod
    def from_networkx(cls, graph: nx.DiGraph, weight: str = "weight") -> Graph:
        """Graph from a :class:`networkx.DiGraph` on nodes ``0..N-1`` (edge ``u -> v``)."""
        import networkx as nx

        if not isinstance(graph, nx.DiGraph):
            raise TypeError(f"graph must be a networkx.DiGraph, got {type(graph).__name__}")
        n = graph.number_of_nodes()
        if sorted(graph.nodes) != list(range(n)):
            raise ValueError(f"graph nodes must be 0..{n - 1}, got {sorted(graph.nodes)}")
        edges = list(graph.edges(data=weight, default=1.0))
        return cls.from_edges(n, [(u, v) for u, v, _ in edges], [w for _, _, w in edges])

    @classmethod
    def cycle(cls, n_agents: int) -> Graph:
        """Directed cycle ``0 -> 1 -> ... -> N-1 -> 0`` (robot ``i`` hears ``i - 1``)."""
        n = _node_count(n_agents)
        return cls.from_edges(n, [(i, (i + 1) % n) for i in range(n)])

    @classmethod
    def path(cls, n_agents: int, *, directed: bool = True) -> Graph:
        """Path ``0 -> 1 -> ... -> N-1``; with ``directed=False`` both directions."""
        n = _node_count(n_agents)
        edges = [(i, i + 1) for i in range(n - 1)]
        if not directed:
            edges += [(i + 1, i) for i in range(n - 1)]
        return cls.from_edges(n, edges)

    @classmethod
    def complete(cls, n_agents: int) -> Graph:
        """Every robot hears every other robot (``N (N - 1)`` channels)."""
        n = _node_count(n_agents)
        check_channel_count(n * (n - 1), f"a complete digraph of {n} robots")
        return cls.from_adjacency(np.ones((n, n)) - np.eye(n))

    @classmethod
    def star(cls, n_agents: int) -> Graph:
        """Undirected star: hub 0 and each leaf hear each other."""
        n = _node_count(n_agents)
        return cls.from_edges(n, [(0, i) for i in range(1, n)] + [(i, 0) for i in range(1, n)])

    @classmethod
    def random_strongly_connected(
        cls, n_agents: int, p: float, *, seed: int | np.random.Generator | None = 0
    ) -> Graph:
        """Random digraph: a directed cycle through a random permutation (so it is
        strongly connected) plus every other channel with probability ``p``."""
        n = _node_count(n_agents)
        if not 0 <= number(p, "p") <= 1:
            raise ValueError(f"p must be in [0, 1], got {p!r}")
        if not (seed is None or isinstance(seed, np.random.Generator)):
            seed = seed_value(seed)
        expected = n + p * n * (n - 2)
        check_channel_count(expected, f"a random digraph of {n} robots with p = {p:g}")
        rng = np.random.default_rng(seed)
        order = rng.permutation(n)
        a = (rng.random((n, n)) < p).astype(float)
        a[order[(np.arange(n) + 1) % n], order] = 1.0
        np.fill_diagonal(a, 0.0)
        return cls.from_adjacency(a)

    @property
    def n_edges(self) -> int:
        """Number of channels ``E``."""
        return self.senders.shape[0]

    def adjacency(self) -> np.ndarray:
        """Dense ``A`` with ``A[i, j] = a_ij`` (``i`` hears ``j``)."""
        a = np.zeros((self.n_agents, self.n_agents))
        a[self.receivers, self.senders] = self.weights
        return a

    def laplacian(self) -> np.ndarray:
        """Laplacian ``L = diag(A 1) - A`` of the paper's (2); ``L 1 = 0``."""
        a = self.adjacency()
        return np.diag(a.sum(axis=1)) - a

    def in_degree(self) -> np.ndarray:
        """Weighted in-degree ``l_ii = sum_j a_ij`` of each robot."""
        return np.bincount(self.receivers, weights=self.weights, minlength=self.n_agents)

    def to_networkx(self) -> nx.DiGraph:
        """The graph as a :class:`networkx.DiGraph` with ``weight`` attributes."""
        import networkx as nx

        g = nx.DiGraph()
        g.add_nodes_from(range(self.n_agents))
        g.add_weighted_edges_from(zip(self.senders, self.receivers, self.weights, strict=True))
        return g

    def is_strongly_connected(self) -> bool:
        """Whether every robot's information reaches every other robot."""
        return connected_components(self._flow(), connection="strong")[0] == 1

    def spanning_tree_root(self) -> int | None:
        """A robot whose information reaches all others, or ``None`` if none does."""
        for root in range(self.n_agents):
            if len(breadth_first_order(self._flow(), root, return_predecessors=False)) == (
                self.n_agents
            ):
                return root
        return None

    def require(self, connectivity: str) -> None:
        """Raise ``ValueError`` unless the graph has ``connectivity``.

        Parameters
        ----------
        connectivity : {"strong", "spanning_tree", "none"}
            ``"strong"``: strongly connected (Proposition 2 needs a left null vector
            ``gamma > 0`` of ``L``); ``"spanning_tree"``: one robot reaches all (rank
            ``L = N - 1``, Proposition 1).
        """
        if connectivity == "none":
            return
        flow = self._flow()
        if connectivity == "strong":
            reach = breadth_first_order(flow, 0, return_predecessors=False)
            back = breadth_first_order(flow.T.tocsr(), 0, return_predecessors=False)
            missing = sorted(set(range(self.n_agents)) - set(reach))
            silent = sorted(set(range(self.n_agents)) - set(back))
            if missing:
                raise ValueError(
                    f"graph is not strongly connected: nodes {missing} cannot be reached "
                    "from node 0"
                )
            if silent:
                raise ValueError(
                    f"graph is not strongly connected: node 0 cannot be reached from nodes {silent}"
                )
        elif connectivity == "spanning_tree":
            if self.spanning_tree_root() is None:
                reach = breadth_first_order(flow, 0, return_predecessors=False)
                missing = sorted(set(range(self.n_agents)) - set(reach))
                raise ValueError(
                    "graph has no spanning tree (no robot's information reaches all "
                    f"others): e.g. nodes {missing} cannot be reached from node 0"
                )
        else:
            raise ValueError(
                f"connectivity must be 'strong', 'spanning_tree' or 'none', got {connectivity!r}"
            )

    def left_null_vector(self) -> np.ndarray:
        """``gamma`` with ``gamma^T L = 0``, normalised to sum 1 (positive when strongly
        connected)."""
        _, _, vh = np.linalg.svd(self.laplacian().T)
        gamma = vh[-1]
        return gamma / gamma.sum()

    def _flow(self) -> csr_matrix:
        """Sparse matrix with an entry ``(sender, receiver)`` per channel."""
        n = self.n_agents
        return csr_matrix((np.ones(self.n_edges), (self.senders, self.receivers)), shape=(n, n))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Graph):
            return NotImplemented
        return self.n_agents == other.n_agents and np.array_equal(
            self.adjacency(), other.adjacency()
        )

    def __repr__(self) -> str:
        return f"Graph(n_agents={self.n_agents}, n_edges={self.n_edges})"


def _edge_key(key) -> tuple[int, int]:
    """A ``(sender, receiver)`` key of a delay mapping, as two integers."""
    ok = isinstance(key, tuple) and len(key) == 2
    ok = ok and all(isinstance(k, int | np.integer) and not isinstance(k, bool) for k in key)
    if not ok:
        raise ValueError(
            f"delays: a mapping's keys must be (sender, receiver) pairs of integers, got {key!r}"
        )
    return int(key[0]), int(key[1])


def resolve_delays(delays, graph: Graph) -> np.ndarray:
    """Per-channel delays ``T_ij`` [s], one per edge of ``graph`` (in its edge order).

    Parameters
    ----------
    delays : float, mapping or array
        One value for every channel; a mapping ``{(sender, receiver): T}`` covering
        every channel; or a matrix ``T[i, j]`` (``i`` hears ``j``, like the adjacency).
    graph : Graph
        The network whose channels the delays belong to.
    """
    if isinstance(delays, Mapping):
        lookup = {_edge_key(key): v for key, v in delays.items()}
        known = set(zip(graph.senders.tolist(), graph.receivers.tolist(), strict=True))
        extra = sorted(set(lookup) - known)
        if extra:
            raise ValueError(f"delays given for channels that do not exist: {extra}")
        missing = sorted(known - set(lookup))
        if missing:
            raise ValueError(f"delays missing for channels (sender, receiver): {missing}")
        values = np.array(
            [lookup[(s, r)] for s, r in zip(graph.senders, graph.receivers, strict=True)],
            dtype=float,
        )
    else:
        arr = np.array(delays, dtype=float)
        if arr.ndim == 0:
            values = np.full(graph.n_edges, float(arr))
        elif arr.shape == (graph.n_agents, graph.n_agents):
            values = arr[graph.receivers, graph.senders]
        elif arr.shape == (graph.n_edges,):
            values = arr
        else:
            raise ValueError(
                "delays must be a number, a mapping {(sender, receiver): T}, an array of "
                f"one value per channel ({graph.n_edges}) or an {graph.n_agents}x"
                f"{graph.n_agents} matrix, got shape {arr.shape}"
            )
    check_finite(values, "delays")
    if np.any(values < 0):
        e = int(np.argmax(values < 0))
        raise ValueError(
            f"delays must be >= 0: channel {graph.senders[e]} -> {graph.receivers[e]} has "
            f"delay {float(values[e])!r}"
        )
    return values


def _node_count(n) -> int:
    if not isinstance(n, int | np.integer) or n < 2:
        raise ValueError(f"n_agents must be an integer >= 2, got {n!r}")
    return int(n)
