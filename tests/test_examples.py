"""CI-sized runs of examples/sort.py and examples/shortest_path.py, and checks of their data.

Each training test trains on a tiny budget with a fixed seed and compares the test accuracy with
the accuracy of the same freshly built model on the same test batch. The metric is the balanced
accuracy (mean hit rate of the two classes) averaged over nodes and edges: a constant guess gets
0.5 however skewed the labels are, so only a model that learned something passes.
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load_example(name: str):
    spec = importlib.util.spec_from_file_location(f"graphblocks_example_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


sort = load_example("sort")
shortest_path = load_example("shortest_path")


def mean_balanced(acc: dict) -> float:
    return (acc["node_balanced"] + acc["edge_balanced"]) / 2


# ----------------------------------------------------------------------------- sort


def test_sort_labels_are_the_sorted_linked_list():
    graph, labels = sort.make_batch(np.random.default_rng(0), 5, (3, 9))
    graph.validate()
    for g, start in enumerate((torch.cumsum(graph.n_node, 0) - graph.n_node).tolist()):
        n = int(graph.n_node[g])
        values = graph.nodes[start : start + n, 0]
        in_graph = graph.edge_graph_index() == g
        assert int(in_graph.sum()) == n * (n - 1)  # fully connected, no self-edges
        assert torch.equal(labels.nodes[start : start + n], (values == values.min()).long())
        positive = labels.edges[in_graph] == 1
        senders, receivers = graph.senders[in_graph][positive], graph.receivers[in_graph][positive]
        linked = {(int(s) - start, int(r) - start) for s, r in zip(senders, receivers, strict=True)}
        order = torch.argsort(values).tolist()
        assert linked == set(zip(order[:-1], order[1:], strict=True))


def test_sort_trains_past_the_untrained_model():
    result = sort.train(
        steps=100, seed=0, batch_size=32, elements=(4, 7), test_elements=(4, 7), num_processing_steps=3, verbose=False
    )
    untrained, trained = mean_balanced(result["untrained"]), mean_balanced(result["test"])
    # Over 6 seeds this budget gave 0.87 to 0.96; the untrained model guesses one class (0.5).
    assert untrained < 0.55, result["untrained"]
    assert trained >= untrained + 0.2 and trained >= 0.75, result["test"]
    assert np.mean(result["losses"][-10:]) < np.mean(result["losses"][:10])


def test_sort_main_parses_its_arguments(capsys):
    result = sort.main(["--steps", "2", "--seed", "3", "--batch-size", "4", "--processing-steps", "2"])
    out = capsys.readouterr().out
    assert "final test accuracy" in out and "step     2  loss" in out
    assert len(result["losses"]) == 2


# ----------------------------------------------------------------------------- shortest path


def test_hop_counts_and_dijkstra_on_a_hand_made_graph():
    # 0 - 1 - 2 - 3 with a direct edge 0 - 3: fewest hops 0 -> 3 is 1; the shortest length depends
    # on the length of the direct edge.
    adjacency = np.zeros((1, 4, 4), dtype=bool)
    for i, j in [(0, 1), (1, 2), (2, 3), (0, 3)]:
        adjacency[0, i, j] = adjacency[0, j, i] = True
    hops = shortest_path.hop_counts(adjacency)[0]
    assert hops[0].tolist() == [0, 1, 2, 1] and hops[1].tolist() == [1, 0, 1, 2]
    for direct, expected in ((5.0, [0, 1, 2, 3]), (2.5, [0, 3])):
        lengths = np.where(adjacency, 1.0, np.inf)
        lengths[0, 0, 3] = lengths[0, 3, 0] = direct
        previous = shortest_path.shortest_path_trees(lengths, np.array([0]))[0]
        assert shortest_path.path_to(previous, 0, 3) == expected
    with pytest.raises(ValueError, match="nodes: expected 2 <= MIN < MAX"):
        shortest_path.make_batch(np.random.default_rng(0), 2, (1, 4))


def test_minimum_spanning_trees_match_networkx():
    nx = pytest.importorskip("networkx")  # the example does not need it; the test checks against it
    rng = np.random.default_rng(2)
    real = np.arange(7)[None] < np.array([[7], [4], [2]])
    pos = rng.uniform(size=(3, 7, 2))
    pair = real[:, :, None] & real[:, None, :] & ~np.eye(7, dtype=bool)
    distances = np.where(pair, np.linalg.norm(pos[:, :, None] - pos[:, None], axis=-1), np.inf)
    tree = shortest_path.minimum_spanning_trees(distances, real)
    for b, n in enumerate(real.sum(1)):
        complete = nx.Graph()
        complete.add_weighted_edges_from((i, j, distances[b, i, j]) for i in range(n) for j in range(i + 1, n))
        expected = nx.minimum_spanning_tree(complete).size(weight="weight")
        assert tree[b].sum() == n - 1 and (distances[b][tree[b]]).sum() == pytest.approx(expected)


def test_shortest_path_labels_are_a_shortest_path():
    nx = pytest.importorskip("networkx")
    graph, labels = shortest_path.make_batch(np.random.default_rng(1), 30, (5, 15))
    graph.validate()
    node_start = (torch.cumsum(graph.n_node, 0) - graph.n_node).tolist()
    for g in range(graph.num_graphs):
        nodes = range(node_start[g], node_start[g] + int(graph.n_node[g]))
        in_graph = (graph.edge_graph_index() == g).nonzero()[:, 0].tolist()
        digraph = nx.DiGraph()
        digraph.add_nodes_from(nodes)
        digraph.add_weighted_edges_from(
            (int(graph.senders[k]), int(graph.receivers[k]), float(graph.edges[k, 0])) for k in in_graph
        )
        assert nx.is_strongly_connected(digraph)  # the spanning tree joins everything
        start = node_start[g] + int(graph.nodes[nodes.start : nodes.stop, 3].argmax())
        end = node_start[g] + int(graph.nodes[nodes.start : nodes.stop, 4].argmax())
        assert start != end
        path_edges = [(int(graph.senders[k]), int(graph.receivers[k])) for k in in_graph if labels.edges[k]]
        walk = nx.DiGraph(path_edges)  # one simple path start -> end
        assert nx.is_directed_acyclic_graph(walk) and nx.has_path(walk, start, end)
        assert sorted(walk.nodes) == [i for i in nodes if labels.nodes[i]]
        assert len(path_edges) == len(walk.nodes) - 1
        length = sum(digraph.edges[e]["weight"] for e in path_edges)
        assert length == pytest.approx(nx.dijkstra_path_length(digraph, start, end))


def test_shortest_path_trains_past_the_untrained_model():
    result = shortest_path.train(
        steps=120,
        seed=0,
        batch_size=32,
        nodes=(6, 9),
        test_nodes=(6, 9),
        num_processing_steps=3,
        learning_rate=5e-3,
        verbose=False,
    )
    untrained, trained = mean_balanced(result["untrained"]), mean_balanced(result["test"])
    # At this budget the edges are sometimes still all "off the path" (balanced 0.5) while the nodes
    # are learned (about 0.8): the bound holds for both, over the 8 seeds tried (0.63 to 0.87).
    assert untrained < 0.55, result["untrained"]
    assert trained >= untrained + 0.1 and trained >= 0.6, result["test"]
    assert np.mean(result["losses"][-10:]) < np.mean(result["losses"][:10])


def test_shortest_path_main_parses_its_arguments(capsys):
    result = shortest_path.main(
        [
            "--steps",
            "2",
            "--seed",
            "3",
            "--batch-size",
            "4",
            "--processing-steps",
            "2",
            "--nodes",
            "5",
            "7",
            "--test-nodes",
            "5",
            "7",
        ]
    )
    assert "final test accuracy" in capsys.readouterr().out
    assert len(result["losses"]) == 2
