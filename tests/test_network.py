import networkx as nx
import numpy as np
import pytest

from flexsync import Graph
from flexsync.network import resolve_delays

GRAPHS = {
    "cycle": Graph.cycle(5),
    "complete": Graph.complete(4),
    "star": Graph.star(6),
    "undirected path": Graph.path(5, directed=False),
    "random": Graph.random_strongly_connected(12, 0.2, seed=3),
}


@pytest.mark.parametrize("name", GRAPHS)
def test_laplacian_properties_of_strongly_connected_graphs(name):
    g = GRAPHS[name]
    lap = g.laplacian()
    assert np.allclose(lap @ np.ones(g.n_agents), 0)
    assert np.linalg.matrix_rank(lap) == g.n_agents - 1
    gamma = g.left_null_vector()
    assert np.all(gamma > 0)
    assert np.allclose(gamma @ lap, 0, atol=1e-12)
    assert g.is_strongly_connected()
    # The non-zero eigenvalues have positive real parts.
    ev = np.sort_complex(np.linalg.eigvals(lap))
    assert abs(ev[0]) < 1e-10 and np.all(ev[1:].real > 1e-9)


def test_laplacian_matches_definition_2_with_weights():
    g = Graph.from_edges(3, [(0, 1), (2, 1), (1, 0)], weights=[2.0, 0.5, 1.0])
    # Robot 1 hears 0 (weight 2) and 2 (weight 0.5); robot 0 hears 1.
    expected = np.array([[1.0, -1.0, 0.0], [-2.0, 2.5, -0.5], [0.0, 0.0, 0.0]])
    assert np.array_equal(g.laplacian(), expected)
    assert np.array_equal(g.in_degree(), [1.0, 2.5, 0.0])


def test_constructors_agree():
    a = Graph.cycle(4)
    b = Graph.from_adjacency(a.adjacency())
    c = Graph.from_networkx(a.to_networkx())
    d = Graph.from_edges(4, [(0, 1), (1, 2), (2, 3), (3, 0)])
    assert a == b == c == d
    # Robot i hears robot i - 1: the paper's cycle 1 -> 2 -> 3 -> 1.
    assert a.adjacency()[1, 0] == 1 and a.adjacency()[0, 3] == 1


def test_random_graph_is_seeded_and_strongly_connected():
    g1 = Graph.random_strongly_connected(20, 0.1, seed=7)
    g2 = Graph.random_strongly_connected(20, 0.1, seed=7)
    g3 = Graph.random_strongly_connected(20, 0.1, seed=8)
    assert g1 == g2 and g1 != g3
    assert nx.is_strongly_connected(g1.to_networkx())


@pytest.mark.parametrize(
    "build, message",
    [
        (lambda: Graph.from_edges(3, [(0, 0)]), "self-loop at node 0"),
        (lambda: Graph.from_edges(3, [(0, 5)]), "receiver 5 does not exist; agents are 0..2"),
        (lambda: Graph.from_edges(3, [(0, 1)], weights=[-1.0]), r"weights\[0\] must be > 0"),
        (lambda: Graph.from_edges(3, [(0, 1)], weights=[np.nan]), "weights must be finite"),
        (lambda: Graph.from_edges(3, [(0, 1), (0, 1)]), r"edge \(0, 1\) is given twice"),
        (lambda: Graph.from_edges(1, []), "n_agents must be an integer >= 2"),
        (lambda: Graph.from_adjacency(np.ones((2, 3))), "square matrix"),
        (lambda: Graph.from_adjacency([[0, -1], [1, 0]]), r"adjacency\[0, 1\] must be >= 0"),
        (lambda: Graph.from_adjacency([[1, 1], [1, 0]]), "self-loop"),
        (lambda: Graph.from_adjacency([[0, np.inf], [1, 0]]), "adjacency must be finite"),
    ],
)
def test_graph_validation_errors(build, message):
    with pytest.raises(ValueError, match=message):
        build()


def test_connectivity_errors_name_the_nodes():
    path = Graph.path(4)
    with pytest.raises(ValueError, match=r"node 0 cannot be reached from nodes \[1, 2, 3\]"):
        path.require("strong")
    path.require("spanning_tree")  # node 0 reaches everyone
    two_roots = Graph.from_edges(4, [(0, 1), (2, 3)])
    with pytest.raises(ValueError, match=r"no spanning tree.*nodes \[2, 3\]"):
        two_roots.require("spanning_tree")
    backwards = Graph.from_edges(3, [(1, 0), (2, 0)])
    with pytest.raises(ValueError, match=r"nodes \[1, 2\] cannot be reached from node 0"):
        backwards.require("strong")


def test_delays_in_every_form():
    g = Graph.cycle(3)  # channels by receiver: 2->0, 0->1, 1->2
    assert np.array_equal(resolve_delays(0.5, g), [0.5, 0.5, 0.5])
    mapping = {(2, 0): 0.1, (0, 1): 0.2, (1, 2): 0.3}
    assert np.array_equal(resolve_delays(mapping, g), [0.1, 0.2, 0.3])
    matrix = np.zeros((3, 3))
    matrix[0, 2], matrix[1, 0], matrix[2, 1] = 0.1, 0.2, 0.3
    assert np.array_equal(resolve_delays(matrix, g), [0.1, 0.2, 0.3])
    assert np.array_equal(resolve_delays([0.1, 0.2, 0.3], g), [0.1, 0.2, 0.3])


@pytest.mark.parametrize(
    "delays, message",
    [
        (-0.1, "delays must be >= 0: channel 2 -> 0 has delay -0.1"),
        (np.nan, "delays must be finite"),
        (
            {(2, 0): 0.1},
            r"delays missing for channels \(sender, receiver\): \[\(0, 1\), \(1, 2\)\]",
        ),
        ({(2, 0): 0.1, (0, 1): 0.1, (1, 2): 0.1, (0, 2): 1.0}, "do not exist: \\[\\(0, 2\\)\\]"),
        ([0.1, 0.2], "one value per channel \\(3\\)"),
    ],
)
def test_delay_validation_errors(delays, message):
    with pytest.raises(ValueError, match=message):
        resolve_delays(delays, Graph.cycle(3))


@pytest.mark.parametrize("key", [(0.9, 1), 0, (0, 1, 2), (True, 1)])
def test_delay_mapping_keys_must_be_integer_pairs(key):
    # (0.9, 1) used to be truncated to (0, 1) and accepted
    g = Graph.cycle(3)
    with pytest.raises(ValueError, match="keys must be \\(sender, receiver\\) pairs of integers"):
        resolve_delays({key: 0.1}, g)


@pytest.mark.parametrize(
    "build, error, message",
    [
        (
            lambda: Graph.from_edges(3, [(0, 1, 2)]),
            ValueError,
            r"pairs, got an array of shape \(1, 3\)",
        ),
        (lambda: Graph.from_edges(3, [("a", "b")]), TypeError, "edges must be numeric"),
        (lambda: Graph.from_edges(3, None), TypeError, "edges must be .* pairs, got None"),
        (
            lambda: Graph.from_edges(3, [(0, 1)], weights=["x"]),
            TypeError,
            "weights must be numeric",
        ),
        (lambda: Graph.random_strongly_connected(4, "a"), TypeError, "p must be a number"),
        (lambda: Graph.random_strongly_connected(4, 0.3, seed=-1), ValueError, "seed must be"),
    ],
)
def test_graph_constructors_name_the_bad_argument(build, error, message):
    with pytest.raises(error, match=message):
        build()
