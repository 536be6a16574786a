"""``MLP`` and ``ConcatLinear``: models that take block inputs without materializing the concat.

A block (edge, node or global update) feeds its model the concatenation of several parts, for
example ``[edges, receiver nodes, sender nodes, globals]`` for an edge update. A linear layer on
a concatenation equals the sum of one linear map per part, so a part that lives on fewer rows
(nodes: ``N`` rows, gathered to ``E`` edge rows) can be projected on its own rows first and only
then gathered. Blocks call ``model.forward_parts(parts)`` when the model has it (``MLP`` and
``ConcatLinear`` do), else ``model(torch.cat(gathered_parts, -1))``: any ``nn.Module`` works.

A *part* is a pair ``(values [R_k, F_k], index [rows] or None)``: the model input rows are
``values[index]`` (or ``values`` itself when ``index`` is ``None``), concatenated along features
in the order of ``parts``.

On a regular layout (see :mod:`graphblocks.layout`) the blocks give the index as a
:class:`RepeatIndex` ``(index, times)``: row ``i`` of ``values`` repeated ``times`` times in order.
Only models whose ``accepts_repeat_index`` attribute is true (``MLP``, ``ConcatLinear``) receive it;
it is added as a broadcast, never gathered. Every other model gets the plain ``index`` tensor.

On a block layout (a batch of identical graphs) the receiver and sender node parts come as a
:class:`BlockIndex` ``(index, local, size, times)``: the values are ``G`` groups of ``size`` rows
and output row ``j`` of group ``g`` reads ``values[g * size + local[j]]``. ``ConcatLinear``
projects such parts on their own rows, stacks them per graph and multiplies by one ``[m, K]``
one-hot matrix (``K`` the stacked rows per graph; up to :data:`ONE_HOT_MAX_COLUMNS`), so all the
gathers are one batched matmul, and so is their backward pass (a scatter-add otherwise). Only
models whose ``accepts_block_index`` attribute is true receive it; others get the plain index.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple, Optional, Sequence, Union, cast

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.nn.modules import module as _module
from torch.nn.modules.lazy import LazyModuleMixin
from torch.nn.parameter import UninitializedParameter

from .errors import InputError

__all__ = [
    "BlockIndex",
    "ConcatLinear",
    "MLP",
    "ONE_HOT_MAX_COLUMNS",
    "Part",
    "RepeatIndex",
    "concat_parts",
    "gather_part",
]


class RepeatIndex(NamedTuple):
    """A part index that repeats each row of the part's values ``times`` times, in order.

    ``index [rows]`` is the same index as a tensor, ``arange(R).repeat_interleave(times)``, for
    models that gather explicitly; ``rows = R * times``.
    """

    index: Tensor  # type: ignore[assignment]  # the field shadows tuple.index (a method); it is public API
    times: int


class BlockIndex(NamedTuple):
    """A part index within equal groups: row ``j`` of group ``g`` is ``values[g * size + local[j]]``.

    ``values [G * size, F]`` holds ``G`` groups (graphs) of ``size`` rows (nodes); ``local [m]``
    int64 in ``[0, size)`` is the same in every group; the part has ``G * m`` rows. ``index``
    ``[G * m]`` is the same index as a global tensor, for models that gather explicitly; ``times``
    is set where that index is also a :class:`RepeatIndex` (``local = arange(size).repeat_interleave(times)``).
    """

    index: Tensor  # type: ignore[assignment]  # the field shadows tuple.index (a method); it is public API
    local: Tensor
    size: int
    times: Optional[int] = None


Part = tuple[Tensor, Union[Tensor, RepeatIndex, BlockIndex, None]]

#: ``ConcatLinear`` gathers its :class:`BlockIndex` parts by one one-hot matmul when their group
#: sizes add up to at most this many columns (its cost grows with them; 64: receivers and senders
#: of graphs up to 32 nodes), else as plain or repeated indices.
ONE_HOT_MAX_COLUMNS = 64

_ACTIVATIONS: dict[str, Callable[[], nn.Module]] = {
    "relu": nn.ReLU,
    "tanh": nn.Tanh,
    "elu": nn.ELU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
    "identity": nn.Identity,
}


class ModelInputError(InputError):
    """A model received inputs of the wrong total width."""


def gather_part(part: Part) -> Tensor:
    """The rows of one part: ``values[index]``, or ``values`` when ``index`` is ``None``."""
    values, index = part
    if index is None:
        return values
    if isinstance(index, RepeatIndex):
        return repeat_rows(values, index.times)
    if isinstance(index, BlockIndex):
        return repeat_rows(values, index.times) if index.times is not None else values.index_select(0, index.index)
    return values.index_select(0, index)


def repeat_rows(values: Tensor, times: int) -> Tensor:
    """``[R * times, F]``: every row of ``values [R, F]`` ``times`` times in a row (backward: a sum)."""
    rows, width = values.shape
    return values.unsqueeze(1).expand(rows, times, width).reshape(rows * times, width)


def concat_parts(parts: Sequence[Part]) -> Tensor:
    """``[rows, sum F_k]``: the gathered parts concatenated in order (the plain model input)."""
    gathered = [gather_part(p) for p in parts]
    return gathered[0] if len(gathered) == 1 else torch.cat(gathered, dim=-1)


def has_forward_hooks(module: nn.Module) -> bool:
    """Whether a user's forward (pre-)hook is registered on ``module``, any of its submodules, or globally.

    The pre-hook by which a lazy layer materializes its parameters does not count: the parts path
    materializes them too, so a lazy model takes the same path on its first call as later.
    """
    if _module._global_forward_hooks or _module._global_forward_pre_hooks:
        return True
    return any(
        m._forward_hooks or any(not _is_lazy_init_hook(h) for h in m._forward_pre_hooks.values())
        for m in module.modules()
    )


def _is_lazy_init_hook(hook: Callable[..., Any]) -> bool:
    return getattr(hook, "__func__", None) is LazyModuleMixin._infer_parameters


def call_model(model: Callable[[Tensor], Tensor], parts: Sequence[Part]) -> Tensor:
    """Run ``model`` on ``parts``: ``forward_parts`` where the model has it, else on the concat.

    A model with forward hooks is called on the concat (``model(x)``), so that its hooks run: the parts
    path would bypass ``nn.Module.__call__``.
    """
    forward_parts = getattr(model, "forward_parts", None)
    if forward_parts is None or (isinstance(model, nn.Module) and has_forward_hooks(model)):
        out: Tensor = model(concat_parts(parts))
        return out
    # A forward_parts written against the plain protocol gets tensor indices only.
    repeat = getattr(model, "accepts_repeat_index", False)
    block = getattr(model, "accepts_block_index", False)
    parts = [(v, _plain_index(i, repeat, block)) for v, i in parts]
    return cast(Tensor, forward_parts(parts))


def _plain_index(
    index: Union[Tensor, RepeatIndex, BlockIndex, None], repeat: bool, block: bool
) -> Union[Tensor, RepeatIndex, BlockIndex, None]:
    """``index`` as the kinds a model accepts: a :class:`BlockIndex` falls back to a :class:`RepeatIndex`
    (where it is one) or a tensor, a :class:`RepeatIndex` to a tensor."""
    if isinstance(index, BlockIndex) and not block:
        index = RepeatIndex(index.index, index.times) if index.times is not None else index.index
    if isinstance(index, RepeatIndex) and not repeat:
        index = index.index
    return index


class ConcatLinear(nn.Linear):
    """``nn.Linear`` that can also take its input as parts (see the module docstring).

    ``forward(x [rows, in_features]) -> [rows, out_features]``;
    ``forward_parts(parts) -> [rows, out_features]`` equals ``forward(concat_parts(parts))`` up to
    float rounding, projecting each part on whichever is fewer, its own rows or the output rows.
    """

    #: ``forward_parts`` takes :class:`RepeatIndex` and :class:`BlockIndex` parts (see the module docstring).
    accepts_repeat_index = True
    accepts_block_index = True

    def forward_parts(self, parts: Sequence[Part]) -> Tensor:
        width = sum(values.shape[-1] for values, _ in parts)
        expected = self.weight.shape[1]
        if width != expected:
            raise ModelInputError(
                f"inputs: expected a total width of {expected} features, got {width} "
                f"(parts of widths {[v.shape[-1] for v, _ in parts]})"
            )
        if len(parts) == 0:
            raise ModelInputError("parts: expected at least one input part, got none")
        # Three kinds of term, each part giving one:
        # - gathered: projected on its own rows then gathered (or gathered, then projected, where
        #   the index is shorter): a fresh [rows, out] that the output is accumulated into;
        # - plain (index None): already on the output rows, added by an in-place addmm (no temporary);
        # - repeated: [R, out], broadcast over `times` at the end;
        # - block: [G * size, out], gathered with the other block parts by one one-hot matmul
        #   (a gathered term); where they have too many rows per group, as the index they are
        #   besides (a repeated or a gathered term).
        # The bias goes into the first projection made: every term reaches every output row once.
        if sum(i.size for _, i in parts if isinstance(i, BlockIndex)) > ONE_HOT_MAX_COLUMNS:
            parts = [(v, _plain_index(i, True, False)) for v, i in parts]
        bias: Optional[Tensor] = self.bias
        gathered: list[Tensor] = []
        plain: list[tuple[Tensor, Tensor]] = []
        repeated: list[tuple[Tensor, int]] = []
        projected_blocks: list[tuple[Tensor, BlockIndex]] = []
        offset = 0
        for values, index in parts:
            w = values.shape[-1]
            weight = self.weight[:, offset : offset + w]
            offset += w
            if index is None:
                plain.append((values, weight))
                continue
            if isinstance(index, BlockIndex):
                projected_blocks.append((F.linear(values, weight, bias), index))
            elif isinstance(index, RepeatIndex):
                repeated.append((F.linear(values, weight, bias), index.times))
            elif index.shape[0] < values.shape[0]:
                gathered.append(F.linear(values.index_select(0, index), weight, bias))
            else:
                gathered.append(F.linear(values, weight, bias).index_select(0, index))
            bias = None
        if projected_blocks:
            # Plain parts go into the same buffer; the other terms are added by _sum_terms.
            gathered.insert(0, _gather_blocks(projected_blocks, plain))
            plain = []
        return _sum_terms(gathered, plain, repeated, bias)


def _gather_blocks(projected: list[tuple[Tensor, BlockIndex]], plain: list[tuple[Tensor, Tensor]]) -> Tensor:
    """``[G * m, out]``: the sum of the gathered block terms and of the plain parts' projections.

    The block projections ``[G * size_k, out]`` are stacked per group to ``[G, K, out]`` and
    multiplied by the ``[m, K]`` matrix whose row ``j`` has a one in column ``offset_k + local_k[j]``
    of each part ``k``: the forward gathers and sums, the backward (``one_hot^T @ grad``) reduces the
    gradient onto the ``G * K`` rows without a scatter.
    """
    first = projected[0][0]
    out = first.shape[-1]
    groups = [term.view(-1, index.size, out) for term, index in projected]
    stacked = groups[0] if len(groups) == 1 else torch.cat(groups, dim=1)
    columns = [
        index.local.unsqueeze(1) == torch.arange(index.size, device=index.local.device) for _, index in projected
    ]
    one_hot = (columns[0] if len(columns) == 1 else torch.cat(columns, dim=1)).to(first.dtype)
    # torch's stub leaves Function.apply unannotated (it takes what forward takes)
    gathered: Tensor = _OneHotGather.apply(one_hot, stacked, *[t for pair in plain for t in pair])  # type: ignore[no-untyped-call]
    return gathered


class _OneHotGather(torch.autograd.Function):
    """``(one_hot [m, K] @ stacked [G, K, out]).view(G * m, out) + sum_k values_k @ weight_k^T``.

    One output buffer, written by a batched matmul and accumulated into by ``addmm_``: as plain
    autograd ops the in-place ``addmm_`` on the view of the matmul output would make autograd copy
    the whole output in the backward pass. The backward is three matmuls per term, all
    differentiable ops, so double backward works.
    """

    @staticmethod
    def forward(ctx: Any, one_hot: Tensor, stacked: Tensor, *plain: Tensor) -> Tensor:
        groups, _, width = stacked.shape
        rows = one_hot.shape[0]
        out = stacked.new_empty((groups * rows, width))
        torch.matmul(one_hot, stacked, out=out.view(groups, rows, width))
        for values, weight in zip(plain[::2], plain[1::2]):
            out.addmm_(values, weight.t())
        ctx.save_for_backward(one_hot, *plain)
        return out

    @staticmethod
    def backward(ctx: Any, grad: Tensor) -> tuple[Optional[Tensor], ...]:
        one_hot, *plain = ctx.saved_tensors
        rows = one_hot.shape[0]
        grad_stacked = None
        if ctx.needs_input_grad[1]:
            grad_stacked = torch.matmul(one_hot.t(), grad.view(-1, rows, grad.shape[-1]))
        grads: list[Optional[Tensor]] = []
        for k, (values, weight) in enumerate(zip(plain[::2], plain[1::2])):
            grads.append(grad.mm(weight) if ctx.needs_input_grad[2 + 2 * k] else None)
            grads.append(grad.t().mm(values) if ctx.needs_input_grad[3 + 2 * k] else None)
        return (None, grad_stacked, *grads)


def _sum_terms(
    gathered: list[Tensor],
    plain: list[tuple[Tensor, Tensor]],
    repeated: list[tuple[Tensor, int]],
    bias: Optional[Tensor],
) -> Tensor:
    """``sum(gathered) + sum(F.linear(v, w) for v, w in plain) + bias + repeated terms``, with few passes.

    The gathered terms are fresh outputs of ``index_select``/``F.linear`` that autograd does not
    save, so they are summed in place, and the plain parts are multiplied into that sum by an
    in-place ``addmm_``. The repeated terms are added by broadcasting ``[R, 1, out]`` over
    ``[R, times, out]``, out of place (an in-place add through a view would make autograd copy the
    whole output in the backward pass). ``bias`` is given where no term has it yet (all parts plain).
    """
    out: Optional[Tensor] = None
    for term in gathered:
        out = term if out is None else out.add_(term)
    for values, weight in plain:
        if out is None:
            out, bias = F.linear(values, weight, bias), None
        else:
            out = out.addmm_(values, weight.t())
    if out is None:
        first, times = repeated[0]
        out = repeat_rows(first, times)
        repeated = repeated[1:]
    for term, times in repeated:
        out = torch.add(out.view(term.shape[0], times, term.shape[1]), term.unsqueeze(1)).view(out.shape)
    return out


class LazyConcatLinear(LazyModuleMixin, ConcatLinear):
    """A :class:`ConcatLinear` whose ``in_features`` is inferred at the first call."""

    cls_to_become = ConcatLinear
    weight: UninitializedParameter
    bias: UninitializedParameter  # type: ignore[assignment]

    def __init__(
        self,
        out_features: int,
        bias: bool = True,
        device: Optional[torch.device] = None,
        dtype: Optional[torch.dtype] = None,
    ) -> None:
        super().__init__(0, 0, False)
        # torch's stub of UninitializedParameter lacks the device/dtype arguments its __new__ takes.
        self.weight = UninitializedParameter(device=device, dtype=dtype)  # type: ignore[call-arg]
        self.out_features = out_features
        if bias:
            self.bias = UninitializedParameter(device=device, dtype=dtype)  # type: ignore[call-arg]

    def reset_parameters(self) -> None:
        if not self.has_uninitialized_params() and self.in_features != 0:
            super().reset_parameters()

    def initialize_parameters(self, input: Tensor) -> None:  # noqa: A002 (torch's name)
        if self.has_uninitialized_params():
            with torch.no_grad():
                self.weight.materialize((self.out_features, input.shape[-1]))
                if self.bias is not None:
                    self.bias.materialize((self.out_features,))
                self.in_features = input.shape[-1]
                self.reset_parameters()
        else:
            # The weights came from load_state_dict: take the width from them.
            self.in_features = self.weight.shape[1]

    def forward_parts(self, parts: Sequence[Part]) -> Tensor:
        # Infer the width from the parts (a zero-row stand-in input: no concat is built), let the
        # lazy machinery turn this module into a ConcatLinear, then take the same per-part path as
        # every later call, so outputs never depend on whether this was the first call.
        width = sum(values.shape[-1] for values, _ in parts)
        first = parts[0][0]
        self._infer_parameters(self, (first.new_empty((0, width)),))
        return ConcatLinear.forward_parts(self, parts)


def _activation(activation: Union[str, Callable[[], nn.Module]]) -> nn.Module:
    if isinstance(activation, str):
        if activation not in _ACTIVATIONS:
            raise ValueError(f"activation: expected one of {sorted(_ACTIVATIONS)}, got {activation!r}")
        return _ACTIVATIONS[activation]()
    return activation()


def _check_dropout(dropout: float) -> float:
    if isinstance(dropout, bool) or not isinstance(dropout, (int, float)) or not 0.0 <= dropout < 1.0:
        raise ValueError(f"dropout: expected a float in [0, 1), got {dropout!r}")
    return float(dropout)


def _check_flag(name: str, value: bool) -> bool:
    if not isinstance(value, bool):
        raise TypeError(f"{name}: expected True or False, got {value!r}")
    return value


class MLP(nn.Module):
    """Multi-layer perceptron ``[rows, in_size] -> [rows, out_size]``.

    Each hidden layer is ``Linear -> [LayerNorm] -> activation -> [Dropout]`` (the bracketed
    parts when ``hidden_layer_norm`` / ``dropout`` are on), the last layer is ``Linear``, then
    ``[activation]`` if ``activate_final`` and ``[LayerNorm]`` if ``layer_norm``.

    Args:
        hidden_sizes: widths of the hidden layers (empty: a single linear layer).
        out_size: output width.
        in_size: input width; ``None`` infers it at the first call (a lazy module: run one
            forward pass on example data before building the optimizer).
        activation: ``"relu" | "tanh" | "elu" | "gelu" | "silu" | "identity"`` or a module class.
        activate_final: apply the activation after the last layer too.
        layer_norm: apply ``LayerNorm(out_size)`` to the output (graph_nets' demo MLPs do).
        hidden_layer_norm: apply ``LayerNorm`` to each hidden layer's pre-activation.
        dropout: drop probability in ``[0, 1)`` of an ``nn.Dropout`` after each hidden
            activation (not after the output); ``model.eval()`` turns it off.

    ``forward_parts(parts)`` takes block inputs as parts (see the module docstring), so blocks
    never build the concatenated edge input: only the first linear layer sees the parts, and
    every option acts after it, on the ``[rows, width]`` output rows.
    """

    #: ``forward_parts`` takes :class:`RepeatIndex` and :class:`BlockIndex` parts (see the module docstring).
    accepts_repeat_index = True
    accepts_block_index = True

    def __init__(
        self,
        hidden_sizes: Sequence[int],
        out_size: int,
        in_size: Optional[int] = None,
        activation: Union[str, Callable[[], nn.Module]] = "relu",
        activate_final: bool = False,
        layer_norm: bool = False,
        hidden_layer_norm: bool = False,
        dropout: float = 0.0,
    ) -> None:
        super().__init__()
        sizes = list(hidden_sizes) + [out_size]
        for s in sizes:
            if not isinstance(s, int) or s <= 0:
                raise ValueError(f"hidden_sizes/out_size: expected positive ints, got {sizes}")
        _check_flag("activate_final", activate_final)
        _check_flag("layer_norm", layer_norm)
        _check_flag("hidden_layer_norm", hidden_layer_norm)
        self.dropout = _check_dropout(dropout)
        self.in_size = in_size
        self.out_size = out_size
        self.first = LazyConcatLinear(sizes[0]) if in_size is None else ConcatLinear(in_size, sizes[0])
        rest: list[nn.Module] = []
        for a, b in zip(sizes[:-1], sizes[1:]):
            # The hidden layer of width `a` ends here: its norm, activation and dropout, then
            # the next linear layer. Options off add no module, so old state dicts still load.
            if hidden_layer_norm:
                rest.append(nn.LayerNorm(a))
            rest.append(_activation(activation))
            if self.dropout > 0:
                rest.append(nn.Dropout(self.dropout))
            rest.append(nn.Linear(a, b))
        if activate_final:
            rest.append(_activation(activation))
        if layer_norm:
            rest.append(nn.LayerNorm(out_size))
        self.rest = nn.Sequential(*rest)

    @property
    def linear_layers(self) -> list[nn.Linear]:
        """The linear layers in order (for custom initialization such as orthogonal init)."""
        return [self.first] + [m for m in self.rest if isinstance(m, nn.Linear)]

    def forward(self, x: Tensor) -> Tensor:
        out: Tensor = self.rest(self.first(x))
        return out

    def forward_parts(self, parts: Sequence[Part]) -> Tensor:
        out: Tensor = self.rest(self.first.forward_parts(parts))
        return out
