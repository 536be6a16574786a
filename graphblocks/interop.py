"""Conversion between graphblocks containers and PyTorch Geometric or networkx graphs.

PyTorch Geometric (``torch_geometric``, imported on first use):

- :func:`to_pyg`: a :class:`~graphblocks.GraphsTuple` of one graph becomes a ``Data``, of several
  graphs a ``Batch`` made by ``Batch.from_data_list`` (so ``to_data_list()`` gives the graphs back);
  a :class:`~graphblocks.HeteroGraphsTuple` becomes a ``HeteroData`` or a batched ``HeteroData``.
- :func:`from_pyg`: the inverse; a ``Batch`` is read whole (``ptr`` or ``batch`` give ``n_node``).

====================  =========================  ===============================================
graphblocks           PyG                        notes
====================  =========================  ===============================================
``nodes [N, Fn]``     ``x``                      absent when ``None``; ``num_nodes`` always set
``edges [E, Fe]``     ``edge_attr``              absent when ``None``
``senders [E]``       ``edge_index[0]``          PyG's default flow ``source_to_target``:
``receivers [E]``     ``edge_index[1]``          messages go from ``edge_index[0]`` to ``[1]``
``globals [G, Fg]``   ``u`` (``globals_attr``)   ``[1, Fg]`` per ``Data``, as MetaLayer's ``u``
``n_node [G]``        ``ptr`` / ``batch``        of a ``Batch``; ``[num_nodes]`` for a ``Data``
``n_edge [G]``        (edge rows per graph)      from the graph of each edge's sender
node type ``t``       node type ``t``
``EdgeType(s, d, r)`` edge type ``(s, r, d)``    PyG puts the relation in the middle
====================  =========================  ===============================================

networkx (imported on first use):

- :func:`to_networkx`: a one-graph ``GraphsTuple`` becomes a ``networkx.MultiDiGraph`` (always
  a multigraph: a ``GraphsTuple`` may hold several edges between two nodes, which a ``DiGraph``
  would merge). Nodes are ``0 .. n-1``; edge ``k`` is stored under the key ``k``, so its position
  survives networkx's own edge order. Features are 1-d tensor rows under ``node_attr``,
  ``edge_attr`` and, for the globals, the graph attribute ``graph_attr`` (all ``"features"``).
- :func:`from_networkx`: the inverse, for any ``DiGraph`` or ``MultiDiGraph``.

Edge order is kept exactly both ways. Anything that does not fit raises a one-line
:class:`~graphblocks.GraphValidationError` (or ``TypeError``) naming the field or type.
"""

from __future__ import annotations

import importlib
from typing import Any, Optional

import torch
from torch import Tensor

from .graphs import AnyGraph, EdgeType, GraphsTuple, GraphValidationError, HeteroGraphsTuple

__all__ = ["from_networkx", "from_pyg", "to_networkx", "to_pyg"]

#: The graph-level PyG attribute that holds the globals (MetaLayer's name).
GLOBALS_ATTR = "u"
_PYG_NODE_KEYS = frozenset({"x", "num_nodes", "batch", "ptr"})
_PYG_EDGE_KEYS = frozenset({"edge_index", "edge_attr"})


def _require(module: str, fn: str, package: str) -> Any:
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise ImportError(f"{fn} needs {package} (pip install {package})") from e


def _pyg(fn: str) -> Any:
    return _require("torch_geometric.data", fn, "torch_geometric")


def _networkx(fn: str) -> Any:
    return _require("networkx", fn, "networkx")


def _check_globals_attr(name: Any) -> str:
    # PyG's collate concatenates an attribute by its name: "index"/"face" along the last axis,
    # "batch" stacked; only other names batch [1, Fg] rows into [G, Fg].
    reserved = _PYG_NODE_KEYS | _PYG_EDGE_KEYS
    if not isinstance(name, str) or name in reserved or any(w in name for w in ("index", "face", "batch")):
        raise GraphValidationError(
            f"globals_attr: expected a str that is none of {sorted(reserved)} and contains neither 'index', "
            f"'face' nor 'batch' (PyG batches those differently), got {name!r}"
        )
    return name


# ----------------------------------------------------------------------------- to PyG


def _split(t: Optional[Tensor], counts: list[int], dim: int = 0) -> list[Optional[Tensor]]:
    return [None] * len(counts) if t is None else list(torch.split(t, counts, dim=dim))


def _local_edge_index(
    senders: Tensor, receivers: Tensor, n_src: Tensor, n_dst: Tensor, n_edge: Tensor, num_edges: int
) -> list[Tensor]:
    """``[2, e_g]`` edge index of each graph, indices counted from the graph's first node."""
    edge_graph = torch.repeat_interleave(
        torch.arange(n_edge.shape[0], device=n_edge.device), n_edge, output_size=num_edges
    )
    src_start, dst_start = torch.cumsum(n_src, 0) - n_src, torch.cumsum(n_dst, 0) - n_dst
    local = torch.stack([senders - src_start[edge_graph], receivers - dst_start[edge_graph]])
    return list(torch.split(local, n_edge.tolist(), dim=1))


def _homogeneous_examples(graph: GraphsTuple, pyg: Any, globals_attr: str) -> list[Any]:
    n_node, n_edge = graph.n_node.tolist(), graph.n_edge.tolist()
    edge_index = _local_edge_index(
        graph.senders, graph.receivers, graph.n_node, graph.n_node, graph.n_edge, graph.num_edges
    )
    rows = zip(_split(graph.nodes, n_node), _split(graph.edges, n_edge), _split(graph.globals, [1] * len(n_node)))
    out = []
    for (x, edge_attr, u), ei, n in zip(rows, edge_index, n_node):
        data = pyg.Data(edge_index=ei, num_nodes=n)
        for key, value in (("x", x), ("edge_attr", edge_attr), (globals_attr, u)):
            if value is not None:
                data[key] = value
        out.append(data)
    return out


def _hetero_examples(graph: HeteroGraphsTuple, pyg: Any, globals_attr: str) -> list[Any]:
    if globals_attr in graph.node_types:
        raise GraphValidationError(f"globals_attr: {globals_attr!r} is also a node type; PyG cannot hold both")
    G = graph.num_graphs
    out = [pyg.HeteroData() for _ in range(G)]
    for t in graph.node_types:
        node_counts = graph.n_node[t].tolist()
        for data, x, n in zip(out, _split(graph.nodes.get(t), node_counts), node_counts):
            data[t].num_nodes = n
            if x is not None:
                data[t].x = x
    for et in graph.edge_types:
        edge_counts = graph.n_edge[et]
        edge_index = _local_edge_index(
            graph.senders[et],
            graph.receivers[et],
            graph.n_node[et.src],
            graph.n_node[et.dst],
            edge_counts,
            graph.num_edges[et],
        )
        for data, ei, edge_attr in zip(out, edge_index, _split(graph.edges.get(et), edge_counts.tolist())):
            store = data[et.src, et.rel, et.dst]
            store.edge_index = ei
            if edge_attr is not None:
                store.edge_attr = edge_attr
    for data, u in zip(out, _split(graph.globals, [1] * G)):
        if u is not None:
            setattr(data, globals_attr, u)
    return out


def to_pyg(graph: AnyGraph, *, batched: Optional[bool] = None, globals_attr: str = GLOBALS_ATTR) -> Any:
    """A PyG ``Data`` / ``HeteroData`` (one graph) or ``Batch`` of them (several graphs).

    Args:
        graph: a :class:`GraphsTuple` or :class:`HeteroGraphsTuple` with at least one graph (PyG has no
            batch of zero graphs: ``Batch.from_data_list([])`` fails).
        batched: ``None`` (default): a ``Data`` for one graph, a ``Batch`` for several; ``True``: always
            a ``Batch`` (of one graph too); ``False``: a ``Data``, and ``graph`` must hold one graph.
        globals_attr: the graph-level attribute for ``globals`` (``[1, Fg]`` per graph, ``[G, Fg]`` in a
            ``Batch``).

    Per graph: ``x [n, Fn]``, ``edge_attr [e, Fe]``, ``edge_index [2, e]`` (``senders``, ``receivers``
    counted within the graph, edges in the same order), ``num_nodes = n``; ``None`` fields are left
    out. A ``Batch`` is ``Batch.from_data_list`` of the graphs. Hetero: ``data[t].x``,
    ``data[t].num_nodes``, ``data[src, rel, dst].edge_index`` / ``.edge_attr`` per ``EdgeType(src, dst,
    rel)``. Tensors are views of ``graph``'s where PyG does not copy (``Data`` of one graph).
    """
    pyg = _pyg("to_pyg")
    globals_attr = _check_globals_attr(globals_attr)
    if not isinstance(graph, (GraphsTuple, HeteroGraphsTuple)):
        raise TypeError(f"graph: expected a GraphsTuple or a HeteroGraphsTuple, got {type(graph).__name__}")
    if batched not in (None, True, False):
        raise TypeError(f"batched: expected None, True or False, got {batched!r}")
    G = graph.num_graphs
    if G == 0:
        raise GraphValidationError("graph: expected at least one graph; PyG has no batch of 0 graphs")
    if batched is False and G != 1:
        raise GraphValidationError(f"graph: batched=False needs a container of one graph, got {G} graphs")
    if isinstance(graph, GraphsTuple):
        examples = _homogeneous_examples(graph, pyg, globals_attr)
    else:
        examples = _hetero_examples(graph, pyg, globals_attr)
    if batched or (batched is None and G != 1):
        return pyg.Batch.from_data_list(examples)
    return examples[0]


# ----------------------------------------------------------------------------- from PyG


def _features(field: str, value: Any, rows: int, hint: str) -> Optional[Tensor]:
    """A PyG feature attribute as ``[rows, F]`` floating features (``None`` stays ``None``)."""
    if value is None:
        return None
    if not isinstance(value, Tensor):
        raise GraphValidationError(f"{field}: expected a tensor, got {type(value).__name__}")
    if value.dim() != 2:
        raise GraphValidationError(
            f"{field}: expected a 2-d tensor [{hint}, F], got shape {tuple(value.shape)}"
            + ("; use .unsqueeze(-1) for one feature" if value.dim() == 1 else "")
        )
    if not value.is_floating_point():
        raise GraphValidationError(
            f"{field}: expected floating point features, got {value.dtype}; cast it first (e.g. .float())"
        )
    if value.shape[0] != rows:
        raise GraphValidationError(f"{field}: expected {rows} rows ({hint}), got {value.shape[0]}")
    return value


def _device(values: Any) -> torch.device:
    """The device of the first tensor among ``values`` (the counts go there too), else the CPU."""
    return next((v.device for v in values if isinstance(v, Tensor)), torch.device("cpu"))


def _edge_index(field: str, value: Any, device: torch.device) -> tuple[Tensor, Tensor]:
    """``(senders, receivers)`` from a ``[2, E]`` int64 edge index (``None``: no edges)."""
    if value is None:
        empty = torch.zeros(0, dtype=torch.int64, device=device)
        return empty, empty
    if not isinstance(value, Tensor) or value.dim() != 2 or value.shape[0] != 2:
        shape = tuple(value.shape) if isinstance(value, Tensor) else type(value).__name__
        raise GraphValidationError(f"{field}: expected a [2, num_edges] tensor, got {shape}")
    if value.dtype != torch.int64:
        raise GraphValidationError(f"{field}: expected dtype torch.int64, got {value.dtype}")
    value = value.as_subclass(Tensor)  # PyG's EdgeIndex subclass: keep plain tensors in the container
    return value[0], value[1]


def _check_index_range(field: str, index: Tensor, rows: int) -> None:
    if index.numel() and (int(index.min()) < 0 or int(index.max()) >= rows):
        raise GraphValidationError(
            f"{field}: expected indices in [0, {rows}), got range [{int(index.min())}, {int(index.max())}]"
        )


def _check_extra(where: str, keys: Any, known: frozenset[str], drop_extra: bool) -> None:
    extra = sorted(set(keys) - known)
    if extra and not drop_extra:
        raise GraphValidationError(
            f"{where}: attributes {extra} have no graphblocks field; move them into x / edge_attr / the globals, "
            f"or pass drop_extra=True to leave them out"
        )


def _node_counts(field: str, store: Any, num_nodes: int, num_graphs: int) -> tuple[Tensor, Tensor]:
    """``n_node [G]`` and the graph of each node ``[N]`` of a batched node store (from ``ptr`` or ``batch``)."""
    ptr, batch = getattr(store, "ptr", None), getattr(store, "batch", None)
    if ptr is not None:
        n_node = ptr[1:] - ptr[:-1]
    elif batch is not None:
        n_node = torch.bincount(batch, minlength=num_graphs)
    else:
        raise GraphValidationError(f"{field}: a Batch needs ptr or batch to split its nodes into graphs")
    if n_node.shape[0] != num_graphs or int(n_node.sum()) != num_nodes:
        raise GraphValidationError(
            f"{field}: ptr/batch describe {n_node.shape[0]} graphs of {int(n_node.sum())} nodes, "
            f"expected {num_graphs} graphs of {num_nodes} nodes"
        )
    node_graph = torch.repeat_interleave(torch.arange(num_graphs, device=n_node.device), n_node, output_size=num_nodes)
    if batch is not None and not torch.equal(batch, node_graph):
        raise GraphValidationError(
            f"{field}: expected nodes grouped graph after graph, as Batch.from_data_list makes them"
        )
    return n_node, node_graph


def _edge_counts(field: str, senders: Tensor, node_graph: Tensor, num_graphs: int) -> Tensor:
    """``n_edge [G]`` of a batch, each edge in the graph of its sender; edges must come graph after graph."""
    edge_graph = node_graph[senders]
    if edge_graph.numel() > 1 and bool((edge_graph[1:] < edge_graph[:-1]).any()):
        raise GraphValidationError(
            f"{field}: expected edges grouped graph after graph, as Batch.from_data_list makes them"
        )
    return torch.bincount(edge_graph, minlength=num_graphs)


def _globals(field: str, value: Any, num_graphs: int) -> Optional[Tensor]:
    return _features(field, value, num_graphs, "one row per graph")


def _from_pyg_homogeneous(data: Any, batched: bool, globals_attr: str, drop_extra: bool) -> GraphsTuple:
    known = {"x", "edge_index", "edge_attr", "num_nodes", globals_attr} | ({"batch", "ptr"} if batched else set())
    _check_extra("data", data.keys(), frozenset(known), drop_extra)
    num_nodes = data.num_nodes
    if num_nodes is None:
        raise GraphValidationError("data.num_nodes: expected it (or x), got None; set data.num_nodes")
    nodes = _features("x", data.x, num_nodes, "num_nodes")
    device = _device([data.x, data.edge_index])
    senders, receivers = _edge_index("edge_index", data.edge_index, device)
    edges = _features("edge_attr", data.edge_attr, senders.shape[0], "edges of edge_index")
    _check_index_range("edge_index[0]", senders, num_nodes)
    _check_index_range("edge_index[1]", receivers, num_nodes)
    if batched:
        G = data.num_graphs
        n_node, node_graph = _node_counts("data", data, num_nodes, G)
        n_edge = _edge_counts("edge_index", senders, node_graph, G)
    else:
        G = 1
        n_node = torch.tensor([num_nodes], device=device)
        n_edge = torch.tensor([senders.shape[0]], device=device)
    graph = GraphsTuple(
        nodes=nodes,
        edges=edges,
        senders=senders,
        receivers=receivers,
        globals=_globals(globals_attr, data.get(globals_attr), G),
        n_node=n_node,
        n_edge=n_edge,
    )
    return graph.validate()


def _edge_type(key: Any, node_types: list[str]) -> EdgeType:
    if not (isinstance(key, tuple) and len(key) == 3 and all(isinstance(k, str) for k in key)):
        raise GraphValidationError(f"edge type {key!r}: expected a (src, rel, dst) tuple of str")
    src, rel, dst = key
    for end in (src, dst):
        if end not in node_types:
            raise GraphValidationError(
                f"edge type {key!r}: node type {end!r} is not among the node types {node_types} of data; "
                f"set data[{end!r}].num_nodes"
            )
    return EdgeType(src, dst, rel)


def _from_pyg_hetero(data: Any, batched: bool, globals_attr: str, drop_extra: bool) -> HeteroGraphsTuple:
    node_types = list(data.node_types)
    if not node_types:
        raise GraphValidationError("data: expected at least one node type, got none")
    edge_types = {key: _edge_type(key, node_types) for key in data.edge_types}
    typed = {id(store) for store in [*data.node_stores, *data.edge_stores]}
    global_keys = [k for store in data.stores if id(store) not in typed for k in store]
    _check_extra("data", global_keys, frozenset({globals_attr}), drop_extra)
    G = data.num_graphs if batched else 1
    device = _device([*(data[t].get("x") for t in node_types), *(data[k].get("edge_index") for k in edge_types)])
    nodes, n_node, node_graph, num_nodes = {}, {}, {}, {}
    for t in node_types:
        store = data[t]
        _check_extra(f"data[{t!r}]", store.keys(), _PYG_NODE_KEYS, drop_extra)
        num_nodes[t] = store.num_nodes
        if num_nodes[t] is None:
            raise GraphValidationError(f"data[{t!r}].num_nodes: expected it (or x), got None")
        nodes[t] = _features(f"data[{t!r}].x", store.get("x"), num_nodes[t], "num_nodes")
        if batched:
            n_node[t], node_graph[t] = _node_counts(f"data[{t!r}]", store, num_nodes[t], G)
        else:
            n_node[t] = torch.tensor([num_nodes[t]], device=device)
    edges, senders, receivers, n_edge = {}, {}, {}, {}
    for key, et in edge_types.items():
        store = data[key]
        _check_extra(f"data[{key!r}]", store.keys(), _PYG_EDGE_KEYS, drop_extra)
        if "edge_index" not in store:
            raise GraphValidationError(f"edge type {key!r}: expected an edge_index, got none")
        s, r = _edge_index(f"data[{key!r}].edge_index", store.edge_index, device)
        _check_index_range(f"data[{key!r}].edge_index[0]", s, num_nodes[et.src])
        _check_index_range(f"data[{key!r}].edge_index[1]", r, num_nodes[et.dst])
        senders[et], receivers[et] = s, r
        edges[et] = _features(f"data[{key!r}].edge_attr", store.get("edge_attr"), s.shape[0], "edges of edge_index")
        if batched:
            n_edge[et] = _edge_counts(f"data[{key!r}].edge_index", s, node_graph[et.src], G)
        else:
            n_edge[et] = torch.tensor([s.shape[0]], device=device)
    graph = HeteroGraphsTuple(
        nodes=nodes,
        n_node=n_node,
        edges=edges,
        senders=senders,
        receivers=receivers,
        n_edge=n_edge,
        globals=_globals(globals_attr, data.get(globals_attr), G),
    )
    return graph.validate()


def from_pyg(data: Any, *, globals_attr: str = GLOBALS_ATTR, drop_extra: bool = False) -> AnyGraph:
    """A :class:`GraphsTuple` from a PyG ``Data`` / ``Batch``, a :class:`HeteroGraphsTuple` from ``HeteroData``.

    The inverse of :func:`to_pyg`: ``x``, ``edge_attr`` and ``globals_attr`` (``[G, Fg]``) may be
    absent (``None`` fields); the node count comes from ``data.num_nodes``. A ``Batch`` gives one graph
    per example (``n_node`` from ``ptr`` or ``batch``, each edge in the graph of its sender, edges
    grouped graph after graph as ``Batch.from_data_list`` makes them); a ``Data`` one graph.
    Features must be 2-d floating tensors, ``edge_index`` a ``[2, E]`` int64 tensor; PyG edge types
    ``(src, rel, dst)`` become ``EdgeType(src, dst, rel)``. Attributes without a graphblocks field
    (``y``, ``pos``, ...) raise unless ``drop_extra=True`` leaves them out. The result is validated.
    """
    pyg = _pyg("from_pyg")
    globals_attr = _check_globals_attr(globals_attr)
    batched = isinstance(data, pyg.Batch)
    if isinstance(data, pyg.HeteroData):
        return _from_pyg_hetero(data, batched, globals_attr, drop_extra)
    if isinstance(data, pyg.Data):
        return _from_pyg_homogeneous(data, batched, globals_attr, drop_extra)
    raise TypeError(f"data: expected a torch_geometric Data, HeteroData or Batch, got {type(data).__name__}")


# ----------------------------------------------------------------------------- networkx


def to_networkx(
    graph: GraphsTuple, *, node_attr: str = "features", edge_attr: str = "features", graph_attr: str = "features"
) -> Any:
    """A ``networkx.MultiDiGraph`` of a one-graph :class:`GraphsTuple`.

    Nodes ``0 .. n-1`` in row order, with ``node_attr`` = the node's feature row (a ``[Fn]`` tensor
    view); edge ``k`` is ``(senders[k], receivers[k], key=k)`` with ``edge_attr`` = its ``[Fe]`` row;
    ``g.graph[graph_attr]`` = the ``[Fg]`` globals. ``None`` fields set no attribute. For a batch,
    convert each graph: ``[to_networkx(g) for g in gb.unbatch(batch)]``.
    """
    nx = _networkx("to_networkx")
    if not isinstance(graph, GraphsTuple):
        raise TypeError(f"graph: expected a GraphsTuple (networkx has no node types), got {type(graph).__name__}")
    if graph.num_graphs != 1:
        raise GraphValidationError(
            f"graph: expected a container of one graph, got {graph.num_graphs}; "
            f"convert each: [to_networkx(g) for g in unbatch(graph)]"
        )
    g = nx.MultiDiGraph()
    if graph.nodes is None:
        g.add_nodes_from(range(graph.num_nodes))
    else:
        g.add_nodes_from((i, {node_attr: row}) for i, row in enumerate(graph.nodes.unbind(0)))
    pairs = zip(graph.senders.tolist(), graph.receivers.tolist())
    if graph.edges is None:
        g.add_edges_from((s, r, k, {}) for k, (s, r) in enumerate(pairs))
    else:
        rows = graph.edges.unbind(0)
        g.add_edges_from((s, r, k, {edge_attr: row}) for k, ((s, r), row) in enumerate(zip(pairs, rows)))
    if graph.globals is not None:
        g.graph[graph_attr] = graph.globals[0]
    return g


def _row(field: str, what: str, value: Any) -> Tensor:
    """One feature row: a number or a 1-d array-like as a ``[F]`` tensor."""
    try:
        t = torch.as_tensor(value)
    except Exception as e:  # noqa: BLE001 - re-raised with the element named
        raise GraphValidationError(
            f"{field}: {what} has a value that is not array-like ({type(value).__name__}: {e})"
        ) from None
    if t.dim() > 1:
        raise GraphValidationError(f"{field}: {what} has shape {tuple(t.shape)}; expected a number or a 1-d vector")
    return t.reshape(-1)


def _stack_rows(
    field: str, attr: str, items: list[tuple[str, dict[str, Any]]], size: Optional[int], dtype: Optional[torch.dtype]
) -> Optional[Tensor]:
    """``[rows, F]`` from the ``attr`` value of each element (all have it, or none: ``None``)."""
    have = [attr in d for _, d in items]
    if not any(have):
        if size is None or items:
            return None
        return torch.zeros(0, size, dtype=dtype or torch.get_default_dtype())
    if not all(have):
        missing, given = items[have.index(False)][0], items[have.index(True)][0]
        raise GraphValidationError(
            f"{field}: {missing} has no {attr!r} attribute but {given} has; give every one of them one or none"
        )
    rows = [_row(field, name, d[attr]) for name, d in items]
    widths = {r.shape[0] for r in rows}
    if len(widths) != 1 or (size is not None and widths != {size}):
        expected = f"{size} (the size given)" if size is not None else f"{rows[0].shape[0]} (as {items[0][0]})"
        bad = next(i for i, r in enumerate(rows) if r.shape[0] != (size if size is not None else rows[0].shape[0]))
        raise GraphValidationError(
            f"{field}: {items[bad][0]} has {rows[bad].shape[0]} features under {attr!r}, expected {expected}"
        )
    out = torch.stack(rows)
    if dtype is not None:
        return out.to(dtype)
    return out if out.is_floating_point() else out.to(torch.get_default_dtype())


def _ordered_edges(g: Any) -> list[tuple[Any, Any, Any, dict[str, Any]]]:
    """``(u, v, key, data)`` of every edge: by key when the keys are ``0 .. E-1`` (as :func:`to_networkx`
    writes them), else in networkx's order."""
    if not g.is_multigraph():
        return [(u, v, None, d) for u, v, d in g.edges(data=True)]
    edges = list(g.edges(keys=True, data=True))
    keys = [k for _, _, k, _ in edges]
    if all(type(k) is int for k in keys) and sorted(keys) == list(range(len(keys))):
        edges.sort(key=lambda e: e[2])
    return edges


def from_networkx(
    g: Any,
    *,
    node_attr: str = "features",
    edge_attr: str = "features",
    graph_attr: str = "features",
    node_size: Optional[int] = None,
    edge_size: Optional[int] = None,
    dtype: Optional[torch.dtype] = None,
) -> GraphsTuple:
    """A one-graph :class:`GraphsTuple` from a ``networkx.DiGraph`` or ``MultiDiGraph``.

    Nodes in ``g.nodes`` order (any hashable labels); edges in the order of their keys where the keys
    are ``0 .. E-1`` (what :func:`to_networkx` writes), else in networkx's ``g.edges`` order. Each
    node's ``node_attr`` (a number or a 1-d array-like) is its feature row; every node has it (``nodes
    [n, Fn]``) or none does (``None``); likewise ``edge_attr`` and ``g.graph[graph_attr]`` (``globals [1,
    Fg]``). A graph without nodes (or edges) has no rows to take a width from: ``node_size``
    (``edge_size``) then gives ``[0, size]`` features, else the field is ``None`` (graph_nets'
    shape hints). ``dtype`` casts the features; by default they keep theirs (integers become the
    default float dtype). Undirected graphs raise: ``g.to_directed()`` has both directions.
    """
    _networkx("from_networkx")
    if not (hasattr(g, "is_directed") and hasattr(g, "nodes") and hasattr(g, "edges")):
        raise TypeError(f"g: expected a networkx DiGraph or MultiDiGraph, got {type(g).__name__}")
    if not g.is_directed():
        raise GraphValidationError(
            "g: expected a directed graph (nx.DiGraph or nx.MultiDiGraph), got an undirected one; "
            "g.to_directed() has both directions of every edge"
        )
    for name, size in (("node_size", node_size), ("edge_size", edge_size)):
        if size is not None and (not isinstance(size, int) or isinstance(size, bool) or size < 0):
            raise GraphValidationError(f"{name}: expected a non-negative int or None, got {size!r}")
    if dtype is not None and (not isinstance(dtype, torch.dtype) or not dtype.is_floating_point):
        raise GraphValidationError(f"dtype: expected a floating torch dtype or None, got {dtype!r}")
    labels = list(g.nodes)
    position = {label: i for i, label in enumerate(labels)}
    edges = _ordered_edges(g)
    nodes = _stack_rows("nodes", node_attr, [(f"node {n!r}", g.nodes[n]) for n in labels], node_size, dtype)
    edge_items = [(f"edge {(u, v) if k is None else (u, v, k)!r}", d) for u, v, k, d in edges]
    features = _stack_rows("edges", edge_attr, edge_items, edge_size, dtype)
    globals_ = None
    if graph_attr in g.graph:
        globals_ = _stack_rows("globals", graph_attr, [("the graph", g.graph)], None, dtype)
    return GraphsTuple(
        nodes=nodes,
        edges=features,
        senders=torch.tensor([position[u] for u, _, _, _ in edges], dtype=torch.int64),
        receivers=torch.tensor([position[v] for _, v, _, _ in edges], dtype=torch.int64),
        globals=globals_,
        n_node=torch.tensor([len(labels)]),
        n_edge=torch.tensor([len(edges)]),
    )
