"""The TaskGrasp knowledge graph: object classes, their WordNet hypernyms, a root and the tasks.

Nodes are WordNet synsets (`scrub_brush.n.01`), the root `entity.n.01` and task names (`pick up`);
edges are `IsA` (class -> parent) and `UsedForTask` (class -> task). The GCN uses every edge in both
directions, so `adjacency()` is symmetric. Node order is the order given (for networkx graphs, the
order of `digraph.nodes`), and `index(name)` maps a name to its row.
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Iterable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "NODE_TYPES",
    "ROOT",
    "KnowledgeGraph",
    "from_edges",
    "from_networkx",
    "normalized_adjacency",
]

ROOT = "entity.n.01"
NODE_TYPES = ("class", "hypernym", "task", "root")
_SYNSET = re.compile(r".+\.[nvasr]\.\d+$")


@dataclasses.dataclass(frozen=True, eq=False)
class KnowledgeGraph:
    """An undirected view of the knowledge graph.

    Attributes:
      names: [K] node names.
      types: [K] node types, each one of NODE_TYPES.
      edges: [E, 2] int32 node-index pairs (as given; direction is ignored by `adjacency`).
    """

    names: tuple[str, ...]
    types: tuple[str, ...]
    edges: np.ndarray

    def __post_init__(self):
        if len(self.names) != len(self.types):
            raise ValueError(f"types: expected {len(self.names)} entries, got {len(self.types)}")
        if len(set(self.names)) != len(self.names):
            raise ValueError("names: node names must be unique")
        bad = sorted(set(self.types) - set(NODE_TYPES))
        if bad:
            raise ValueError(f"types: expected entries in {NODE_TYPES}, got {bad}")
        edges = np.asarray(self.edges, np.int32).reshape(-1, 2)
        if edges.size and (edges.min() < 0 or edges.max() >= len(self.names)):
            raise ValueError(
                f"edges: expected indices in [0, {len(self.names)}), "
                f"got {edges.min()}..{edges.max()}"
            )
        edges.setflags(write=False)
        object.__setattr__(self, "edges", edges)
        object.__setattr__(self, "_index", {n: i for i, n in enumerate(self.names)})

    @property
    def num_nodes(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Row of node `name`; KeyError when it is not in the graph."""
        try:
            return self._index[name]
        except KeyError:
            raise KeyError(f"node {name!r} is not in the knowledge graph") from None

    def nodes_of_type(self, node_type: str) -> tuple[str, ...]:
        """Names of the nodes of one type, in node order."""
        return tuple(n for n, t in zip(self.names, self.types) if t == node_type)

    def adjacency(self) -> np.ndarray:
        """[K, K] float32 symmetric 0/1 adjacency without self loops."""
        k = self.num_nodes
        adj = np.zeros((k, k), np.float32)
        adj[self.edges[:, 0], self.edges[:, 1]] = 1.0
        adj[self.edges[:, 1], self.edges[:, 0]] = 1.0
        np.fill_diagonal(adj, 0.0)
        return adj

    def embedding_matrix(self, vectors: Mapping[str, Sequence[float]]) -> np.ndarray:
        """Stacks per-node vectors (e.g. TaskGrasp's numberbatch_node2vec.pkl) into [K, E] float32.

        Raises:
          ValueError: when a node has no vector.
        """
        missing = [n for n in self.names if n not in vectors]
        if missing:
            raise ValueError(
                f"vectors: no embedding for {len(missing)} node(s), e.g. {missing[:5]}"
            )
        return np.stack([np.asarray(vectors[n], np.float32) for n in self.names])


def from_edges(
    names: Sequence[str], types: Sequence[str], edges: Iterable[tuple[str, str]]
) -> KnowledgeGraph:
    """Builds a graph from node names, their types and (name, name) edges."""
    index = {n: i for i, n in enumerate(names)}
    pairs = []
    for a, b in edges:
        if a not in index or b not in index:
            raise ValueError(f"edges: edge ({a!r}, {b!r}) names a node that is not in names")
        pairs.append((index[a], index[b]))
    return KnowledgeGraph(tuple(names), tuple(types), np.asarray(pairs, np.int32).reshape(-1, 2))


def from_networkx(
    digraph, tasks: Iterable[str] | None = None, classes: Iterable[str] | None = None
) -> KnowledgeGraph:
    """Builds a graph from TaskGrasp's `graph_data.pkl` DiGraph (IsA class -> parent, UsedForTask
    class -> task).

    Node types: `entity.n.01` is the root; `tasks` (default: the nodes that are not WordNet synset
    names, since task names like "pick up" are plain words) are tasks; `classes` (default: the
    synsets with no incoming edge, i.e. nothing IsA them) are classes; other synsets are hypernyms.

    Args:
      digraph: a `networkx.DiGraph` whose nodes are names.
      tasks: optional task names.
      classes: optional object class names.
    """
    names = [str(n) for n in digraph.nodes]
    task_set = set(tasks) if tasks is not None else {n for n in names if not _SYNSET.match(n)}
    if classes is not None:
        class_set = set(classes)
    else:
        class_set = {str(n) for n in digraph.nodes if digraph.in_degree(n) == 0} - task_set - {ROOT}
    missing = sorted((task_set | class_set) - set(names))
    if missing:
        raise ValueError(f"tasks/classes: not in the graph: {missing[:5]}")

    def node_type(name: str) -> str:
        if name == ROOT:
            return "root"
        if name in task_set:
            return "task"
        return "class" if name in class_set else "hypernym"

    edges = [(str(a), str(b)) for a, b in digraph.edges]
    return from_edges(names, [node_type(n) for n in names], edges)


def normalized_adjacency(adjacency: jax.Array) -> jax.Array:
    """Kipf & Welling propagation matrix `D^-1/2 (A + I) D^-1/2`.

    Args:
      adjacency: [..., K, K] symmetric 0/1 float adjacency without self loops.

    Returns:
      [..., K, K] float32.
    """
    a = adjacency + jnp.eye(adjacency.shape[-1], dtype=adjacency.dtype)
    d = jax.lax.rsqrt(jnp.sum(a, axis=-1))
    return a * d[..., :, None] * d[..., None, :]
