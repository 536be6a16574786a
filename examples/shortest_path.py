"""Find the shortest path between two marked nodes: graph_nets' shortest-path demo with graphblocks.

Each graph is a random geometric graph: nodes at uniform positions in the unit square, joined when
close (a geographic threshold graph: ``(w_i + w_j) / d_ij^2 >= theta`` with node weights
``w ~ Exp(1)``) and along a minimum spanning tree, so every graph is connected; every undirected
edge is two directed edges. Two nodes are marked start and end (the hop count between them drawn
uniformly among the counts the graph has, as the demo does), and the model labels the nodes on the
shortest path (by length, found by our own Dijkstra) and the directed edges along it from start
to end. Inputs: node ``[x, y, weight, is_start, is_end]``, edge ``[length]``, global ``[0]``.

The loss is a cross-entropy per field (nodes and edges) on the output of every processing step.
Accuracies are on the last step: per field the fraction of labels right and the balanced
accuracy (mean of the hit rates of the two classes, 0.5 for any constant guess, which matters
since most nodes and edges are off the path), and the fraction of graphs solved outright.

Plain numpy and torch: networkx is not needed. Differences from the demo: smaller graphs and
fewer processing steps by default so that it runs in seconds on a CPU.

    python examples/shortest_path.py            # about 25 s on one CPU core
    # graph_nets' own setting (minutes):
    python examples/shortest_path.py --steps 10000 --nodes 8 17 --test-nodes 16 33 --processing-steps 10 --lr 1e-3
"""

from __future__ import annotations

import argparse
from typing import NamedTuple, Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F

import graphblocks as gb


class Labels(NamedTuple):
    """Targets of a batch: ``nodes [N]`` and ``edges [E]`` int64, 1 on the shortest path."""

    nodes: torch.Tensor
    edges: torch.Tensor


# ----------------------------------------------------------------------------- graphs and paths
#
# A batch of B graphs is generated at once, padded to n = the largest graph: arrays [B, n] per
# node and [B, n, n] per node pair, with `real [B, n]` marking the nodes that exist. The loops
# below run over nodes (at most n times), never over graphs, so a batch costs a few hundred
# numpy calls whatever B is.


def minimum_spanning_trees(distances: np.ndarray, real: np.ndarray) -> np.ndarray:
    """``[B, n, n]`` edges (``parent -> child``) of a minimum spanning tree of each graph (Prim).

    ``distances [B, n, n]``: the complete graph of each batch entry; ``real [B, n]``: its nodes
    (node 0 is real in every graph, padding nodes come last).
    """
    B, n = real.shape
    rows = np.arange(B)
    in_tree = ~real.copy()
    in_tree[:, 0] = True
    best = distances[:, 0].copy()  # distance of each node to the tree
    parent = np.zeros((B, n), dtype=int)
    tree = np.zeros((B, n, n), dtype=bool)
    for _ in range(n - 1):
        candidates = np.where(in_tree, np.inf, best)
        j = candidates.argmin(1)
        growing = np.isfinite(candidates[rows, j])  # graphs that still have nodes outside the tree
        tree[rows[growing], parent[rows, j][growing], j[growing]] = True
        in_tree[rows, j] = True
        new = distances[rows, j]  # [B, n] distances from the node just added
        closer = new < best
        best = np.where(closer, new, best)
        parent = np.where(closer, j[:, None], parent)
    return tree


def hop_counts(adjacency: np.ndarray) -> np.ndarray:
    """``[B, n, n]`` fewest edges on a path between every two nodes (-1: no path), for the boolean
    ``[B, n, n]`` adjacency: breadth-first search from every node of every graph at once."""
    n = adjacency.shape[-1]
    eye = np.broadcast_to(np.eye(n, dtype=bool), adjacency.shape)
    hops = np.where(eye, 0, -1)
    reached = frontier = eye
    step = adjacency.astype(np.float64)
    distance = 0
    while frontier.any():
        distance += 1
        frontier = (frontier.astype(np.float64) @ step > 0) & ~reached
        hops[frontier] = distance
        reached = reached | frontier
    return hops


def shortest_path_trees(lengths: np.ndarray, start: np.ndarray) -> np.ndarray:
    """``[B, n]`` predecessor of each node on a shortest path from ``start [B]`` (Dijkstra; -1 for
    the start and unreachable nodes), for edge lengths ``[B, n, n]`` (``inf``: no edge)."""
    B, n = start.shape[0], lengths.shape[-1]
    rows = np.arange(B)
    dist = np.full((B, n), np.inf)
    dist[rows, start] = 0.0
    previous = np.full((B, n), -1)
    done = np.zeros((B, n), dtype=bool)
    for _ in range(n):
        u = np.where(done, np.inf, dist).argmin(1)  # the closest node not yet settled, per graph
        done[rows, u] = True
        candidate = dist[rows, u][:, None] + lengths[rows, u]
        better = candidate < dist
        dist = np.where(better, candidate, dist)
        previous = np.where(better, u[:, None], previous)
    return previous


def path_to(previous: np.ndarray, start: int, end: int) -> list[int]:
    """The nodes from ``start`` to ``end`` along the predecessors ``previous [n]`` of one graph."""
    path = [end]
    while path[-1] != start:
        path.append(int(previous[path[-1]]))
    return path[::-1]


def choose_endpoints(rng: np.random.Generator, hops: np.ndarray) -> tuple[int, int]:
    """A (start, end) pair of one graph: a hop count uniformly among those present, then a pair with it."""
    counts = np.unique(hops[hops > 0])
    pairs = np.argwhere(hops == rng.choice(counts))
    start, end = pairs[rng.integers(len(pairs))]
    return int(start), int(end)


def make_batch(
    rng: np.random.Generator, num_graphs: int, nodes: Sequence[int], theta: float = 20.0
) -> tuple[gb.GraphsTuple, Labels]:
    """``num_graphs`` random examples with node counts in ``[nodes[0], nodes[1])``, batched."""
    if not 2 <= nodes[0] < nodes[1]:
        raise ValueError(f"nodes: expected 2 <= MIN < MAX (a path needs two nodes), got {tuple(nodes)}")
    sizes = rng.integers(nodes[0], nodes[1], size=num_graphs)
    B, n = num_graphs, int(sizes.max())
    real = np.arange(n)[None] < sizes[:, None]
    pair = real[:, :, None] & real[:, None, :] & ~np.eye(n, dtype=bool)
    pos = rng.uniform(size=(B, n, 2))
    weight = rng.exponential(1.0, size=(B, n))
    distances = np.where(pair, np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1), np.inf)
    close = (weight[:, :, None] + weight[:, None]) / distances**2 >= theta  # inf distance: False
    tree = minimum_spanning_trees(distances, real)
    adjacency = close | tree | tree.transpose(0, 2, 1)
    hops = hop_counts(adjacency)
    start, end = np.array([choose_endpoints(rng, hops[b]) for b in range(B)]).T
    previous = shortest_path_trees(np.where(adjacency, distances, np.inf), start)
    on_path_nodes = np.zeros((B, n), dtype=bool)
    on_path_edges = np.zeros((B, n, n), dtype=bool)  # directed: from start towards end
    for b in range(B):
        path = path_to(previous[b], start[b], end[b])
        on_path_nodes[b, path] = True
        on_path_edges[b, path[:-1], path[1:]] = True
    flags = np.zeros((B, n, 2))
    flags[np.arange(B), start, 0] = flags[np.arange(B), end, 1] = 1.0
    # Real rows in batch order: the nodes of graph 0, then of graph 1, ...; edges likewise.
    g, senders, receivers = np.nonzero(adjacency)
    offsets = np.cumsum(sizes) - sizes
    graph = gb.GraphsTuple(
        nodes=torch.tensor(np.concatenate([pos, weight[..., None], flags], -1)[real], dtype=torch.float32),
        edges=torch.tensor(distances[g, senders, receivers][:, None], dtype=torch.float32),
        senders=torch.as_tensor(senders + offsets[g]),
        receivers=torch.as_tensor(receivers + offsets[g]),
        globals=torch.zeros(B, 1),
        n_node=torch.as_tensor(sizes),
        n_edge=torch.as_tensor(adjacency.sum((1, 2))),
    )
    labels = Labels(
        torch.as_tensor(on_path_nodes[real]).long(), torch.as_tensor(on_path_edges[g, senders, receivers]).long()
    )
    return graph, labels


# ----------------------------------------------------------------------------- model, loss, accuracy


def build_model(latent_size: int = 16, num_processing_steps: int = 5) -> gb.EncodeProcessDecode:
    """graph_nets' demo model: MLP encoder, GraphNetwork core, decoder, 2 logits per node and edge."""
    return gb.EncodeProcessDecode.from_mlps(
        edge_output_size=2, node_output_size=2, latent_size=latent_size, num_processing_steps=num_processing_steps
    )


def loss_per_field(outputs: Sequence[gb.GraphsTuple], labels: Labels) -> dict[str, torch.Tensor]:
    """Cross-entropy of the node and the edge labels, each averaged over the processing steps."""
    return {
        "nodes": sum(F.cross_entropy(out.nodes, labels.nodes) for out in outputs) / len(outputs),
        "edges": sum(F.cross_entropy(out.edges, labels.edges) for out in outputs) / len(outputs),
    }


def balanced_accuracy(predicted: torch.Tensor, target: torch.Tensor) -> float:
    """Mean over the classes present of the fraction of their rows predicted right."""
    rates = [(predicted[target == c] == c).float().mean() for c in (0, 1) if bool((target == c).any())]
    return float(torch.stack(rates).mean())


def accuracies(output: gb.GraphsTuple, labels: Labels) -> dict[str, float]:
    """Accuracies of the last step's output: per field plain and balanced, and graphs solved."""
    nodes, edges = output.nodes.argmax(-1), output.edges.argmax(-1)
    wrong_nodes = gb.aggregate((nodes != labels.nodes).float()[:, None], output.node_graph_index(), output.num_graphs)
    wrong_edges = gb.aggregate((edges != labels.edges).float()[:, None], output.edge_graph_index(), output.num_graphs)
    return {
        "node_acc": float((nodes == labels.nodes).float().mean()),
        "edge_acc": float((edges == labels.edges).float().mean()),
        "node_balanced": balanced_accuracy(nodes, labels.nodes),
        "edge_balanced": balanced_accuracy(edges, labels.edges),
        "solved": float(((wrong_nodes + wrong_edges) == 0).float().mean()),
    }


@torch.no_grad()
def evaluate(model: gb.EncodeProcessDecode, graph: gb.GraphsTuple, labels: Labels) -> dict[str, float]:
    return accuracies(model(graph)[-1], labels)


# ----------------------------------------------------------------------------- training


def train(
    steps: int = 300,
    seed: int = 0,
    batch_size: int = 32,
    nodes: Sequence[int] = (8, 13),
    test_nodes: Sequence[int] = (8, 13),
    num_processing_steps: int = 5,
    latent_size: int = 16,
    learning_rate: float = 3e-3,
    theta: float = 20.0,
    log_every: int = 100,
    verbose: bool = True,
) -> dict:
    """Train on fresh random graphs every step; returns the test accuracies before and after training.

    Returns ``{"untrained": test accuracies of the freshly built model, "test": after training,
    "losses": per step}``.
    """
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    test_graph, test_labels = make_batch(rng, 100, test_nodes, theta)
    model = build_model(latent_size, num_processing_steps)
    untrained = evaluate(model, test_graph, test_labels)  # also materializes the lazy layers
    optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate)
    losses: list[float] = []
    for step in range(1, steps + 1):
        graph, labels = make_batch(rng, batch_size, nodes, theta)
        outputs = model(graph)
        per_field = loss_per_field(outputs, labels)
        loss = per_field["nodes"] + per_field["edges"]
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
        if verbose and (step % log_every == 0 or step == steps):
            acc = accuracies(outputs[-1].map(torch.detach), labels)
            print(
                f"step {step:5d}  loss {loss.item():.4f} (nodes {per_field['nodes'].item():.4f}, edges "
                f"{per_field['edges'].item():.4f})  train acc nodes {acc['node_acc']:.3f} edges "
                f"{acc['edge_acc']:.3f}  balanced nodes {acc['node_balanced']:.3f} edges "
                f"{acc['edge_balanced']:.3f}  solved {acc['solved']:.2f}"
            )
    return {"untrained": untrained, "test": evaluate(model, test_graph, test_labels), "losses": losses}


def _format(acc: dict[str, float]) -> str:
    return "  ".join(f"{k} {v:.3f}" for k, v in acc.items())


def main(argv: Optional[Sequence[str]] = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=300, help="training steps (one fresh batch each)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument(
        "--nodes",
        type=int,
        nargs=2,
        default=(8, 13),
        metavar=("MIN", "MAX"),
        help="nodes per training graph, in [MIN, MAX)",
    )
    parser.add_argument(
        "--test-nodes",
        type=int,
        nargs=2,
        default=(8, 13),
        metavar=("MIN", "MAX"),
        help="nodes per test graph, in [MIN, MAX)",
    )
    parser.add_argument("--processing-steps", type=int, default=5)
    parser.add_argument("--latent", type=int, default=16)
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--theta", type=float, default=20.0, help="threshold of the geographic graph (larger: sparser)")
    parser.add_argument("--log-every", type=int, default=100)
    parser.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (the ops are small: more threads mostly wait on each other)",
    )
    args = parser.parse_args(argv)
    torch.set_num_threads(args.threads)
    result = train(
        args.steps,
        args.seed,
        args.batch_size,
        args.nodes,
        args.test_nodes,
        args.processing_steps,
        args.latent,
        args.lr,
        args.theta,
        args.log_every,
    )
    print(f"untrained test accuracy: {_format(result['untrained'])}")
    print(f"final test accuracy:     {_format(result['test'])}")
    return result


if __name__ == "__main__":
    main()
