"""Regular segment layouts: the fast path of blocks on graphs whose segments all have the same size.

An index ``[R]`` has a *regular layout* of ``k`` rows per segment when it equals
``arange(S).repeat_interleave(k)``: sorted, and every one of the ``S`` segments owns exactly
``k >= 1`` consecutive rows. Fully connected and k-nearest-neighbour graphs with edges sorted by
receiver have it for ``receivers`` (the swarm observations do), and a batch of equally sized graphs
has it for the graph of each node and edge. On such an index

- a segment reduction is a reshape ``[S, k, F]`` and a reduction over ``k`` (no scatter), and
- a gather ``values[index]`` is a broadcast of ``[S, 1, F]`` over ``k`` (no index_select), which
  :class:`~graphblocks.ConcatLinear` adds to its output without materializing it,

so their backward passes are a sum and a broadcast instead of a scatter and a gather.

A batch has a *block layout* when its ``G`` graphs are copies of one structure: every graph has
``n`` nodes and ``m`` edges, and ``senders - n g`` (``receivers - n g``) is the same local index
``[m]`` in every graph ``g`` (a batch of fully connected worlds, of identical kNN patterns...). A
gather of node rows is then a gather within ``[G, n, F]`` by the small local index, which
:class:`~graphblocks.ConcatLinear` turns into one multiplication by an ``[m, n]`` one-hot matrix
per graph (see :class:`~graphblocks.BlockIndex`): receivers and senders together, and their
backward pass a batched matmul instead of a scatter-add over all ``E`` rows.

The blocks detect the layout once per graph structure (:func:`repeat_count`, one host sync),
cache it with ``graph.cached`` (every hop of a ``Stack`` reuses it) and take the generic path for any
other index. Results equal the generic path up to float rounding. ``with fast_paths(False):`` (or
:func:`set_fast_paths`) turns the fast paths off, for example to time the generic path.

Under ``torch.compile`` / ``torch.export`` with one intra-op thread the blocks take the generic path by
default: the fast paths are hand fusions for eager PyTorch (a one-hot matmul for the gathers, in-place
buffers, a custom autograd function), and inductor fuses the generic path's gathers, scatters and
pointwise ops better than it can fuse them. With more threads inductor's CPU scatters become atomic
adds, and the fast paths (fewer scatters) compile faster (bench/bench_graphblocks.py,
docs/graphblocks.md: 1 thread, compiled generic 0.91-0.95x the bare-MLP floor, compiled fast paths
1.03-1.16x; 2 threads 1.12-1.82x against 0.95-1.25x). This ``"auto"`` choice reads
``torch.get_num_threads()`` when the code is traced (a later change of the thread count does not
recompile); ``fast_paths(True, compiled=True)`` or ``compiled=False`` fixes it. Nothing is detected
while tracing (no host sync in the compiled region): a layout cached by an eager call on the same
graph is used, else the generic path.
:class:`~graphblocks.GraphConv`'s complete-graph path changes the algorithm (``O(N)`` instead of
``O(E)``), not only the fusion, and measured faster compiled too: it follows ``enabled`` alone.
"""

from __future__ import annotations

import contextlib
from typing import Any, Iterator, NamedTuple, Optional, Union

import torch
from torch import Tensor

from .graphs import AnyGraph, EdgeType, GraphsTuple, HeteroGraphsTuple, is_compiling, is_tracing

__all__ = [
    "BlockLayout",
    "block_layout",
    "fast_paths",
    "fast_paths_enabled",
    "graph_block_layout",
    "graph_repeat_count",
    "hetero_block_layout",
    "repeat_count",
    "set_fast_paths",
]

_enabled: bool = True
_compiled: Union[bool, str] = "auto"


def fast_paths_enabled() -> bool:
    """Whether the blocks take the regular- and block-layout fast paths here and now.

    In eager code: ``enabled`` of :func:`set_fast_paths` (default ``True``). While ``torch.compile`` or
    ``torch.export`` traces: ``enabled`` and ``compiled``, where ``"auto"`` (the default) is true with more
    than one intra-op thread (the generic path compiles faster on one, see the module docstring).
    """
    if not _enabled:
        return False
    if not is_compiling():
        return True
    return _intra_op_threads() > 1 if _compiled == "auto" else bool(_compiled)


@torch.compiler.assume_constant_result  # type: ignore[untyped-decorator]  # torch leaves it unannotated
def _intra_op_threads() -> int:
    # Read while tracing, as a constant (dynamo cannot trace torch.get_num_threads itself).
    return torch.get_num_threads()


def set_fast_paths(enabled: bool, *, compiled: Union[bool, str, None] = None) -> None:
    """Turn the fast paths on or off for the process.

    ``enabled``: in eager code (and the master switch: ``False`` turns them off everywhere).
    ``compiled``: in code that ``torch.compile`` / ``torch.export`` traces, ``True``, ``False`` or
    ``"auto"`` (the default: on with more than one intra-op thread); ``None`` leaves it as it is.
    """
    global _enabled, _compiled
    if not isinstance(enabled, bool):
        raise TypeError(f"enabled: expected a bool, got {enabled!r}")
    if compiled is not None and not isinstance(compiled, bool) and compiled != "auto":
        raise TypeError(f"compiled: expected True, False, 'auto' or None, got {compiled!r}")
    _enabled = enabled
    if compiled is not None:
        _compiled = compiled


@contextlib.contextmanager
def fast_paths(enabled: bool, *, compiled: Union[bool, str, None] = None) -> Iterator[None]:
    """:func:`set_fast_paths` inside a ``with`` block, then restore the previous settings."""
    previous = (_enabled, _compiled)
    set_fast_paths(enabled, compiled=compiled)
    try:
        yield
    finally:
        set_fast_paths(previous[0], compiled=previous[1])


def repeat_count(index: Tensor, num_segments: int) -> Optional[int]:
    """``k`` if ``index [R]`` equals ``arange(num_segments).repeat_interleave(k)`` with ``k >= 1``, else ``None``.

    One host sync (a ``bool`` of an ``[R]`` comparison); none when the length already rules it out.
    """
    rows = index.shape[0]
    if num_segments <= 0 or rows == 0 or rows % num_segments:
        return None
    k = rows // num_segments
    owners = torch.arange(num_segments, device=index.device).unsqueeze(1)
    return k if bool((index.reshape(num_segments, k) == owners).all()) else None


def graph_repeat_count(graph: AnyGraph, name: Any, index: Tensor, num_segments: int) -> Optional[int]:
    """:func:`repeat_count` of one index of ``graph``, cached on its structure under ``("repeat_count", name)``.

    ``name`` identifies the index (``"receivers"``, ``("receivers", edge_type)``...). ``None`` when the
    fast paths are off (:func:`fast_paths_enabled`: by default also while ``torch.compile`` traces), and
    while tracing unless an eager call already cached the layout.
    """
    if not fast_paths_enabled():
        return None
    key = ("repeat_count", name)
    if is_tracing(index):
        # Look the layout up without computing it: the detection is a host sync.
        times: Optional[int] = graph.peek_cached(key)
        return times
    return graph.cached(key, lambda: repeat_count(index, num_segments))


class BlockLayout(NamedTuple):
    """The shared structure of a batch of identical graphs (see the module docstring).

    ``nodes``: (receiver) nodes per graph ``n``; ``receivers``, ``senders``: ``[m]`` int64 local node
    (receivers in ``[0, n)``, senders in ``[0, source_nodes)``) of each of a graph's ``m`` edges, the
    same in every graph; ``sender_nodes``: sender nodes per graph where they are another node set (an
    edge type of a heterogeneous graph), ``None`` where senders and receivers share the ``n`` nodes.
    """

    nodes: int
    receivers: Tensor
    senders: Tensor
    sender_nodes: Optional[int] = None

    @property
    def source_nodes(self) -> int:
        """Sender nodes per graph: ``sender_nodes``, or ``nodes`` where they are the same set."""
        return self.nodes if self.sender_nodes is None else self.sender_nodes


def block_layout(
    senders: Tensor,
    receivers: Tensor,
    n_node: Tensor,
    n_edge: Tensor,
    num_nodes: int,
    sender_n_node: Optional[Tensor] = None,
    num_sender_nodes: Optional[int] = None,
) -> Optional[BlockLayout]:
    """The :class:`BlockLayout` of a batch whose graphs are copies of one structure, else ``None``.

    ``senders, receivers [E]`` global node rows, ``n_node, n_edge [G]``, ``num_nodes = n_node.sum()``.
    For an edge type between two node sets (heterogeneous graphs), ``n_node`` / ``num_nodes`` count the
    receivers' node type and ``sender_n_node [G]`` / ``num_sender_nodes`` the senders'.
    One host sync (a ``bool``); none when the sizes already rule it out.
    """
    bipartite = sender_n_node is not None
    source_n_node = sender_n_node if sender_n_node is not None else n_node
    num_sources = num_nodes if num_sender_nodes is None else num_sender_nodes
    graphs, edges = n_node.shape[0], senders.shape[0]
    if graphs == 0 or edges == 0 or num_nodes % graphs or num_sources % graphs or edges % graphs:
        return None
    nodes, sources, per_graph = num_nodes // graphs, num_sources // graphs, edges // graphs
    graph_index = torch.arange(graphs, device=senders.device).unsqueeze(1)
    local_receivers = receivers.reshape(graphs, per_graph) - graph_index * nodes
    local_senders = senders.reshape(graphs, per_graph) - graph_index * sources
    same = (n_node == nodes).all() & (source_n_node == sources).all() & (n_edge == per_graph).all()
    for local, size in ((local_receivers, nodes), (local_senders, sources)):
        # The same row in every graph, inside the graph: then each edge's nodes are its graph's own.
        same &= (local == local[0]).all() & (local[0] >= 0).all() & (local[0] < size).all()
    if not bool(same):
        return None
    return BlockLayout(nodes, local_receivers[0].clone(), local_senders[0].clone(), sources if bipartite else None)


def graph_block_layout(graph: GraphsTuple, changes_algorithm: bool = False) -> Optional[BlockLayout]:
    """:func:`block_layout` of ``graph``, cached on its structure under ``("block_layout",)``.

    ``None`` when the fast paths are off (:func:`fast_paths_enabled`; for a caller whose fast path
    ``changes_algorithm``, as GraphConv's ``O(N)`` complete graphs: ``enabled`` alone, also while
    compiling), and while tracing unless an eager call already cached the layout.
    """
    if not (_enabled if changes_algorithm else fast_paths_enabled()):
        return None
    key = ("block_layout",)
    if is_tracing(graph.senders):
        layout: Optional[BlockLayout] = graph.peek_cached(key)
        return layout
    return graph.cached(
        key, lambda: block_layout(graph.senders, graph.receivers, graph.n_node, graph.n_edge, graph.num_nodes)
    )


def hetero_block_layout(graph: HeteroGraphsTuple, edge_type: EdgeType) -> Optional[BlockLayout]:
    """:func:`block_layout` of one edge type of ``graph`` (its receivers of type ``edge_type.dst``, its
    senders of type ``edge_type.src``), cached on the structure under ``("block_layout", edge_type)``.

    ``None`` when the fast paths are off (:func:`fast_paths_enabled`), and while tracing unless an eager
    call already cached the layout.
    """
    if not fast_paths_enabled():
        return None
    key = ("block_layout", edge_type)
    senders, receivers = graph.senders[edge_type], graph.receivers[edge_type]
    if is_tracing(senders):
        layout: Optional[BlockLayout] = graph.peek_cached(key)
        return layout
    return graph.cached(
        key,
        lambda: block_layout(
            senders,
            receivers,
            graph.n_node[edge_type.dst],
            graph.n_edge[edge_type],
            graph.num_nodes[edge_type.dst],
            sender_n_node=graph.n_node[edge_type.src],
            num_sender_nodes=graph.num_nodes[edge_type.src],
        ),
    )
