"""Learn to sort a list: graph_nets' sort demo with graphblocks' EncodeProcessDecode.

Each list of numbers is a fully connected graph (every ordered pair of distinct elements is an
edge). The model labels the edges "the receiver is the next larger element after the sender" and
the nodes "is the minimum": the sorted order as a linked list. Inputs are the values as node
features ``[N, 1]`` and zero edge ``[E, 1]`` and global ``[G, 1]`` features, as in the demo.

The loss is a cross-entropy per field (nodes and edges), on the output of every processing step
(the demo's choice: it pushes the model to solve the task in few steps). Accuracies are on the
last step: per field the fraction of labels right and the balanced accuracy (mean of the hit
rates of the two classes, 0.5 for any constant guess, which matters since few labels are
positive), and the fraction of lists solved outright.

Differences from the demo: no self-edges; small lists and few steps by default so that it runs in
seconds on a CPU; a held-out batch of larger lists (``--test-elements``) for generalization.

    python examples/sort.py                     # about 25 s on one CPU core
    # graph_nets' own setting (minutes):
    python examples/sort.py --steps 3000 --elements 8 17 --test-elements 16 33 --processing-steps 10 --lr 1e-3
"""

from __future__ import annotations

import argparse
from typing import NamedTuple, Optional, Sequence

import numpy as np
import torch
import torch.nn.functional as F

import graphblocks as gb


class Labels(NamedTuple):
    """Targets of a batch: ``nodes [N]`` and ``edges [E]`` int64 in ``{0, 1}``."""

    nodes: torch.Tensor
    edges: torch.Tensor


def make_batch(rng: np.random.Generator, num_graphs: int, elements: Sequence[int]) -> tuple[gb.GraphsTuple, Labels]:
    """``num_graphs`` random lists with sizes in ``[elements[0], elements[1])``, as graphs and labels."""
    sizes = rng.integers(elements[0], elements[1], size=num_graphs)
    values, senders, receivers, node_labels, edge_labels = [], [], [], [], []
    offset = 0
    for n in sizes:
        x = rng.uniform(size=n)
        rank = np.argsort(np.argsort(x))  # rank[i]: position of element i once sorted
        s, r = np.nonzero(~np.eye(n, dtype=bool))  # every ordered pair of distinct elements
        values.append(x)
        senders.append(s + offset)
        receivers.append(r + offset)
        node_labels.append(rank == 0)
        edge_labels.append(rank[r] == rank[s] + 1)
        offset += n
    n_edge = sizes * (sizes - 1)
    graph = gb.GraphsTuple(
        nodes=torch.tensor(np.concatenate(values), dtype=torch.float32)[:, None],
        edges=torch.zeros(int(n_edge.sum()), 1),
        senders=torch.as_tensor(np.concatenate(senders)),
        receivers=torch.as_tensor(np.concatenate(receivers)),
        globals=torch.zeros(num_graphs, 1),
        n_node=torch.as_tensor(sizes),
        n_edge=torch.as_tensor(n_edge),
    )
    labels = Labels(
        torch.as_tensor(np.concatenate(node_labels)).long(), torch.as_tensor(np.concatenate(edge_labels)).long()
    )
    return graph, labels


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
    """Accuracies of the last step's output: per field plain and balanced, and lists solved."""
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


def train(
    steps: int = 300,
    seed: int = 0,
    batch_size: int = 32,
    elements: Sequence[int] = (5, 9),
    test_elements: Sequence[int] = (9, 13),
    num_processing_steps: int = 5,
    latent_size: int = 16,
    learning_rate: float = 3e-3,
    log_every: int = 100,
    verbose: bool = True,
) -> dict:
    """Train on fresh random lists every step; returns the test accuracies before and after training.

    Returns ``{"untrained": test accuracies of the freshly built model, "test": after training
    (lists of ``test_elements``), "train": on a last training-sized batch, "losses": per step}``.
    """
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    test_graph, test_labels = make_batch(rng, 100, test_elements)
    model = build_model(latent_size, num_processing_steps)
    untrained = evaluate(model, test_graph, test_labels)  # also materializes the lazy layers
    optimizer = torch.optim.Adam(model.parameters(), lr=learning_rate)
    losses: list[float] = []
    for step in range(1, steps + 1):
        graph, labels = make_batch(rng, batch_size, elements)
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
    final_graph, final_labels = make_batch(rng, 100, elements)
    return {
        "untrained": untrained,
        "test": evaluate(model, test_graph, test_labels),
        "train": evaluate(model, final_graph, final_labels),
        "losses": losses,
    }


def _format(acc: dict[str, float]) -> str:
    return "  ".join(f"{k} {v:.3f}" for k, v in acc.items())


def main(argv: Optional[Sequence[str]] = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--steps", type=int, default=300, help="training steps (one fresh batch each)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument(
        "--elements",
        type=int,
        nargs=2,
        default=(5, 9),
        metavar=("MIN", "MAX"),
        help="list sizes in [MIN, MAX) for training",
    )
    parser.add_argument(
        "--test-elements",
        type=int,
        nargs=2,
        default=(9, 13),
        metavar=("MIN", "MAX"),
        help="list sizes in [MIN, MAX) for the test batch (larger: generalization)",
    )
    parser.add_argument("--processing-steps", type=int, default=5)
    parser.add_argument("--latent", type=int, default=16)
    parser.add_argument("--lr", type=float, default=3e-3)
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
        args.elements,
        args.test_elements,
        args.processing_steps,
        args.latent,
        args.lr,
        args.log_every,
    )
    print(f"untrained test accuracy: {_format(result['untrained'])}")
    print(f"train accuracy:          {_format(result['train'])}")
    print(f"final test accuracy:     {_format(result['test'])}")
    return result


if __name__ == "__main__":
    main()
