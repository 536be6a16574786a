"""Hypothesis strategies for graph containers (needs the ``hypothesis`` package: ``torch-graphblocks[testing]``).

- :func:`graphs_tuples` draws :class:`~graphblocks.GraphsTuple` batches,
- :func:`hetero_graphs_tuples` draws :class:`~graphblocks.HeteroGraphsTuple` batches.

Every drawn batch passes :meth:`~graphblocks.GraphsTuple.validate`: edges join nodes of their own
graph, features are finite. Graphs may have no nodes (then no edges), nodes without edges,
self-loops and multi-edges (each can be turned off). Feature widths are fixed (an ``int``) or
drawn (a strategy of ints, for example ``st.integers(1, 4)``); each feature field can be always
present (``True``), always ``None`` (``False``) or either (``None``: drawn).

By default feature values come from ``torch.randn`` with a drawn seed (fast; shrinking then
only shrinks the seed). Pass ``elements=st.floats(-2, 2)`` to draw every value with hypothesis
(slower, shrinks values). Example::

    from hypothesis import given, settings
    from graphblocks.testing import graphs_tuples, assert_permutation_equivariant

    @settings(max_examples=25, deadline=None)
    @given(graphs_tuples(max_graphs=3, node_size=4, edge_size=2, with_globals=False))
    def test_my_block(graph):
        assert_permutation_equivariant(my_block, graph)
"""

from __future__ import annotations

from typing import Any, Mapping, Optional, Sequence, TypeVar, Union

import torch
from hypothesis import strategies as st
from hypothesis.strategies import SearchStrategy

from ..graphs import EdgeType, EdgeTypeLike, GraphsTuple, HeteroGraphsTuple

__all__ = ["graphs_tuples", "hetero_graphs_tuples"]

IntOrStrategy = Union[int, SearchStrategy]
DtypeOrStrategy = Union[torch.dtype, SearchStrategy]
#: ``True``: always a tensor; ``False``: always ``None``; ``None``: drawn.
Presence = Optional[bool]

_K = TypeVar("_K")  # a node type or an edge type

SEND_ONLY_TYPE = "send_only"


# ----------------------------------------------------------------------------- argument checks


def _check_range(name: str, lo: int, hi: int) -> None:
    if not (isinstance(lo, int) and isinstance(hi, int)) or lo < 0 or hi < lo:
        raise ValueError(f"min_{name}/max_{name}: expected 0 <= min <= max, got {lo!r} and {hi!r}")


def _check_size(name: str, size: object) -> None:
    if isinstance(size, SearchStrategy):
        return
    if isinstance(size, Mapping):
        for v in size.values():
            _check_size(name, v)
        return
    if not isinstance(size, int) or isinstance(size, bool) or size < 0:
        raise ValueError(f"{name}: expected a non-negative int, a mapping of them or a strategy of ints, got {size!r}")


def _check_presence(name: str, value: object) -> None:
    if value not in (True, False, None):
        raise ValueError(f"{name}: expected True (always), False (never) or None (drawn), got {value!r}")


def _absent_if_no_size(size: object, presence: Presence) -> Presence:
    """A width of ``None`` means the field is always ``None`` (same as ``with_<field>=False``)."""
    return presence if size is not None else False


def _check_dtype(dtype: object) -> None:
    if isinstance(dtype, SearchStrategy):
        return
    if not isinstance(dtype, torch.dtype) or not dtype.is_floating_point:
        raise ValueError(f"dtype: expected a floating torch dtype or a strategy of them, got {dtype!r}")


# ----------------------------------------------------------------------------- drawing helpers


def _draw_int(draw: st.DrawFn, value: IntOrStrategy) -> int:
    out = draw(value) if isinstance(value, SearchStrategy) else value
    if not isinstance(out, int) or out < 0:
        raise ValueError(f"a feature width strategy drew {out!r}; expected a non-negative int")
    return out


def _draw_present(draw: st.DrawFn, presence: Presence) -> bool:
    return draw(st.booleans()) if presence is None else bool(presence)


def _draw_features(
    draw: st.DrawFn, rows: int, width: int, dtype: torch.dtype, elements: Optional[SearchStrategy]
) -> torch.Tensor:
    if elements is None:
        seed = draw(st.integers(0, 2**31 - 1))
        gen = torch.Generator().manual_seed(seed)
        return torch.randn(rows, width, generator=gen, dtype=torch.float64).to(dtype)
    values = draw(st.lists(elements, min_size=rows * width, max_size=rows * width))
    return torch.tensor(values, dtype=torch.float64).reshape(rows, width).to(dtype)


def _draw_edges(
    draw: st.DrawFn,
    n_src: int,
    n_dst: int,
    min_edges: int,
    max_edges: int,
    self_loops: bool,
    multi_edges: bool,
    same_type: bool,
) -> list[tuple[int, int]]:
    """Local (sender, receiver) pairs of one graph and one edge type."""
    if n_src == 0 or n_dst == 0:
        return []
    no_loops = same_type and not self_loops
    if not multi_edges:
        pairs = [(s, r) for s in range(n_src) for r in range(n_dst) if not (no_loops and s == r)]
        if not pairs:
            return []
        drawn: list[tuple[int, int]] = draw(
            st.lists(
                st.sampled_from(pairs),
                unique=True,
                min_size=min(min_edges, len(pairs)),
                max_size=min(max_edges, len(pairs)),
            )
        )
        return drawn
    if no_loops and n_src == 1 and n_dst == 1:
        return []
    if no_loops:

        def fix(pair: tuple[int, int]) -> tuple[int, int]:
            s, r = pair  # r drawn in [0, n_dst - 2], skipping s
            return s, (r + 1 if r >= s else r)

        pair = st.tuples(st.integers(0, n_src - 1), st.integers(0, n_dst - 2)).map(fix)
    else:
        pair = st.tuples(st.integers(0, n_src - 1), st.integers(0, n_dst - 1))
    return draw(st.lists(pair, min_size=min_edges, max_size=max_edges))


def _i64(values: Sequence[int]) -> torch.Tensor:
    return torch.tensor(list(values), dtype=torch.int64)


# ----------------------------------------------------------------------------- homogeneous


@st.composite
def _graphs_tuples(
    draw: st.DrawFn,
    min_graphs: int,
    max_graphs: int,
    min_nodes: int,
    max_nodes: int,
    min_edges: int,
    max_edges: int,
    self_loops: bool,
    multi_edges: bool,
    node_size: IntOrStrategy,
    edge_size: IntOrStrategy,
    global_size: IntOrStrategy,
    with_nodes: Presence,
    with_edges: Presence,
    with_globals: Presence,
    dtype: DtypeOrStrategy,
    elements: Optional[SearchStrategy],
) -> GraphsTuple:
    dtype_ = draw(dtype) if isinstance(dtype, SearchStrategy) else dtype
    num_graphs = draw(st.integers(min_graphs, max_graphs))
    n_node = [draw(st.integers(min_nodes, max_nodes)) for _ in range(num_graphs)]
    senders: list[int] = []
    receivers: list[int] = []
    n_edge = []
    offset = 0
    for n in n_node:
        pairs = _draw_edges(draw, n, n, min_edges, max_edges, self_loops, multi_edges, same_type=True)
        senders += [offset + s for s, _ in pairs]
        receivers += [offset + r for _, r in pairs]
        n_edge.append(len(pairs))
        offset += n
    N, E = sum(n_node), len(senders)
    nodes = (
        _draw_features(draw, N, _draw_int(draw, node_size), dtype_, elements)
        if _draw_present(draw, with_nodes)
        else None
    )
    edges = (
        _draw_features(draw, E, _draw_int(draw, edge_size), dtype_, elements)
        if _draw_present(draw, with_edges)
        else None
    )
    globals_ = (
        _draw_features(draw, num_graphs, _draw_int(draw, global_size), dtype_, elements)
        if _draw_present(draw, with_globals)
        else None
    )
    graph = GraphsTuple(
        nodes=nodes,
        edges=edges,
        senders=_i64(senders),
        receivers=_i64(receivers),
        globals=globals_,
        n_node=_i64(n_node),
        n_edge=_i64(n_edge),
    )
    return graph.validate()


def graphs_tuples(
    *,
    min_graphs: int = 1,
    max_graphs: int = 4,
    min_nodes: int = 0,
    max_nodes: int = 5,
    min_edges: int = 0,
    max_edges: int = 8,
    self_loops: bool = True,
    multi_edges: bool = True,
    node_size: Optional[IntOrStrategy] = 3,
    edge_size: Optional[IntOrStrategy] = 2,
    global_size: Optional[IntOrStrategy] = 2,
    with_nodes: Presence = True,
    with_edges: Presence = True,
    with_globals: Presence = True,
    dtype: DtypeOrStrategy = torch.float32,
    elements: Optional[SearchStrategy] = None,
) -> SearchStrategy[GraphsTuple]:
    """A strategy of :class:`~graphblocks.GraphsTuple` batches.

    Args:
        min_graphs, max_graphs: number of graphs ``G`` in the batch (``min_graphs=0`` allows a
            batch without graphs: ``n_node`` of shape ``[0]``).
        min_nodes, max_nodes: nodes per graph (``0``: a graph without nodes).
        min_edges, max_edges: edges per graph. A graph has at most as many edges as it allows
            (none without nodes; without multi-edges at most one per ordered pair), so
            ``min_edges`` holds only where possible.
        self_loops: allow edges from a node to itself.
        multi_edges: allow several edges with the same sender and receiver.
        node_size, edge_size, global_size: feature widths ``Fn, Fe, Fg``: an int or a strategy
            of ints (drawn once per batch; ``0`` gives ``[rows, 0]`` features), or ``None``: the
            field is always ``None`` (same as ``with_<field>=False``).
        with_nodes, with_edges, with_globals: ``True``: the field is a tensor; ``False``: ``None``;
            ``None``: drawn. Ignored where the width is ``None``.
        dtype: ``torch.float32``, ``torch.float64`` (or another float dtype), or a strategy of
            dtypes such as ``st.sampled_from([torch.float32, torch.float64])``.
        elements: strategy of floats for every feature value; ``None``: seeded ``torch.randn``.

    Returns:
        A strategy whose values have ``nodes [N, Fn]``, ``edges [E, Fe]``, ``globals [G, Fg]`` (or
        ``None``), ``senders``/``receivers [E]`` and ``n_node``/``n_edge [G]``; every batch passes
        ``validate()``.
    """
    _check_range("graphs", min_graphs, max_graphs)
    _check_range("nodes", min_nodes, max_nodes)
    _check_range("edges", min_edges, max_edges)
    with_nodes = _absent_if_no_size(node_size, with_nodes)
    with_edges = _absent_if_no_size(edge_size, with_edges)
    with_globals = _absent_if_no_size(global_size, with_globals)
    node_size = 0 if node_size is None else node_size
    edge_size = 0 if edge_size is None else edge_size
    global_size = 0 if global_size is None else global_size
    for name, size in (("node_size", node_size), ("edge_size", edge_size), ("global_size", global_size)):
        if isinstance(size, Mapping):
            raise ValueError(f"{name}: a mapping of widths is for hetero_graphs_tuples; expected an int or a strategy")
        _check_size(name, size)
    for name, value in (("with_nodes", with_nodes), ("with_edges", with_edges), ("with_globals", with_globals)):
        _check_presence(name, value)
    _check_dtype(dtype)
    return _graphs_tuples(
        min_graphs,
        max_graphs,
        min_nodes,
        max_nodes,
        min_edges,
        max_edges,
        self_loops,
        multi_edges,
        node_size,
        edge_size,
        global_size,
        with_nodes,
        with_edges,
        with_globals,
        dtype,
        elements,
    )


# ----------------------------------------------------------------------------- heterogeneous


def _per_type(draw: st.DrawFn, size: Union[IntOrStrategy, Mapping[_K, IntOrStrategy]], key: _K, name: str) -> int:
    if isinstance(size, Mapping):
        if key not in size:
            raise ValueError(f"{name}: no width for type {key!s}; the mapping has {sorted(map(str, size))}")
        return _draw_int(draw, size[key])
    return _draw_int(draw, size)


@st.composite
def _hetero_graphs_tuples(
    draw: st.DrawFn,
    node_types: Optional[Sequence[str]],
    edge_types: Optional[Sequence[EdgeType]],
    max_node_types: int,
    min_edge_types: int,
    max_edge_types: int,
    send_only_type: bool,
    min_graphs: int,
    max_graphs: int,
    min_nodes: int,
    max_nodes: int,
    min_edges: int,
    max_edges: int,
    self_loops: bool,
    multi_edges: bool,
    node_size: Union[IntOrStrategy, Mapping[str, IntOrStrategy]],
    edge_size: Union[IntOrStrategy, Mapping[EdgeType, IntOrStrategy]],
    global_size: IntOrStrategy,
    with_nodes: Presence,
    with_edges: Presence,
    with_globals: Presence,
    dtype: DtypeOrStrategy,
    elements: Optional[SearchStrategy],
) -> HeteroGraphsTuple:
    dtype_ = draw(dtype) if isinstance(dtype, SearchStrategy) else dtype
    if node_types is None:
        types = [f"n{i}" for i in range(draw(st.integers(1, max_node_types)))]
    else:
        types = list(node_types)
    if edge_types is None:
        candidates = [EdgeType(s, d, rel) for s in types for d in types for rel in ("to", "alt")]
        hi = min(max_edge_types, len(candidates))
        ets = draw(st.lists(st.sampled_from(candidates), unique=True, min_size=min(min_edge_types, hi), max_size=hi))
        ets = sorted(ets, key=lambda et: candidates.index(et))
    else:
        ets = [EdgeType.coerce(e) for e in edge_types]
    if send_only_type:
        types.append(SEND_ONLY_TYPE)
        ets.append(EdgeType(SEND_ONLY_TYPE, draw(st.sampled_from(types[:-1])), "to"))
    num_graphs = draw(st.integers(min_graphs, max_graphs))
    n_node = {t: [draw(st.integers(min_nodes, max_nodes)) for _ in range(num_graphs)] for t in types}
    senders: dict[EdgeType, torch.Tensor] = {}
    receivers: dict[EdgeType, torch.Tensor] = {}
    n_edge: dict[EdgeType, torch.Tensor] = {}
    for et in ets:
        s_all: list[int] = []
        r_all: list[int] = []
        counts = []
        off_s = off_r = 0
        for g in range(num_graphs):
            ns, nr = n_node[et.src][g], n_node[et.dst][g]
            pairs = _draw_edges(draw, ns, nr, min_edges, max_edges, self_loops, multi_edges, same_type=et.src == et.dst)
            s_all += [off_s + s for s, _ in pairs]
            r_all += [off_r + r for _, r in pairs]
            counts.append(len(pairs))
            off_s += ns
            off_r += nr
        senders[et], receivers[et], n_edge[et] = _i64(s_all), _i64(r_all), _i64(counts)
    nodes: dict[str, Optional[torch.Tensor]] = {}
    for t in types:
        if _draw_present(draw, with_nodes):
            nodes[t] = _draw_features(
                draw, sum(n_node[t]), _per_type(draw, node_size, t, "node_size"), dtype_, elements
            )
        else:
            nodes[t] = None
    edges: dict[EdgeType, Optional[torch.Tensor]] = {}
    for et in ets:
        if _draw_present(draw, with_edges):
            width = _per_type(draw, edge_size, et, "edge_size")
            edges[et] = _draw_features(draw, len(senders[et]), width, dtype_, elements)
        else:
            edges[et] = None
    globals_ = (
        _draw_features(draw, num_graphs, _draw_int(draw, global_size), dtype_, elements)
        if _draw_present(draw, with_globals)
        else None
    )
    graph = HeteroGraphsTuple(
        nodes=nodes,
        n_node={t: _i64(c) for t, c in n_node.items()},
        edges=edges,
        senders=senders,
        receivers=receivers,
        n_edge=n_edge,
        globals=globals_,
    )
    return graph.validate()


def hetero_graphs_tuples(
    *,
    node_types: Optional[Sequence[str]] = None,
    edge_types: Optional[Sequence[EdgeTypeLike]] = None,
    max_node_types: int = 3,
    min_edge_types: int = 1,
    max_edge_types: int = 4,
    send_only_type: bool = False,
    min_graphs: int = 1,
    max_graphs: int = 3,
    min_nodes: int = 0,
    max_nodes: int = 4,
    min_edges: int = 0,
    max_edges: int = 6,
    self_loops: bool = True,
    multi_edges: bool = True,
    node_size: Union[IntOrStrategy, Mapping[str, IntOrStrategy], None] = 3,
    edge_size: Union[IntOrStrategy, Mapping[Any, IntOrStrategy], None] = 2,  # keyed by EdgeType or tuple
    global_size: Optional[IntOrStrategy] = 2,
    with_nodes: Presence = True,
    with_edges: Presence = True,
    with_globals: Presence = True,
    dtype: DtypeOrStrategy = torch.float32,
    elements: Optional[SearchStrategy] = None,
) -> SearchStrategy[HeteroGraphsTuple]:
    """A strategy of :class:`~graphblocks.HeteroGraphsTuple` batches.

    Args:
        node_types: the node type names; ``None``: ``"n0" .. "n{k-1}"`` with ``k`` drawn in
            ``[1, max_node_types]``.
        edge_types: the edge types (``EdgeType`` or ``(src, dst[, rel])``); ``None``: a drawn
            subset of ``min_edge_types .. max_edge_types`` of the ``(src, dst, rel)`` with
            ``rel in ("to", "alt")`` (two relations between the same types can occur).
        send_only_type: also add the node type ``"send_only"`` with one edge type from it to a
            drawn other type and none into it (a type a node update must not drop).
        min_graphs, max_graphs: number of graphs ``G``.
        min_nodes, max_nodes: nodes per graph of each node type.
        min_edges, max_edges: edges per graph of each edge type (only where possible, see
            :func:`graphs_tuples`).
        self_loops, multi_edges: as in :func:`graphs_tuples` (self-loops only exist for edge
            types with ``src == dst``).
        node_size: width ``F_t`` of every node type: an int, a strategy (drawn per type) or a
            mapping ``{node_type: int | strategy}``.
        edge_size: width ``F_r`` per edge type, likewise (a mapping keyed by ``EdgeType``).
        global_size: width ``Fg`` of the globals.
            ``None`` for any of the three widths: that field is always ``None``.
        with_nodes, with_edges: presence of each type's features (``None``: drawn per type).
        with_globals: presence of ``globals``.
        dtype, elements: as in :func:`graphs_tuples`.

    Returns:
        A strategy whose values have ``nodes[t] [N_t, F_t]``, ``edges[r] [E_r, F_r]`` (or ``None``),
        ``senders[r]``/``receivers[r] [E_r]`` indexing rows of ``r.src``/``r.dst``,
        ``n_node[t]``/``n_edge[r] [G]`` and ``globals [G, Fg]``; every batch passes ``validate()``.
    """
    _check_range("graphs", min_graphs, max_graphs)
    _check_range("nodes", min_nodes, max_nodes)
    _check_range("edges", min_edges, max_edges)
    _check_range("edge_types", min_edge_types, max_edge_types)
    if max_node_types < 1:
        raise ValueError(f"max_node_types: expected >= 1, got {max_node_types!r}")
    if node_types is not None:
        node_types = list(node_types)
        if not node_types or not all(isinstance(t, str) for t in node_types) or len(set(node_types)) != len(node_types):
            raise ValueError(f"node_types: expected distinct str names, at least one, got {node_types!r}")
        if send_only_type and SEND_ONLY_TYPE in node_types:
            raise ValueError(f"node_types: {SEND_ONLY_TYPE!r} is the name send_only_type=True adds; rename it")
    edge_list: Optional[list[EdgeType]] = None
    if edge_types is not None:
        edge_list = [EdgeType.coerce(e) for e in edge_types]
        if node_types is None:
            raise ValueError("edge_types: give node_types too when giving edge_types")
        for et in edge_list:
            if et.src not in node_types or et.dst not in node_types:
                raise ValueError(f"edge_types: {et} joins a node type not in node_types {node_types}")
    with_nodes = _absent_if_no_size(node_size, with_nodes)
    with_edges = _absent_if_no_size(edge_size, with_edges)
    with_globals = _absent_if_no_size(global_size, with_globals)
    node_size = 0 if node_size is None else node_size
    edge_size = 0 if edge_size is None else edge_size
    global_size = 0 if global_size is None else global_size
    for name, size in (("node_size", node_size), ("edge_size", edge_size), ("global_size", global_size)):
        _check_size(name, size)
    if isinstance(global_size, Mapping):
        raise ValueError("global_size: expected an int or a strategy of ints")
    for name, value in (("with_nodes", with_nodes), ("with_edges", with_edges), ("with_globals", with_globals)):
        _check_presence(name, value)
    _check_dtype(dtype)
    if isinstance(edge_size, Mapping):
        edge_size = {EdgeType.coerce(k): v for k, v in edge_size.items()}
    return _hetero_graphs_tuples(
        node_types,
        edge_list,
        max_node_types,
        min_edge_types,
        max_edge_types,
        send_only_type,
        min_graphs,
        max_graphs,
        min_nodes,
        max_nodes,
        min_edges,
        max_edges,
        self_loops,
        multi_edges,
        node_size,
        edge_size,
        global_size,
        with_nodes,
        with_edges,
        with_globals,
        dtype,
        elements,
    )
