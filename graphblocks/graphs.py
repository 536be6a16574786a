"""Graph containers: :class:`GraphsTuple` and :class:`HeteroGraphsTuple`.

A batch of ``G`` graphs is stored concatenated, in the layout of DeepMind's graph_nets:

================  ===========  ==============================================================
field             shape        meaning
================  ===========  ==============================================================
``nodes``         ``[N, Fn]``  node features of all graphs, graph after graph (or ``None``)
``edges``         ``[E, Fe]``  edge features of all graphs, graph after graph (or ``None``)
``senders``       ``[E]``      int64 row of the node an edge starts at (global node index)
``receivers``     ``[E]``      int64 row of the node an edge points to (global node index)
``globals``       ``[G, Fg]``  one feature row per graph (or ``None``)
``n_node``        ``[G]``      int64 number of nodes of each graph, ``N = n_node.sum()``
``n_edge``        ``[G]``      int64 number of edges of each graph, ``E = n_edge.sum()``
================  ===========  ==============================================================

Edges point from sender to receiver: a receiver aggregates the messages of its in-edges.

:class:`HeteroGraphsTuple` holds several node types (keyed by name) and several directed edge
types keyed by :class:`EdgeType` ``(src, dst, rel)``; the senders of an edge type index rows of
its ``src`` node type, its receivers rows of its ``dst`` node type.

Construction runs cheap checks (ranks, dtypes, lengths, ``sum(n_node)`` against the rows).
:meth:`GraphsTuple.validate` runs the full checks (index ranges, edges inside their own graph,
finite features). Every failure raises :class:`GraphValidationError`, a ``ValueError``.
"""

from __future__ import annotations

from typing import Any, Callable, Iterable, Mapping, NamedTuple, Optional, Union

import attrs
import torch
from torch import Tensor

__all__ = [
    "EdgeType",
    "GraphValidationError",
    "GraphsTuple",
    "HeteroGraphsTuple",
    "NODE_FIELDS",
]

FEATURE_FIELDS = ("nodes", "edges", "globals")
NODE_FIELDS = FEATURE_FIELDS  # kept for the public name: the fields ``map`` applies to by default.
_STRUCTURE_FIELDS = ("senders", "receivers", "n_node", "n_edge")


class GraphValidationError(ValueError):
    """A graph container got a field of the wrong shape, dtype or value.

    The message names the field, what was expected and what was found.
    """


class EdgeType(NamedTuple):
    """A directed edge type: edges from node type ``src`` to node type ``dst``.

    ``rel`` tells apart several relations between the same two node types.
    A plain ``(src, dst)`` or ``(src, dst, rel)`` tuple is accepted wherever an edge type is.
    """

    src: str
    dst: str
    rel: str = "to"

    @classmethod
    def coerce(cls, key: Union["EdgeType", tuple]) -> "EdgeType":
        """Normalize a tuple to an :class:`EdgeType`, with a clear error on anything else."""
        if isinstance(key, EdgeType):
            return key
        if isinstance(key, tuple) and len(key) in (2, 3) and all(isinstance(k, str) for k in key):
            return cls(*key)
        raise GraphValidationError(
            f"edge type: expected EdgeType(src, dst, rel) or a (src, dst[, rel]) tuple of str, got {key!r}"
        )

    def reversed(self, rel: Optional[str] = None) -> "EdgeType":
        """The edge type pointing the other way (``rel`` defaults to ``"rev_" + rel``)."""
        return EdgeType(self.dst, self.src, rel if rel is not None else f"rev_{self.rel}")

    def __str__(self) -> str:
        return f"{self.src}-[{self.rel}]->{self.dst}"


# ----------------------------------------------------------------------------- checks


def _fail(field: str, expected: str, actual: Any) -> GraphValidationError:
    return GraphValidationError(f"{field}: expected {expected}, got {actual}")


def _describe(t: Any) -> str:
    if isinstance(t, Tensor):
        return f"tensor of shape {tuple(t.shape)} and dtype {t.dtype}"
    return f"{type(t).__name__} {t!r}"


def _check_index(field: str, t: Any) -> None:
    if not isinstance(t, Tensor):
        raise _fail(field, "a 1-d int64 tensor", _describe(t))
    if t.dtype != torch.int64:
        raise _fail(field, "dtype torch.int64", t.dtype)
    if t.dim() != 1:
        raise _fail(field, "a 1-d tensor", f"shape {tuple(t.shape)}")


def _check_features(field: str, t: Any, rows: Optional[int]) -> None:
    """Features are ``None`` or a floating ``[rows, F]`` tensor (``rows`` None: not checked)."""
    if t is None:
        return
    if not isinstance(t, Tensor):
        raise _fail(field, "a 2-d tensor or None", _describe(t))
    if t.dim() != 2:
        raise _fail(field, "a 2-d tensor [rows, features]", f"shape {tuple(t.shape)}")
    if not (t.is_floating_point() or t.is_complex()):
        raise _fail(field, "a floating point dtype", t.dtype)
    if rows is not None and t.shape[0] != rows:
        raise _fail(field, f"{rows} rows", f"{t.shape[0]} rows (shape {tuple(t.shape)})")


def _total(field: str, counts: Tensor) -> int:
    """``counts.sum()`` as int; needs a host sync, which the checks accept once per container."""
    total = int(counts.sum()) if counts.numel() else 0
    if counts.numel() and int(counts.min()) < 0:
        raise _fail(field, "non-negative counts", counts.tolist())
    return total


def _check_finite(field: str, t: Optional[Tensor]) -> None:
    if t is not None and t.numel() and not bool(torch.isfinite(t).all()):
        bad = (~torch.isfinite(t)).nonzero()[0].tolist()
        raise _fail(field, "finite values", f"a non-finite value at {bad}")


def _check_edge_indices(
    prefix: str,
    senders: Tensor,
    receivers: Tensor,
    n_edge: Tensor,
    n_src: Tensor,
    n_dst: Tensor,
) -> None:
    """Index ranges, and every edge between nodes of its own graph."""
    for name, idx, counts in (("senders", senders, n_src), ("receivers", receivers, n_dst)):
        total = int(counts.sum())
        field = f"{prefix}{name}"
        if idx.numel() == 0:
            continue
        lo, hi = int(idx.min()), int(idx.max())
        if lo < 0 or hi >= total:
            raise _fail(field, f"indices in [0, {total})", f"range [{lo}, {hi}]")
        offsets = torch.cumsum(counts, 0) - counts
        edge_graph = torch.repeat_interleave(torch.arange(len(n_edge), device=idx.device), n_edge)
        start = offsets[edge_graph]
        outside = (idx < start) | (idx >= start + counts[edge_graph])
        if bool(outside.any()):
            e = int(outside.nonzero()[0])
            g = int(edge_graph[e])
            raise _fail(
                field,
                f"edge {e} (in graph {g}) to point at a node of graph {g}, rows "
                f"[{int(start[e])}, {int(start[e] + counts[g])})",
                f"index {int(idx[e])}",
            )


def _segment_ids(counts: Tensor, total: int) -> Tensor:
    """``[total]`` id of the segment each row belongs to, for ``counts [G]``."""
    return torch.repeat_interleave(
        torch.arange(counts.shape[0], device=counts.device), counts, output_size=total
    )


# ----------------------------------------------------------------------------- GraphsTuple


@attrs.frozen(eq=False, repr=False)
class GraphsTuple:
    """A batch of ``G`` homogeneous graphs (see the module docstring for the field shapes).

    Immutable: change fields with :meth:`replace`. Construction checks shapes, dtypes and counts
    (one host sync for ``n_node.sum()``/``n_edge.sum()``); :meth:`validate` checks index ranges,
    that every edge stays in its own graph, and that features are finite.
    """

    nodes: Optional[Tensor]
    edges: Optional[Tensor]
    senders: Tensor
    receivers: Tensor
    globals: Optional[Tensor]
    n_node: Tensor
    n_edge: Tensor
    # Derived index tensors (graph of each node/edge, in-degree), carried over by `replace`
    # while the structure fields stay the same: every hop of a Stack reuses them.
    _cache: dict = attrs.field(factory=dict, alias="_cache", kw_only=True)

    def __attrs_post_init__(self) -> None:
        for name in _STRUCTURE_FIELDS:
            _check_index(name, getattr(self, name))
        num_graphs = self.n_node.shape[0]
        if self.n_edge.shape[0] != num_graphs:
            raise _fail("n_edge", f"length {num_graphs} (the length of n_node)", self.n_edge.shape[0])
        if "num_nodes" not in self._cache:
            self._cache["num_nodes"] = _total("n_node", self.n_node)
            self._cache["num_edges"] = _total("n_edge", self.n_edge)
        num_edges = self._cache["num_edges"]
        for name in ("senders", "receivers"):
            if getattr(self, name).shape[0] != num_edges:
                raise _fail(name, f"length {num_edges} (sum of n_edge)", getattr(self, name).shape[0])
        _check_features("nodes", self.nodes, self._cache["num_nodes"])
        _check_features("edges", self.edges, num_edges)
        _check_features("globals", self.globals, num_graphs)

    # ---- sizes
    @property
    def num_graphs(self) -> int:
        return self.n_node.shape[0]

    @property
    def num_nodes(self) -> int:
        return self._cache["num_nodes"]

    @property
    def num_edges(self) -> int:
        return self._cache["num_edges"]

    @property
    def device(self) -> torch.device:
        return self.n_node.device

    # ---- derived indices
    def node_graph_index(self) -> Tensor:
        """``[N]`` int64: the graph each node belongs to."""
        if "node_graph" not in self._cache:
            self._cache["node_graph"] = _segment_ids(self.n_node, self.num_nodes)
        return self._cache["node_graph"]

    def edge_graph_index(self) -> Tensor:
        """``[E]`` int64: the graph each edge belongs to."""
        if "edge_graph" not in self._cache:
            self._cache["edge_graph"] = _segment_ids(self.n_edge, self.num_edges)
        return self._cache["edge_graph"]

    def cached(self, key: str, compute: Callable[[], Any]) -> Any:
        """A value derived from the structure (senders, receivers, counts) only, computed once.

        Blocks use it for segment counts; it survives :meth:`replace` of feature fields.
        """
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    # ---- functional updates
    def replace(self, **fields: Any) -> "GraphsTuple":
        """A copy with the given fields replaced (like ``attrs.evolve``)."""
        unknown = set(fields) - set(FEATURE_FIELDS + _STRUCTURE_FIELDS)
        if unknown:
            raise GraphValidationError(
                f"replace: unknown field(s) {sorted(unknown)}; fields are {list(FEATURE_FIELDS + _STRUCTURE_FIELDS)}"
            )
        same_structure = not any(k in fields for k in _STRUCTURE_FIELDS)
        values = {k: fields.get(k, getattr(self, k)) for k in FEATURE_FIELDS + _STRUCTURE_FIELDS}
        return GraphsTuple(**values, _cache=self._cache if same_structure else {})

    def map(self, fn: Callable[[Tensor], Tensor], fields: Iterable[str] = FEATURE_FIELDS) -> "GraphsTuple":
        """Apply ``fn`` to each named field that is not ``None``."""
        fields = tuple(fields)
        return self.replace(**{k: fn(getattr(self, k)) for k in fields if getattr(self, k) is not None})

    def to(self, *args: Any, **kwargs: Any) -> "GraphsTuple":
        """Move to a device and/or cast features to a dtype (index fields stay int64).

        Accepts what ``Tensor.to`` accepts: ``graph.to("cuda")``, ``graph.to(torch.float64)``.
        """
        def feature(t: Optional[Tensor]) -> Optional[Tensor]:
            return None if t is None else t.to(*args, **kwargs)

        def index(t: Tensor) -> Tensor:
            return t.to(*args, **kwargs).long()

        return GraphsTuple(
            nodes=feature(self.nodes),
            edges=feature(self.edges),
            globals=feature(self.globals),
            senders=index(self.senders),
            receivers=index(self.receivers),
            n_node=index(self.n_node),
            n_edge=index(self.n_edge),
        )

    def validate(self) -> "GraphsTuple":
        """Run the full checks; returns ``self`` so it can be chained. Costs host syncs."""
        _check_edge_indices("", self.senders, self.receivers, self.n_edge, self.n_node, self.n_node)
        for name in FEATURE_FIELDS:
            _check_finite(name, getattr(self, name))
        return self

    def __repr__(self) -> str:
        def shape(t: Optional[Tensor]) -> str:
            return "None" if t is None else str(list(t.shape))

        return (
            f"GraphsTuple(num_graphs={self.num_graphs}, nodes={shape(self.nodes)}, "
            f"edges={shape(self.edges)}, globals={shape(self.globals)})"
        )


# ----------------------------------------------------------------------------- HeteroGraphsTuple


def _edge_keyed(field: str, mapping: Mapping) -> dict:
    if not isinstance(mapping, Mapping):
        raise _fail(field, "a mapping from edge type to tensor", _describe(mapping))
    out: dict = {}
    for key, value in mapping.items():
        try:
            et = EdgeType.coerce(key)
        except GraphValidationError as e:
            raise GraphValidationError(f"{field}: {e}") from None
        if et in out:
            raise _fail(field, "each edge type once", f"{et} twice")
        out[et] = value
    return out


def _node_keyed(field: str, mapping: Mapping) -> dict:
    if not isinstance(mapping, Mapping):
        raise _fail(field, "a mapping from node type name to tensor", _describe(mapping))
    for key in mapping:
        if not isinstance(key, str):
            raise _fail(field, "str node type names", repr(key))
    return dict(mapping)


@attrs.frozen(eq=False, repr=False)
class HeteroGraphsTuple:
    """A batch of ``G`` heterogeneous graphs with typed nodes and typed directed edges.

    Fields (``N_t`` rows of node type ``t``, ``E_r`` rows of edge type ``r``):

    - ``nodes[t]``: ``[N_t, F_t]`` or ``None``; ``n_node[t]``: ``[G]`` int64, ``N_t = n_node[t].sum()``.
      The node types are the keys of ``n_node``; ``nodes`` may omit a type (same as ``None``).
    - ``edges[r]``: ``[E_r, F_r]`` or ``None``; ``senders[r]``, ``receivers[r]``: ``[E_r]`` int64
      rows of node types ``r.src`` and ``r.dst``; ``n_edge[r]``: ``[G]`` int64. The edge types are
      the keys of ``n_edge``; keys are :class:`EdgeType` (plain tuples are normalized).
    - ``globals``: ``[G, Fg]`` or ``None``.
    """

    nodes: Mapping[str, Optional[Tensor]] = attrs.field(converter=lambda m: _node_keyed("nodes", m))
    n_node: Mapping[str, Tensor] = attrs.field(converter=lambda m: _node_keyed("n_node", m))
    edges: Mapping[EdgeType, Optional[Tensor]] = attrs.field(converter=lambda m: _edge_keyed("edges", m))
    senders: Mapping[EdgeType, Tensor] = attrs.field(converter=lambda m: _edge_keyed("senders", m))
    receivers: Mapping[EdgeType, Tensor] = attrs.field(converter=lambda m: _edge_keyed("receivers", m))
    n_edge: Mapping[EdgeType, Tensor] = attrs.field(converter=lambda m: _edge_keyed("n_edge", m))
    globals: Optional[Tensor] = None
    _cache: dict = attrs.field(factory=dict, alias="_cache", kw_only=True)

    def __attrs_post_init__(self) -> None:
        if not self.n_node:
            raise _fail("n_node", "at least one node type", "an empty mapping")
        num_graphs = None
        for t, counts in self.n_node.items():
            _check_index(f"n_node[{t!r}]", counts)
            if num_graphs is None:
                num_graphs = counts.shape[0]
            elif counts.shape[0] != num_graphs:
                raise _fail(f"n_node[{t!r}]", f"length {num_graphs} (as the other node types)", counts.shape[0])
        for t in self.nodes:
            if t not in self.n_node:
                raise _fail("nodes", f"node types among {sorted(self.n_node)} (the keys of n_node)", repr(t))
        if "num_nodes" not in self._cache:
            self._cache["num_nodes"] = {t: _total(f"n_node[{t!r}]", c) for t, c in self.n_node.items()}
            self._cache["num_edges"] = {}
        for t, rows in self._cache["num_nodes"].items():
            _check_features(f"nodes[{t!r}]", self.nodes.get(t), rows)
        for name in ("edges", "senders", "receivers"):
            extra = set(getattr(self, name)) - set(self.n_edge)
            if extra:
                raise _fail(name, f"edge types among {sorted(map(str, self.n_edge))} (the keys of n_edge)",
                            sorted(map(str, extra)))
        for et, counts in self.n_edge.items():
            for side in (et.src, et.dst):
                if side not in self.n_node:
                    raise _fail(f"n_edge[{et}]", f"node types among {sorted(self.n_node)}", repr(side))
            _check_index(f"n_edge[{et}]", counts)
            if counts.shape[0] != num_graphs:
                raise _fail(f"n_edge[{et}]", f"length {num_graphs} (the number of graphs)", counts.shape[0])
            if et not in self._cache["num_edges"]:
                self._cache["num_edges"][et] = _total(f"n_edge[{et}]", counts)
            rows = self._cache["num_edges"][et]
            for name in ("senders", "receivers"):
                idx = getattr(self, name).get(et)
                if idx is None:
                    raise _fail(f"{name}[{et}]", "an index tensor for every edge type in n_edge", "nothing")
                _check_index(f"{name}[{et}]", idx)
                if idx.shape[0] != rows:
                    raise _fail(f"{name}[{et}]", f"length {rows} (sum of n_edge[{et}])", idx.shape[0])
            _check_features(f"edges[{et}]", self.edges.get(et), rows)
        _check_features("globals", self.globals, num_graphs)

    # ---- types and sizes
    @property
    def node_types(self) -> tuple[str, ...]:
        return tuple(self.n_node)

    @property
    def edge_types(self) -> tuple[EdgeType, ...]:
        return tuple(self.n_edge)

    @property
    def num_graphs(self) -> int:
        return next(iter(self.n_node.values())).shape[0]

    @property
    def num_nodes(self) -> dict[str, int]:
        return dict(self._cache["num_nodes"])

    @property
    def num_edges(self) -> dict[EdgeType, int]:
        return dict(self._cache["num_edges"])

    @property
    def device(self) -> torch.device:
        return next(iter(self.n_node.values())).device

    def node_graph_index(self, node_type: str) -> Tensor:
        """``[N_t]`` int64: the graph each node of ``node_type`` belongs to."""
        return self.cached(("node_graph", node_type),
                           lambda: _segment_ids(self.n_node[node_type], self._cache["num_nodes"][node_type]))

    def edge_graph_index(self, edge_type: Union[EdgeType, tuple]) -> Tensor:
        """``[E_r]`` int64: the graph each edge of ``edge_type`` belongs to."""
        et = EdgeType.coerce(edge_type)
        return self.cached(("edge_graph", et),
                           lambda: _segment_ids(self.n_edge[et], self._cache["num_edges"][et]))

    def cached(self, key: Any, compute: Callable[[], Any]) -> Any:
        """A value derived from the structure only, computed once (see :meth:`GraphsTuple.cached`)."""
        if key not in self._cache:
            self._cache[key] = compute()
        return self._cache[key]

    # ---- functional updates
    def replace(self, **fields: Any) -> "HeteroGraphsTuple":
        """A copy with the given fields replaced. Mappings are replaced whole."""
        names = ("nodes", "edges", "globals") + _STRUCTURE_FIELDS
        unknown = set(fields) - set(names)
        if unknown:
            raise GraphValidationError(f"replace: unknown field(s) {sorted(unknown)}; fields are {list(names)}")
        same_structure = not any(k in fields for k in _STRUCTURE_FIELDS)
        values = {k: fields.get(k, getattr(self, k)) for k in names}
        return HeteroGraphsTuple(**values, _cache=self._cache if same_structure else {})

    def map(self, fn: Callable[[Tensor], Tensor], fields: Iterable[str] = FEATURE_FIELDS) -> "HeteroGraphsTuple":
        """Apply ``fn`` to every tensor of the named feature fields that is not ``None``."""
        out: dict[str, Any] = {}
        for name in fields:
            value = getattr(self, name)
            if name == "globals":
                if value is not None:
                    out[name] = fn(value)
            else:
                out[name] = {k: (None if v is None else fn(v)) for k, v in value.items()}
        return self.replace(**out)

    def to(self, *args: Any, **kwargs: Any) -> "HeteroGraphsTuple":
        """Move to a device and/or cast features to a dtype (index fields stay int64)."""
        def feature(t: Optional[Tensor]) -> Optional[Tensor]:
            return None if t is None else t.to(*args, **kwargs)

        def index(t: Tensor) -> Tensor:
            return t.to(*args, **kwargs).long()

        return HeteroGraphsTuple(
            nodes={k: feature(v) for k, v in self.nodes.items()},
            n_node={k: index(v) for k, v in self.n_node.items()},
            edges={k: feature(v) for k, v in self.edges.items()},
            senders={k: index(v) for k, v in self.senders.items()},
            receivers={k: index(v) for k, v in self.receivers.items()},
            n_edge={k: index(v) for k, v in self.n_edge.items()},
            globals=feature(self.globals),
        )

    def validate(self) -> "HeteroGraphsTuple":
        """Full checks: index ranges, edges inside their graph, finite features."""
        for et in self.edge_types:
            _check_edge_indices(
                f"[{et}] ", self.senders[et], self.receivers[et], self.n_edge[et],
                self.n_node[et.src], self.n_node[et.dst],
            )
            _check_finite(f"edges[{et}]", self.edges.get(et))
        for t in self.node_types:
            _check_finite(f"nodes[{t!r}]", self.nodes.get(t))
        _check_finite("globals", self.globals)
        return self

    def __repr__(self) -> str:
        def shape(t: Optional[Tensor]) -> str:
            return "None" if t is None else str(list(t.shape))

        nodes = ", ".join(f"{t}: {shape(self.nodes.get(t))}" for t in self.node_types)
        edges = ", ".join(f"{et}: {shape(self.edges.get(et))}" for et in self.edge_types)
        return (
            f"HeteroGraphsTuple(num_graphs={self.num_graphs}, nodes={{{nodes}}}, "
            f"edges={{{edges}}}, globals={shape(self.globals)})"
        )
