"""Knowledge graph: networkx import, node types, adjacency, normalisation, embeddings."""

import networkx as nx
import numpy as np
import pytest

from jaxgrasp import graph


def taskgrasp_like() -> nx.DiGraph:
    g = nx.DiGraph()
    g.add_edge("mug.n.01", "container.n.01")  # IsA
    g.add_edge("pan.n.01", "cooking_utensil.n.01")
    g.add_edge("container.n.01", "entity.n.01")
    g.add_edge("cooking_utensil.n.01", "entity.n.01")
    g.add_edge("mug.n.01", "drink")  # UsedForTask
    g.add_edge("mug.n.01", "pour")
    g.add_edge("pan.n.01", "pour")
    g.add_edge("pan.n.01", "pick up")
    return g


def test_from_networkx_types_and_index():
    kg = graph.from_networkx(taskgrasp_like())
    assert kg.num_nodes == 8
    assert set(kg.nodes_of_type("class")) == {"mug.n.01", "pan.n.01"}
    assert set(kg.nodes_of_type("task")) == {"drink", "pour", "pick up"}
    assert set(kg.nodes_of_type("hypernym")) == {"container.n.01", "cooking_utensil.n.01"}
    assert kg.nodes_of_type("root") == ("entity.n.01",)
    assert kg.names[kg.index("pick up")] == "pick up"
    with pytest.raises(KeyError, match="spoon"):
        kg.index("spoon.n.01")


def test_explicit_lists_override_heuristics():
    kg = graph.from_networkx(taskgrasp_like(), tasks=["drink", "pour", "pick up"],
                             classes=["mug.n.01"])
    assert kg.types[kg.index("pan.n.01")] == "hypernym"
    with pytest.raises(ValueError, match="not in the graph"):
        graph.from_networkx(taskgrasp_like(), tasks=["stir"])


def test_adjacency_symmetric_without_self_loops():
    g = taskgrasp_like()
    kg = graph.from_networkx(g)
    adj = kg.adjacency()
    assert adj.dtype == np.float32 and adj.shape == (8, 8)
    np.testing.assert_array_equal(adj, adj.T)
    assert np.all(np.diag(adj) == 0)
    assert adj.sum() == 2 * g.number_of_edges()
    assert adj[kg.index("mug.n.01"), kg.index("pour")] == 1
    assert adj[kg.index("pour"), kg.index("mug.n.01")] == 1


def test_from_edges_and_bad_edges():
    kg = graph.from_edges(["a.n.01", "t"], ["class", "task"], [("a.n.01", "t")])
    np.testing.assert_array_equal(kg.edges, [[0, 1]])
    with pytest.raises(ValueError, match="edges"):
        graph.from_edges(["a.n.01"], ["class"], [("a.n.01", "b")])
    with pytest.raises(ValueError, match="types"):
        graph.from_edges(["a.n.01"], ["object"], [])


def test_normalized_adjacency_matches_numpy():
    adj = graph.from_networkx(taskgrasp_like()).adjacency()
    a = adj + np.eye(len(adj))
    d = np.diag(1.0 / np.sqrt(a.sum(1)))
    np.testing.assert_allclose(np.asarray(graph.normalized_adjacency(adj)), d @ a @ d, rtol=1e-6)


def test_embedding_matrix():
    kg = graph.from_networkx(taskgrasp_like())
    vectors = {n: np.full(3, i, np.float32) for i, n in enumerate(kg.names)}
    emb = kg.embedding_matrix(vectors)
    assert emb.shape == (8, 3)
    np.testing.assert_array_equal(emb[:, 0], np.arange(8))
    del vectors["drink"]
    with pytest.raises(ValueError, match="drink"):
        kg.embedding_matrix(vectors)
