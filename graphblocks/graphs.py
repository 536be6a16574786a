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

import json
from typing import Any, Callable, Iterable, Mapping, NamedTuple, Optional, TypeVar, Union

import torch
import torch._subclasses.fake_tensor as _fake_tensor
import torch.utils._pytree as _pytree
from torch import Tensor

from .errors import InputError

__all__ = [
    "AnyGraph",
    "EdgeType",
    "GraphValidationError",
    "GraphsTuple",
    "HeteroGraphsTuple",
    "NODE_FIELDS",
]

_T = TypeVar("_T")
_V = TypeVar("_V")

FEATURE_FIELDS = ("nodes", "edges", "globals")
NODE_FIELDS = FEATURE_FIELDS  # kept for the public name: the fields ``map`` applies to by default.
_STRUCTURE_FIELDS = ("senders", "receivers", "n_node", "n_edge")
_ALL_FIELDS = ("nodes", "edges", "senders", "receivers", "globals", "n_node", "n_edge")  # constructor order
_HETERO_FIELDS = ("nodes", "n_node", "edges", "senders", "receivers", "n_edge", "globals")  # constructor order


def _same_objects(new: Any, old: Any) -> bool:
    """Whether a structure field given to ``replace`` is the one the graph has: the same tensor object, or (hetero)
    a mapping of the same types to the same tensor objects. Then the cached structure (layouts, counts) carries over.
    """
    if new is old:
        return True
    if not (isinstance(new, Mapping) and isinstance(old, Mapping)) or len(new) != len(old):
        return False
    return all(k in old and old[k] is v for k, v in new.items())


class GraphValidationError(InputError):
    """A graph container got a field of the wrong shape, dtype or value.

    The message names the field, what was expected and what was found.
    """


class EdgeType(NamedTuple):
    """A directed edge type: edges from node type ``src`` to node type ``dst``.

    ``rel`` tells apart several relations between the same two node types.
    A plain ``(src, dst)`` or ``(src, dst, rel)`` tuple is accepted wherever an edge type is.
    ``EdgeType`` is the one form of an edge type in every mapping and argument; its one string form,
    ``"src->rel->dst"`` (:func:`edge_type_key`), is what ``str()`` prints and what module and
    ``state_dict`` keys use (PyG spells it ``(src, rel, dst)``, see :func:`graphblocks.to_pyg`).
    """

    src: str
    dst: str
    rel: str = "to"

    @classmethod
    def coerce(cls, key: EdgeTypeLike) -> EdgeType:
        """Normalize a tuple to an :class:`EdgeType`, with a clear error on anything else."""
        if isinstance(key, EdgeType):
            return key
        if isinstance(key, tuple) and len(key) in (2, 3) and all(isinstance(k, str) for k in key):
            return cls(*key)
        raise GraphValidationError(
            f"edge type: expected EdgeType(src, dst, rel) or a (src, dst[, rel]) tuple of str, got {key!r}"
        )

    def reversed(self, rel: Optional[str] = None) -> EdgeType:
        """The edge type pointing the other way (``rel`` defaults to ``"rev_" + rel``)."""
        return EdgeType(self.dst, self.src, rel if rel is not None else f"rev_{self.rel}")

    def __str__(self) -> str:
        return edge_type_key(self)


#: An edge type as arguments take it: an :class:`EdgeType` or a plain ``(src, dst[, rel])`` tuple of str.
EdgeTypeLike = Union[EdgeType, tuple[str, ...]]

#: A mapping keyed by edge type as arguments take it (``{EdgeType | (src, dst[, rel]): value}``). Mapping
#: keys are invariant for a type checker, so the alias lists the key types a caller's dict can have.
EdgeTypeMapping = Union[
    Mapping[EdgeType, _V], Mapping[tuple[str, str], _V], Mapping[tuple[str, str, str], _V], Mapping[EdgeTypeLike, _V]
]

# The structure cache of a container: the sizes under "num_nodes"/"num_edges" and the values of
# ``cached(key, ...)`` under their keys (index tensors, counts): keys and values of several kinds.
_Cache = dict[Any, Any]


def edge_type_key(edge_type: EdgeType) -> str:
    """The string form of an edge type, ``"src->rel->dst"``.

    The key of its model in a ``ModuleDict`` (so in ``state_dict`` keys), in other string-keyed state,
    and how messages print it.
    """
    return f"{edge_type.src}->{edge_type.rel}->{edge_type.dst}"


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
    return torch.repeat_interleave(torch.arange(counts.shape[0], device=counts.device), counts, output_size=total)


# ----------------------------------------------------------------------------- shared machinery


def is_compiling() -> bool:
    """Whether ``torch.compile`` / ``torch.export`` (dynamo) is tracing the calling code."""
    check = getattr(torch.compiler, "is_compiling", None)
    return bool(check() if check is not None else torch._dynamo.is_compiling())


def is_tracing(t: Tensor) -> bool:
    """Whether ``torch.compile`` / ``torch.export`` is tracing (``t`` a fake tensor, or dynamo running).

    Value checks that need a host sync are skipped then; the sizes come from the shapes.
    """
    return is_compiling() or _fake_tensor.is_fake(t)


def _counts_summary(field_counts: Mapping[str, Tensor]) -> dict[str, int]:
    """``{field: counts.sum()}`` for several count tensors, rejecting negative counts.

    On the CPU the counts are read as Python lists (fastest for the small ``[G]`` tensors of single
    graphs); elsewhere the sums and minima travel to the host in ONE transfer.
    """
    fields = list(field_counts)
    if all(field_counts[name].device.type == "cpu" for name in fields):
        lists = [field_counts[name].tolist() for name in fields]
        values = [(sum(c), min(c, default=0)) for c in lists]
    else:
        stats = [
            torch.stack([c.sum(), c.min()]) if c.numel() else c.new_zeros(2)
            for c in (field_counts[name] for name in fields)
        ]
        values = [tuple(v) for v in torch.stack(stats).tolist()] if stats else []
    out = {}
    for name, (total, low) in zip(fields, values):
        if low < 0:
            raise _fail(name, "non-negative counts", field_counts[name].tolist())
        out[name] = int(total)
    return out


def _parse_to(*args: Any, **kwargs: Any) -> tuple[Optional[torch.device], Optional[torch.dtype], bool]:
    """``(device, dtype, non_blocking)`` from the arguments ``Tensor.to`` accepts."""
    device, dtype, non_blocking, _ = torch._C._nn._parse_to(*args, **kwargs)
    if dtype is not None and not dtype.is_floating_point and not dtype.is_complex:
        raise GraphValidationError(
            f"to: dtype {dtype} is not a floating point dtype; a cast applies to the feature fields, which must "
            "stay floating (the index fields always stay int64)"
        )
    return device, dtype, non_blocking


def _feature_to(t: Optional[Tensor], device: Any, dtype: Any, non_blocking: bool) -> Optional[Tensor]:
    return None if t is None else t.to(device=device, dtype=dtype, non_blocking=non_blocking)


def _index_to(t: Tensor, device: Any, non_blocking: bool) -> Tensor:
    # Index fields move but are never cast: casting them to bfloat16/float16 would corrupt node ids.
    return t if device is None else t.to(device=device, non_blocking=non_blocking)


def _sizes_only(cache: _Cache) -> _Cache:
    """The sizes of a cache (python ints, valid on any device), without its derived tensors."""
    return {k: cache[k] for k in ("num_nodes", "num_edges") if k in cache}


class _Frozen:
    """Immutable fields: set once in ``__init__`` through ``_set``; ``replace`` makes changed copies."""

    __slots__ = ()

    def _set(self, name: str, value: Any) -> None:
        object.__setattr__(self, name, value)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable: use .replace({name}=...) for a changed copy")

    def __delattr__(self, name: str) -> None:
        raise AttributeError(f"{type(self).__name__} is immutable")


# ----------------------------------------------------------------------------- GraphsTuple


class GraphsTuple(_Frozen):
    """A batch of ``G`` homogeneous graphs (see the module docstring for the field shapes).

    Immutable: change fields with :meth:`replace`. Construction checks shapes, dtypes and counts
    (one host sync, none when the sizes are carried over by ``replace``/``map``; none under
    ``torch.compile``, where the sizes come from the tensor shapes); :meth:`validate` checks index
    ranges, that every edge stays in its own graph, and that features are finite.

    A registered pytree node: ``torch.utils._pytree.tree_map`` maps its fields, and
    ``torch.compile`` / ``torch.export`` take and return it. Tensor-like methods: :meth:`to`,
    :meth:`cpu`, :meth:`cuda`, :meth:`pin_memory`, :meth:`detach`, :meth:`clone`.
    """

    __slots__ = ("nodes", "edges", "senders", "receivers", "globals", "n_node", "n_edge", "_cache")

    nodes: Optional[Tensor]
    edges: Optional[Tensor]
    senders: Tensor
    receivers: Tensor
    globals: Optional[Tensor]
    n_node: Tensor
    n_edge: Tensor
    # Derived index tensors (graph of each node/edge, degrees) and the sizes, carried over by
    # `replace` while the structure fields stay the same: every hop of a Stack reuses them.
    _cache: _Cache

    def __init__(
        self,
        nodes: Optional[Tensor],
        edges: Optional[Tensor],
        senders: Tensor,
        receivers: Tensor,
        globals: Optional[Tensor],  # noqa: A002 (graph_nets' field name)
        n_node: Tensor,
        n_edge: Tensor,
        *,
        _cache: Optional[_Cache] = None,
    ) -> None:
        for name, value in (
            ("nodes", nodes),
            ("edges", edges),
            ("senders", senders),
            ("receivers", receivers),
            ("globals", globals),
            ("n_node", n_node),
            ("n_edge", n_edge),
        ):
            self._set(name, value)
        self._set("_cache", {} if _cache is None else _cache)
        self._check()

    def _check(self) -> None:
        for name in _STRUCTURE_FIELDS:
            _check_index(name, getattr(self, name))
        num_graphs = self.n_node.shape[0]
        if self.n_edge.shape[0] != num_graphs:
            raise _fail("n_edge", f"length {num_graphs} (the length of n_node)", self.n_edge.shape[0])
        cache = self._cache
        if "num_nodes" not in cache:
            if is_tracing(self.n_node):
                _check_features("nodes", self.nodes, None)
                # No host syncs while tracing: the sizes are the shapes (checked eagerly elsewhere).
                cache["num_edges"] = self.senders.shape[0]
                if self.nodes is not None:
                    cache["num_nodes"] = self.nodes.shape[0]
                else:
                    cache["num_nodes"] = int(self.n_node.sum())
            else:
                totals = _counts_summary({"n_node": self.n_node, "n_edge": self.n_edge})
                cache["num_nodes"], cache["num_edges"] = totals["n_node"], totals["n_edge"]
        num_edges = cache["num_edges"]
        for name in ("senders", "receivers"):
            if getattr(self, name).shape[0] != num_edges:
                raise _fail(name, f"length {num_edges} (sum of n_edge)", getattr(self, name).shape[0])
        _check_features("nodes", self.nodes, cache["num_nodes"])
        _check_features("edges", self.edges, num_edges)
        _check_features("globals", self.globals, num_graphs)

    # ---- sizes
    @property
    def num_graphs(self) -> int:
        return self.n_node.shape[0]

    @property
    def num_nodes(self) -> int:
        count: int = self._cache["num_nodes"]
        return count

    @property
    def num_edges(self) -> int:
        count: int = self._cache["num_edges"]
        return count

    @property
    def device(self) -> torch.device:
        return self.n_node.device

    # ---- derived indices
    def node_graph_index(self) -> Tensor:
        """``[N]`` int64: the graph each node belongs to."""
        return self.cached("node_graph", lambda: _segment_ids(self.n_node, self.num_nodes))

    def edge_graph_index(self) -> Tensor:
        """``[E]`` int64: the graph each edge belongs to."""
        return self.cached("edge_graph", lambda: _segment_ids(self.n_edge, self.num_edges))

    def cached(self, key: Any, compute: Callable[[], _T]) -> _T:
        """A value derived from the structure (senders, receivers, counts) only, computed once.

        Blocks use it for segment counts; it survives :meth:`replace` of feature fields.
        """
        if key not in self._cache:
            self._cache[key] = compute()
        value: _T = self._cache[key]
        return value

    def peek_cached(self, key: Any, default: Any = None) -> Any:
        """The cached value of ``key``, or ``default`` without computing anything.

        For code that must not compute (a host sync) while ``torch.compile`` traces.
        """
        return self._cache.get(key, default)

    # ---- functional updates
    def replace(self, **fields: Any) -> GraphsTuple:
        """A copy with the given fields replaced (like ``attrs.evolve`` / ``NamedTuple._replace``).

        The copy keeps the structure cache (:meth:`cached`: layouts, counts) unless a structure field
        (``senders``, ``receivers``, ``n_node``, ``n_edge``) is given as another tensor object.
        """
        unknown = set(fields) - set(_ALL_FIELDS)
        if unknown:
            raise GraphValidationError(f"replace: unknown field(s) {sorted(unknown)}; fields are {list(_ALL_FIELDS)}")
        same_structure = all(k not in fields or _same_objects(fields[k], getattr(self, k)) for k in _STRUCTURE_FIELDS)
        values = {k: fields[k] if k in fields else getattr(self, k) for k in _ALL_FIELDS}
        return GraphsTuple(**values, _cache=self._cache if same_structure else None)

    def map(self, fn: Callable[[Tensor], Tensor], fields: Iterable[str] = FEATURE_FIELDS) -> GraphsTuple:
        """Apply ``fn`` to each named field that is not ``None``."""
        fields = tuple(fields)
        return self.replace(**{k: fn(getattr(self, k)) for k in fields if getattr(self, k) is not None})

    def _map_all(
        self, feature: Callable[[Tensor], Tensor], index: Callable[[Tensor], Tensor], cache: Optional[_Cache]
    ) -> GraphsTuple:
        def opt(t: Optional[Tensor]) -> Optional[Tensor]:
            return None if t is None else feature(t)

        return GraphsTuple(
            nodes=opt(self.nodes),
            edges=opt(self.edges),
            senders=index(self.senders),
            receivers=index(self.receivers),
            globals=opt(self.globals),
            n_node=index(self.n_node),
            n_edge=index(self.n_edge),
            _cache=cache,
        )

    def to(self, *args: Any, **kwargs: Any) -> GraphsTuple:
        """Move to a device and/or cast the feature fields (index fields stay int64).

        Accepts what ``Tensor.to`` accepts: ``graph.to("cuda")``, ``graph.to(torch.bfloat16)``,
        ``graph.to("cuda", torch.float16, non_blocking=True)``, ``graph.to(other_tensor)``. A
        dtype applies to ``nodes``, ``edges`` and ``globals`` only and must be floating.
        """
        device, dtype, non_blocking = _parse_to(*args, **kwargs)
        return self._map_all(
            lambda t: t.to(device=device, dtype=dtype, non_blocking=non_blocking),
            lambda t: _index_to(t, device, non_blocking),
            _sizes_only(self._cache),
        )

    def cpu(self) -> GraphsTuple:
        """The graph with every field on the CPU."""
        return self.to("cpu")

    def cuda(self, device: Any = None, non_blocking: bool = False) -> GraphsTuple:
        """The graph with every field on a CUDA device (default: the current one)."""
        if device is None:
            device = "cuda"
        elif isinstance(device, int):
            device = torch.device("cuda", device)
        return self.to(device, non_blocking=non_blocking)

    def pin_memory(self) -> GraphsTuple:
        """Every field in pinned (page-locked) host memory, for fast ``non_blocking`` copies to a GPU."""
        return self._map_all(Tensor.pin_memory, Tensor.pin_memory, _sizes_only(self._cache))

    def detach(self) -> GraphsTuple:
        """Features detached from the autograd graph (shares storage)."""
        return self.map(Tensor.detach)

    def clone(self) -> GraphsTuple:
        """A copy with every field cloned (new storage)."""
        return self._map_all(Tensor.clone, Tensor.clone, _sizes_only(self._cache))

    def validate(self) -> GraphsTuple:
        """Run the full checks; returns ``self`` so it can be chained. Costs host syncs."""
        _check_edge_indices("", self.senders, self.receivers, self.n_edge, self.n_node, self.n_node)
        for name in FEATURE_FIELDS:
            _check_finite(name, getattr(self, name))
        return self

    def __repr__(self) -> str:
        return (
            f"GraphsTuple(num_graphs={self.num_graphs}, nodes={_shape(self.nodes)}, "
            f"edges={_shape(self.edges)}, globals={_shape(self.globals)})"
        )

    def __reduce__(self) -> Any:  # pickling (DataLoader workers, torch.save): fields only, no cache
        return (_rebuild_graphs_tuple, tuple(getattr(self, k) for k in _ALL_FIELDS))


def _rebuild_graphs_tuple(*fields: Any) -> GraphsTuple:
    return GraphsTuple(*fields)


def _shape(t: Optional[Tensor]) -> str:
    return "None" if t is None else str(list(t.shape))


# ----------------------------------------------------------------------------- HeteroGraphsTuple


def _edge_keyed(field: str, mapping: Mapping[Any, _V]) -> dict[EdgeType, _V]:
    if not isinstance(mapping, Mapping):
        raise _fail(field, "a mapping from edge type to tensor", _describe(mapping))
    out: dict[EdgeType, _V] = {}
    for key, value in mapping.items():
        try:
            et = EdgeType.coerce(key)
        except GraphValidationError as e:
            raise GraphValidationError(f"{field}: {e}") from None
        if et in out:
            raise _fail(field, "each edge type once", f"{et} twice")
        out[et] = value
    return out


def _node_keyed(field: str, mapping: Mapping[Any, _V]) -> dict[str, _V]:
    if not isinstance(mapping, Mapping):
        raise _fail(field, "a mapping from node type name to tensor", _describe(mapping))
    for key in mapping:
        if not isinstance(key, str):
            raise _fail(field, "str node type names", repr(key))
    return dict(mapping)


class HeteroGraphsTuple(_Frozen):
    """A batch of ``G`` heterogeneous graphs with typed nodes and typed directed edges.

    Fields (``N_t`` rows of node type ``t``, ``E_r`` rows of edge type ``r``):

    - ``nodes[t]``: ``[N_t, F_t]`` or ``None``; ``n_node[t]``: ``[G]`` int64, ``N_t = n_node[t].sum()``.
      The node types are the keys of ``n_node``; ``nodes`` may omit a type (same as ``None``).
    - ``edges[r]``: ``[E_r, F_r]`` or ``None``; ``senders[r]``, ``receivers[r]``: ``[E_r]`` int64
      rows of node types ``r.src`` and ``r.dst``; ``n_edge[r]``: ``[G]`` int64. The edge types are
      the keys of ``n_edge``; keys are :class:`EdgeType` (plain tuples are normalized).
    - ``globals``: ``[G, Fg]`` or ``None``.

    Immutable, a registered pytree node, and tensor-like (``to``, ``cpu``, ``cuda``,
    ``pin_memory``, ``detach``, ``clone``), as :class:`GraphsTuple`.
    """

    __slots__ = ("nodes", "n_node", "edges", "senders", "receivers", "n_edge", "globals", "_cache")

    nodes: Mapping[str, Optional[Tensor]]
    n_node: Mapping[str, Tensor]
    edges: Mapping[EdgeType, Optional[Tensor]]
    senders: Mapping[EdgeType, Tensor]
    receivers: Mapping[EdgeType, Tensor]
    n_edge: Mapping[EdgeType, Tensor]
    globals: Optional[Tensor]
    _cache: _Cache

    def __init__(
        self,
        nodes: Mapping[str, Optional[Tensor]],
        n_node: Mapping[str, Tensor],
        edges: Mapping[Any, Optional[Tensor]],
        senders: Mapping[Any, Tensor],
        receivers: Mapping[Any, Tensor],
        n_edge: Mapping[Any, Tensor],
        globals: Optional[Tensor] = None,  # noqa: A002 (graph_nets' field name)
        *,
        _cache: Optional[_Cache] = None,
    ) -> None:
        self._set("nodes", _node_keyed("nodes", nodes))
        self._set("n_node", _node_keyed("n_node", n_node))
        for name, value in (("edges", edges), ("senders", senders), ("receivers", receivers), ("n_edge", n_edge)):
            self._set(name, _edge_keyed(name, value))
        self._set("globals", globals)
        self._set("_cache", {} if _cache is None else _cache)
        self._check()

    def _sizes(self) -> tuple[dict[str, int], dict[EdgeType, int]]:
        """Rows per node type and per edge type: from the shapes while tracing, else one host sync."""
        if is_tracing(next(iter(self.n_node.values()))):
            num_nodes = {
                t: (x.shape[0] if (x := self.nodes.get(t)) is not None else int(c.sum()))
                for t, c in self.n_node.items()
            }
            return num_nodes, {et: self.senders[et].shape[0] for et in self.n_edge}
        keyed: dict[str, Tensor] = {f"n_node[{t!r}]": c for t, c in self.n_node.items()}
        keyed.update({f"n_edge[{et}]": c for et, c in self.n_edge.items()})
        totals = _counts_summary(keyed)
        return ({t: totals[f"n_node[{t!r}]"] for t in self.n_node}, {et: totals[f"n_edge[{et}]"] for et in self.n_edge})

    def _check(self) -> None:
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
        for name in ("edges", "senders", "receivers"):
            extra = set(getattr(self, name)) - set(self.n_edge)
            if extra:
                raise _fail(
                    name,
                    f"edge types among {sorted(map(str, self.n_edge))} (the keys of n_edge)",
                    sorted(map(str, extra)),
                )
        for et, counts in self.n_edge.items():
            for side in (et.src, et.dst):
                if side not in self.n_node:
                    raise _fail(f"n_edge[{et}]", f"node types among {sorted(self.n_node)}", repr(side))
            _check_index(f"n_edge[{et}]", counts)
            if counts.shape[0] != num_graphs:
                raise _fail(f"n_edge[{et}]", f"length {num_graphs} (the number of graphs)", counts.shape[0])
            for name in ("senders", "receivers"):
                idx = getattr(self, name).get(et)
                if idx is None:
                    raise _fail(f"{name}[{et}]", "an index tensor for every edge type in n_edge", "nothing")
                _check_index(f"{name}[{et}]", idx)
        for t in self.n_node:
            _check_features(f"nodes[{t!r}]", self.nodes.get(t), None)
        for et in self.n_edge:
            _check_features(f"edges[{et}]", self.edges.get(et), None)
        _check_features("globals", self.globals, None)
        cache = self._cache
        if "num_nodes" not in cache:
            cache["num_nodes"], cache["num_edges"] = self._sizes()
        for t, rows in cache["num_nodes"].items():
            _check_features(f"nodes[{t!r}]", self.nodes.get(t), rows)
        for et, rows in cache["num_edges"].items():
            for name in ("senders", "receivers"):
                idx = getattr(self, name)[et]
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
        return self.cached(
            ("node_graph", node_type), lambda: _segment_ids(self.n_node[node_type], self._cache["num_nodes"][node_type])
        )

    def edge_graph_index(self, edge_type: EdgeTypeLike) -> Tensor:
        """``[E_r]`` int64: the graph each edge of ``edge_type`` belongs to."""
        et = EdgeType.coerce(edge_type)
        return self.cached(("edge_graph", et), lambda: _segment_ids(self.n_edge[et], self._cache["num_edges"][et]))

    def cached(self, key: Any, compute: Callable[[], _T]) -> _T:
        """A value derived from the structure only, computed once (see :meth:`GraphsTuple.cached`)."""
        if key not in self._cache:
            self._cache[key] = compute()
        value: _T = self._cache[key]
        return value

    def peek_cached(self, key: Any, default: Any = None) -> Any:
        """The cached value of ``key``, or ``default`` without computing anything.

        See :meth:`GraphsTuple.peek_cached`.
        """
        return self._cache.get(key, default)

    # ---- functional updates
    def replace(self, **fields: Any) -> HeteroGraphsTuple:
        """A copy with the given fields replaced. Mappings are replaced whole.

        The copy keeps the structure cache unless a structure field is given with another tensor object
        for some type (see :meth:`GraphsTuple.replace`).
        """
        unknown = set(fields) - set(_HETERO_FIELDS)
        if unknown:
            raise GraphValidationError(
                f"replace: unknown field(s) {sorted(unknown)}; fields are {list(_HETERO_FIELDS)}"
            )
        same_structure = all(k not in fields or _same_objects(fields[k], getattr(self, k)) for k in _STRUCTURE_FIELDS)
        values = {k: fields[k] if k in fields else getattr(self, k) for k in _HETERO_FIELDS}
        return HeteroGraphsTuple(**values, _cache=self._cache if same_structure else None)

    def map(self, fn: Callable[[Tensor], Tensor], fields: Iterable[str] = FEATURE_FIELDS) -> HeteroGraphsTuple:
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

    def _map_all(
        self, feature: Callable[[Tensor], Tensor], index: Callable[[Tensor], Tensor], cache: Optional[_Cache]
    ) -> HeteroGraphsTuple:
        def opt(t: Optional[Tensor]) -> Optional[Tensor]:
            return None if t is None else feature(t)

        return HeteroGraphsTuple(
            nodes={k: opt(v) for k, v in self.nodes.items()},
            n_node={k: index(v) for k, v in self.n_node.items()},
            edges={k: opt(v) for k, v in self.edges.items()},
            senders={k: index(v) for k, v in self.senders.items()},
            receivers={k: index(v) for k, v in self.receivers.items()},
            n_edge={k: index(v) for k, v in self.n_edge.items()},
            globals=opt(self.globals),
            _cache=cache,
        )

    def to(self, *args: Any, **kwargs: Any) -> HeteroGraphsTuple:
        """Move to a device and/or cast the feature fields (index fields stay int64); see :meth:`GraphsTuple.to`."""
        device, dtype, non_blocking = _parse_to(*args, **kwargs)
        return self._map_all(
            lambda t: t.to(device=device, dtype=dtype, non_blocking=non_blocking),
            lambda t: _index_to(t, device, non_blocking),
            _sizes_only(self._cache),
        )

    def cpu(self) -> HeteroGraphsTuple:
        """The graph with every field on the CPU."""
        return self.to("cpu")

    def cuda(self, device: Any = None, non_blocking: bool = False) -> HeteroGraphsTuple:
        """The graph with every field on a CUDA device (default: the current one)."""
        if device is None:
            device = "cuda"
        elif isinstance(device, int):
            device = torch.device("cuda", device)
        return self.to(device, non_blocking=non_blocking)

    def pin_memory(self) -> HeteroGraphsTuple:
        """Every field in pinned (page-locked) host memory, for fast ``non_blocking`` copies to a GPU."""
        return self._map_all(Tensor.pin_memory, Tensor.pin_memory, _sizes_only(self._cache))

    def detach(self) -> HeteroGraphsTuple:
        """Features detached from the autograd graph (shares storage)."""
        return self.map(Tensor.detach)

    def clone(self) -> HeteroGraphsTuple:
        """A copy with every field cloned (new storage)."""
        return self._map_all(Tensor.clone, Tensor.clone, _sizes_only(self._cache))

    def validate(self) -> HeteroGraphsTuple:
        """Full checks: index ranges, edges inside their graph, finite features."""
        for et in self.edge_types:
            _check_edge_indices(
                f"[{et}] ",
                self.senders[et],
                self.receivers[et],
                self.n_edge[et],
                self.n_node[et.src],
                self.n_node[et.dst],
            )
            _check_finite(f"edges[{et}]", self.edges.get(et))
        for t in self.node_types:
            _check_finite(f"nodes[{t!r}]", self.nodes.get(t))
        _check_finite("globals", self.globals)
        return self

    def __repr__(self) -> str:
        nodes = ", ".join(f"{t}: {_shape(self.nodes.get(t))}" for t in self.node_types)
        edges = ", ".join(f"{et}: {_shape(self.edges.get(et))}" for et in self.edge_types)
        return (
            f"HeteroGraphsTuple(num_graphs={self.num_graphs}, nodes={{{nodes}}}, "
            f"edges={{{edges}}}, globals={_shape(self.globals)})"
        )

    def __reduce__(self) -> Any:  # pickling: fields only, no cache
        return (_rebuild_hetero, tuple(getattr(self, k) for k in _HETERO_FIELDS))


def _rebuild_hetero(*fields: Any) -> HeteroGraphsTuple:
    return HeteroGraphsTuple(*fields)


#: Either container: what batching, slicing, ``Stack`` and the testing kit accept.
AnyGraph = Union[GraphsTuple, HeteroGraphsTuple]


# ----------------------------------------------------------------------------- pytrees
#
# Both containers are pytree nodes: their tensor fields are the leaves (``None`` fields are empty
# subtrees), the structure is the context. So `torch.utils._pytree.tree_map` maps every tensor,
# and `torch.compile` / `torch.export` take containers as inputs and return them as outputs.
# The cache of derived indices is not part of the tree: it is rebuilt (cheaply) on unflatten.


def _flatten_graphs_tuple(graph: GraphsTuple) -> tuple[list[Any], Optional[int]]:
    # The context is the node count when no node features carry it in their shape, else None
    # (so that graphs of different sizes share one tree structure).
    return [getattr(graph, k) for k in _ALL_FIELDS], (graph.num_nodes if graph.nodes is None else None)


def _flatten_graphs_tuple_with_keys(graph: GraphsTuple) -> tuple[list[tuple[Any, Any]], Optional[int]]:
    values, context = _flatten_graphs_tuple(graph)
    return [(_pytree.GetAttrKey(k), v) for k, v in zip(_ALL_FIELDS, values)], context


def _unflatten_graphs_tuple(values: Iterable[Any], context: Optional[int]) -> GraphsTuple:
    # Eagerly the full checks run. While torch.export traces (fake tensors), the sizes come from the
    # shapes and the context: no host sync.
    fields = dict(zip(_ALL_FIELDS, values))
    senders, nodes = fields["senders"], fields["nodes"]
    if not isinstance(senders, Tensor) or not is_tracing(senders):
        return GraphsTuple(**fields)
    num_nodes = nodes.shape[0] if nodes is not None else context
    cache = None if num_nodes is None else {"num_nodes": num_nodes, "num_edges": senders.shape[0]}
    return GraphsTuple(**fields, _cache=cache)


# Hetero context: (node types, node types with a `nodes` entry, edge types as (src, dst, rel)
# tuples, edge types with an `edges` entry, (type, rows) of the node types without features);
# the leaves follow that order.
_HeteroContext = tuple[Any, ...]


def _hetero_leaves(graph: HeteroGraphsTuple) -> tuple[list[tuple[str, Any]], _HeteroContext]:
    node_types, edge_types = tuple(graph.n_node), tuple(graph.n_edge)
    featured_nodes = tuple(t for t in node_types if t in graph.nodes)
    featured_edges = tuple(et for et in edge_types if et in graph.edges)
    leaves: list[tuple[str, Any]] = []
    # Key labels without quotes: torch.export writes them into generated guard code.
    leaves += [(f"nodes[{t}]", graph.nodes[t]) for t in featured_nodes]
    leaves += [(f"n_node[{t}]", graph.n_node[t]) for t in node_types]
    leaves += [(f"edges[{et}]", graph.edges[et]) for et in featured_edges]
    for name in ("senders", "receivers", "n_edge"):
        leaves += [(f"{name}[{et}]", getattr(graph, name)[et]) for et in edge_types]
    leaves.append(("globals", graph.globals))
    rows_without_features = tuple((t, graph.num_nodes[t]) for t in node_types if graph.nodes.get(t) is None)
    context = (
        node_types,
        featured_nodes,
        tuple(map(tuple, edge_types)),
        tuple(map(tuple, featured_edges)),
        rows_without_features,
    )
    return leaves, context


def _flatten_hetero(graph: HeteroGraphsTuple) -> tuple[list[Any], _HeteroContext]:
    leaves, context = _hetero_leaves(graph)
    return [v for _, v in leaves], context


def _flatten_hetero_with_keys(graph: HeteroGraphsTuple) -> tuple[list[tuple[Any, Any]], _HeteroContext]:
    leaves, context = _hetero_leaves(graph)
    return [(_pytree.MappingKey(k), v) for k, v in leaves], context


def _unflatten_hetero(values: Iterable[Any], context: _HeteroContext) -> HeteroGraphsTuple:
    node_types, featured_nodes, edge_types_raw, featured_raw, rows_without_features = context
    edge_types = [EdgeType(*et) for et in edge_types_raw]
    featured_edges = [EdgeType(*et) for et in featured_raw]
    it = iter(values)
    nodes = {t: next(it) for t in featured_nodes}
    n_node = {t: next(it) for t in node_types}
    edges = {et: next(it) for et in featured_edges}
    senders = {et: next(it) for et in edge_types}
    receivers = {et: next(it) for et in edge_types}
    n_edge = {et: next(it) for et in edge_types}
    globals_ = next(it)
    # Sizes from the shapes and the context while tracing, no host sync (see _unflatten_graphs_tuple).
    cache: Optional[_Cache] = None
    first = next(iter(n_node.values()), None)
    if isinstance(first, Tensor) and is_tracing(first):
        num_nodes = dict(rows_without_features)
        num_nodes.update({t: v.shape[0] for t, v in nodes.items() if v is not None})
        cache = {
            "num_nodes": {t: num_nodes[t] for t in node_types},
            "num_edges": {et: senders[et].shape[0] for et in edge_types},
        }
    return HeteroGraphsTuple(
        nodes=nodes,
        n_node=n_node,
        edges=edges,
        senders=senders,
        receivers=receivers,
        n_edge=n_edge,
        globals=globals_,
        _cache=cache,
    )


def _hetero_context_to_json(context: _HeteroContext) -> str:
    return json.dumps(
        [list(map(list, part)) if part and isinstance(part[0], tuple) else list(part) for part in context]
    )


def _hetero_context_from_json(text: str) -> _HeteroContext:
    node_types, featured_nodes, edge_types, featured_edges, rows = json.loads(text)
    return (
        tuple(node_types),
        tuple(featured_nodes),
        tuple(tuple(et) for et in edge_types),
        tuple(tuple(et) for et in featured_edges),
        tuple((t, n) for t, n in rows),
    )


_pytree.register_pytree_node(
    GraphsTuple,
    _flatten_graphs_tuple,
    _unflatten_graphs_tuple,
    serialized_type_name="graphblocks.GraphsTuple",
    flatten_with_keys_fn=_flatten_graphs_tuple_with_keys,
)
_pytree.register_pytree_node(
    HeteroGraphsTuple,
    _flatten_hetero,
    _unflatten_hetero,
    serialized_type_name="graphblocks.HeteroGraphsTuple",
    flatten_with_keys_fn=_flatten_hetero_with_keys,
    to_dumpable_context=_hetero_context_to_json,
    from_dumpable_context=_hetero_context_from_json,
)
