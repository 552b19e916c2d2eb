"""One flat parameter buffer per agent, and the mask of its entries that train.

Every parameter of an agent's network is a view into one flat tensor (and its gradient into
one flat gradient), so that Adam, gradient clipping and zeroing are a handful of kernels instead
of ~10 small operations per parameter tensor (that loop was 44 % of an SA minibatch). Freezing
marks entries of that buffer: they get no gradient, no share of the clipping norm, and they and
their Adam moments are put back after every step, so a frozen tensor does not move at all.
"""

from __future__ import annotations

import difflib
from collections.abc import Iterable

import torch

from seqpgm.errors import InputError

__all__ = ["FlatParameters"]


class FlatParameters:
    """The flat parameter buffer of a module, its gradient, and which entries are frozen.

    Parameters
    ----------
    net : torch.nn.Module
        Its parameters become views into :attr:`flat` (their values are kept); their
        ``.grad`` become views into :attr:`grads`.

    Attributes
    ----------
    flat : torch.nn.Parameter, shape (P,)
        The one parameter the optimiser sees.
    grads : Tensor, shape (P,)
        Its gradient; autograd accumulates into the parameters' views of it in place.
    groups : dict of str to LongTensor
        Freezable names → their indices in :attr:`flat`: every parameter by its name in
        ``net.named_parameters()``; an agent may add names for parts of one.
    trainable : BoolTensor, shape (P,)
        False at frozen entries.
    """

    def __init__(self, net: torch.nn.Module) -> None:
        self.flat, self.grads = _flatten_parameters(net)
        self.groups: dict[str, torch.Tensor] = {}
        offset = 0
        for name, parameter in net.named_parameters():
            self.groups[name] = torch.arange(offset, offset + parameter.numel())
            offset += parameter.numel()
        self.trainable = torch.ones(self.flat.numel(), dtype=torch.bool)
        self.frozen_names: list[str] = []
        self._frozen_index: torch.Tensor | None = None

    def resolve(self, names: str | Iterable[str], owner: str) -> dict[str, torch.Tensor]:
        """Indices of each name: a key of :attr:`groups` or a module prefix (``critic_body``
        covers ``critic_body.0.weight``, …); an unknown name is an InputError that lists the
        valid ones (``owner`` names the agent in the message)."""
        resolved = {}
        for name in [names] if isinstance(names, str) else list(names):
            inside = [key for key in self.groups if key.startswith(f"{name}.")]
            if name in self.groups:
                resolved[name] = self.groups[name]
            elif inside:
                resolved[name] = torch.cat([self.groups[key] for key in inside])
            else:
                modules = {key.rsplit(".", 1)[0] for key in self.groups if "." in key}
                valid = sorted(set(self.groups) | modules)
                close = difflib.get_close_matches(str(name), valid, n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise InputError(
                    f"{owner} has no parameter or module {name!r}{hint}; valid names: "
                    + ", ".join(valid)
                )
        return resolved

    def freeze(self, names: str | Iterable[str], owner: str) -> None:
        """Freeze the entries of these names (see :meth:`resolve`)."""
        for name, index in self.resolve(names, owner).items():
            self.trainable[index] = False
            if name not in self.frozen_names:
                self.frozen_names.append(name)
        self._sync()

    def unfreeze(self, names: str | Iterable[str] | None, owner: str) -> None:
        """Release these names (all when None); what stays frozen stays frozen, overlaps too."""
        if names is None:
            self.frozen_names = []
        else:
            released = self.resolve(names, owner)
            self.frozen_names = [n for n in self.frozen_names if n not in released]
        self.trainable[:] = True
        for index in self.resolve(self.frozen_names, owner).values():
            self.trainable[index] = False
        self._sync()

    def _sync(self) -> None:
        index = torch.nonzero(~self.trainable).squeeze(1)
        self._frozen_index = index if index.numel() else None

    def clip_and_step(self, optimizer: torch.optim.Optimizer, max_norm: float) -> float:
        """Clip the gradient in :attr:`grads` to global norm ``max_norm`` (as
        ``clip_grad_norm_``), take one optimiser step, and keep frozen entries and their Adam
        moments as they were; returns the norm before clipping (frozen entries excluded)."""
        frozen = self._frozen_index
        if frozen is not None:
            self.grads.index_fill_(0, frozen, 0.0)
            kept = [t.index_select(0, frozen) for t in self._optimized(optimizer)]
        norm = torch.linalg.vector_norm(self.grads)
        self.grads.mul_((max_norm / (norm + 1e-6)).clamp(max=1.0))
        optimizer.step()
        if frozen is not None:
            tensors = self._optimized(optimizer)
            for tensor in tensors[len(kept) :]:  # moments made by this first step: were zero
                tensor.index_fill_(0, frozen, 0.0)
            for tensor, values in zip(tensors, kept, strict=False):
                tensor.index_copy_(0, frozen, values)
        return float(norm)

    def _optimized(self, optimizer: torch.optim.Optimizer) -> list[torch.Tensor]:
        """The flat parameter, then its Adam moments once the first step has made them."""
        state = optimizer.state.get(self.flat, {})
        moments = [state[key] for key in ("exp_avg", "exp_avg_sq") if key in state]
        return [self.flat.data, *moments]


def _flatten_parameters(net: torch.nn.Module) -> tuple[torch.nn.Parameter, torch.Tensor]:
    """Make every parameter (and its gradient) a view into one flat buffer.

    The module's parameters stay leaves with their own shapes; autograd accumulates into the
    pre-set ``.grad`` views in place, so the flat gradient is complete after ``backward``.
    """
    params = list(net.parameters())
    total = sum(p.numel() for p in params)
    flat = torch.nn.Parameter(torch.zeros(total))
    grads = torch.zeros(total)
    flat.grad = grads
    offset = 0
    with torch.no_grad():
        for p in params:
            n = p.numel()
            flat[offset : offset + n].copy_(p.reshape(-1))
            p.data = flat.data[offset : offset + n].view_as(p)
            p.grad = grads[offset : offset + n].view_as(p)
            offset += n
    return flat, grads
