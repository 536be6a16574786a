"""graphblocks: graph network blocks for PyTorch, in the style of DeepMind's graph_nets.

Containers (:class:`GraphsTuple`, :class:`HeteroGraphsTuple`), segment aggregation, composable
edge/node/global blocks, ``GraphNetwork``, ``GraphIndependent``, ``Stack`` and their
heterogeneous versions. The testing kit lives in :mod:`graphblocks.testing`.
"""

# speed: regular-layout fast paths
from .aggregation import (
    AGGREGATION_BACKENDS,
    REDUCERS,
    AggregationError,
    Reducer,
    ReducerLike,
    SegmentReduceFn,
    aggregate,
    aggregate_repeated,
    aggregation_backend,
    check_reducer,
    get_aggregation_backend,
    scatter_available,
    segment_counts,
    set_aggregation_backend,
)

# attention and segment utilities
from .attention import GAT, AttentionBlock, AttentionReducer, HeteroAttentionBlock, SelfAttention
from .blocks import (
    EdgeBlock,
    GlobalBlock,
    Model,
    NodeBlock,
    broadcast_globals_to_edges,
    broadcast_globals_to_nodes,
    broadcast_receiver_nodes_to_edges,
    broadcast_sender_nodes_to_edges,
    edges_to_globals,
    nodes_to_globals,
    received_edges_to_nodes,
    sent_edges_to_nodes,
)

# linear-message hops (GraphConv)
from .conv import GraphConv, complete_graph_size
from .errors import InputError
from .graphs import AnyGraph, EdgeType, GraphsTuple, GraphValidationError, HeteroGraphsTuple, edge_type_key
from .hetero import (
    TYPE_COMBINES,
    HeteroEdgeBlock,
    HeteroGlobalBlock,
    HeteroGraphIndependent,
    HeteroGraphNetwork,
    HeteroNodeBlock,
    add_reversed_edges,
    from_homogeneous,
)

# interop (torch_geometric and networkx are imported inside the functions) and container utilities
from .interop import from_networkx, from_pyg, to_networkx, to_pyg
from .layout import BlockLayout, block_layout, fast_paths, fast_paths_enabled, repeat_count, set_fast_paths
from .mlp import MLP, BlockIndex, ConcatLinear, Part, RepeatIndex, concat_parts

# standard modules and encode-process-decode
from .models import CommNet, DeepSets, EncodeProcessDecode, InteractionNetwork, RelationNetwork, concat_features
from .modules import GraphIndependent, GraphNetwork, Stack, residual_add
from .segment_ops import segment_normalize, segment_softmax, segment_std, segment_variance
from .utils import (
    Padded,
    batch,
    feature_fields,
    from_data_dicts,
    fully_connect,
    get_graph,
    pad,
    replace_features,
    segment_rows,
    set_zero_edge_features,
    set_zero_global_features,
    set_zero_node_features,
    to_data_dicts,
    unbatch,
    unpad,
)

__version__ = "0.1.0"

__all__ = [
    # containers
    "AnyGraph",
    "EdgeType",
    "edge_type_key",
    "GraphValidationError",
    "InputError",
    "GraphsTuple",
    "HeteroGraphsTuple",
    # batching, slicing, padding and feature fields
    "Padded",
    "batch",
    "feature_fields",
    "from_data_dicts",
    "get_graph",
    "pad",
    "replace_features",
    "segment_rows",
    "to_data_dicts",
    "unbatch",
    "unpad",
    # aggregation
    "AGGREGATION_BACKENDS",
    "AggregationError",
    "REDUCERS",
    "Reducer",
    "ReducerLike",
    "SegmentReduceFn",
    "aggregate",
    "aggregation_backend",
    "check_reducer",
    "get_aggregation_backend",
    "scatter_available",
    "segment_counts",
    "set_aggregation_backend",
    # broadcasts and aggregations on graphs
    "broadcast_globals_to_edges",
    "broadcast_globals_to_nodes",
    "broadcast_receiver_nodes_to_edges",
    "broadcast_sender_nodes_to_edges",
    "edges_to_globals",
    "nodes_to_globals",
    "received_edges_to_nodes",
    "sent_edges_to_nodes",
    # blocks and modules
    "ConcatLinear",
    "EdgeBlock",
    "GlobalBlock",
    "GraphIndependent",
    "GraphNetwork",
    "MLP",
    "Model",
    "NodeBlock",
    "Part",
    "Stack",
    "concat_parts",
    "residual_add",
    # heterogeneous
    "TYPE_COMBINES",
    "HeteroEdgeBlock",
    "HeteroGlobalBlock",
    "HeteroGraphIndependent",
    "HeteroGraphNetwork",
    "HeteroNodeBlock",
    "add_reversed_edges",
    "from_homogeneous",
    # attention and segment utilities
    "AttentionBlock",
    "AttentionReducer",
    "GAT",
    "HeteroAttentionBlock",
    "SelfAttention",
    "segment_normalize",
    "segment_softmax",
    "segment_std",
    "segment_variance",
    # standard modules and encode-process-decode
    "CommNet",
    "DeepSets",
    "GraphConv",
    "complete_graph_size",
    "EncodeProcessDecode",
    "InteractionNetwork",
    "RelationNetwork",
    "concat_features",
    # interop and container utilities
    "from_networkx",
    "from_pyg",
    "fully_connect",
    "set_zero_edge_features",
    "set_zero_global_features",
    "set_zero_node_features",
    "to_networkx",
    "to_pyg",
    # speed: regular-layout fast paths
    "RepeatIndex",
    "BlockIndex",
    "BlockLayout",
    "block_layout",
    "aggregate_repeated",
    "fast_paths",
    "fast_paths_enabled",
    "repeat_count",
    "set_fast_paths",
]
