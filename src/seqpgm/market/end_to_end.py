"""The end-to-end stage of the MRF models (thesis §5.2.1, eq. 5.1, Algorithm 4's second stage).

After stage 1 (the network on the training days) and stage 2 (the sector MRF's envelope and
unary map fitted by the latent SSVM on the validation logits), the two are trained together:
the structural SVM objective of eq. 4.34,

    ½‖v‖² + C · mean_t max_ŷ [Δ(y_t, ŷ) + E_t(y_t) − E_t(ŷ)],

is minimised by sub-gradient steps (Witoonchart and Chongstitvatana, 2017) instead of the
CCCP inner loop. Every time step t of a batch is one MRF (one node per symbol present, one
clique per sector); ŷ is its loss-augmented MAP, found by the closed form of
:mod:`seqpgm.mrf.separable` for all steps at once. With d_i = vᵀ[φ_i, 1] the cost of 'up'
minus that of 'not up' of node i, the energy is Σ_i d_i y_i + Σ_c ψ(W_c), so the
sub-gradient with respect to the unary map is Σ_i (y_i − ŷ_i)[φ_i, 1] — eq. 5.1,
ψ^U(y) − ψ^U(y*) — and, through φ_i (the network's logits), reaches every weight of the
network by autograd.

The envelope stays at its stage-2 fit: on the training days the network's logits are
over-confident (the reason §5.6.1 fits stage 2 elsewhere), and an envelope fitted to them
would learn to be ignored; eq. 5.1 is the unary part. With a ``validate`` score (the run's:
MAP accuracy on the validation days) the epoch kept is the best of the epochs and of the
start, so the stage never returns a model that scores worse there than the two stages did
(``docs/deviations.md``).
"""

from __future__ import annotations

import signal
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from numpy.typing import NDArray

from seqpgm._util.interrupt import StopRequest, stop_requests
from seqpgm.errors import InputError, InterruptedRunError
from seqpgm.market.data import MarketDataset, make_panel
from seqpgm.market.mrf_head import sector_batch
from seqpgm.market.windows import _Windows
from seqpgm.mrf.envelope import LowerLinearEnvelope
from seqpgm.mrf.separable import SeparableBatch, separable_energy, separable_map

if TYPE_CHECKING:
    from torch import nn

__all__ = ["E2E_FILE", "EndToEndResult", "UnaryMap", "end_to_end", "structured_hinge"]

E2E_FILE = "e2e.pt"  # the network after the stage, in the run directory
FIT_SPLIT = "train"
_SEED_STREAM = 2  # the stage's own stream of _seed(seed, epoch, ·): stage 1 uses 0 and 1


@dataclass(frozen=True)
class UnaryMap:
    """d = weights · φ + intercept: the cost of 'up' minus the cost of 'not up' of a node."""

    weights: NDArray[np.float64]
    intercept: float

    def __call__(self, features: NDArray[np.floating]) -> NDArray[np.float64]:
        return np.asarray(features, dtype=np.float64) @ self.weights + self.intercept


@dataclass(frozen=True)
class EndToEndResult:
    """What :func:`end_to_end` returns (the network is trained in place).

    Attributes
    ----------
    unary_map : UnaryMap
        The map of the epoch kept.
    history : list of dict
        One row per epoch: ``epoch``, ``hinge`` (mean over the training steps of the epoch,
        before each step's update), ``steps``, ``seconds``, and ``score`` with ``validate``.
    seconds : float
    epoch_kept : int
        The epoch whose network and map are kept: the last one without ``validate``, else the
        best-scoring (0: the start, ties to the earlier).
    start_score : float or None
        ``validate`` of the start.
    """

    unary_map: UnaryMap
    history: list[dict[str, float]]
    seconds: float
    epoch_kept: int
    start_score: float | None = None


def _envelope_sums(
    batch: SeparableBatch, envelopes: LowerLinearEnvelope | Sequence[LowerLinearEnvelope], y
) -> NDArray[np.float64]:
    """Σ_c ψ(W_c(y_c)) of every example (the energy with all unary costs 0), shape (N,)."""
    potentials = separable_energy(np.zeros(batch.n_nodes), batch, envelopes, y)
    return np.bincount(batch.example, weights=potentials, minlength=batch.n_examples)


def structured_hinge(
    unary_diff: torch.Tensor,
    labels: NDArray[np.integer],
    batch: SeparableBatch,
    envelopes: LowerLinearEnvelope | Sequence[LowerLinearEnvelope],
) -> torch.Tensor:
    """The margin-rescaled hinge of every MRF of ``batch``, shape (N,), ≥ 0.

    max_ŷ Δ(y, ŷ) + E(y) − E(ŷ), with Δ the Hamming loss normalised by the MRF's nodes (as
    :class:`~seqpgm.mrf.separable_learning.SeparableLatentSSVM` uses it) and
    E(y) = Σ_i d_i y_i + Σ_c ψ_c(W_c(y_c)). ŷ is the exact loss-augmented MAP; the gradient
    with respect to ``unary_diff`` is y_i − ŷ_i (eq. 5.1).

    Parameters
    ----------
    unary_diff : tensor, shape (M,)
        d_i of every node, in ``batch``'s node order; may require grad.
    labels : ndarray of {0, 1}, shape (M,)
        The ground truth (1 = up).
    batch : SeparableBatch
    envelopes : LowerLinearEnvelope or sequence of them
        As for :func:`~seqpgm.mrf.separable.separable_map`; held fixed.
    """
    if unary_diff.shape != (batch.n_nodes,):
        raise InputError(
            f"unary_diff must have shape ({batch.n_nodes},), one value per node, got "
            f"{tuple(unary_diff.shape)}"
        )
    truth = batch.check_labels(labels)
    d = unary_diff.detach().cpu().numpy().astype(np.float64)
    sizes = batch.example_sizes[batch.node_example]
    # min_ŷ E(ŷ) − Δ(y, ŷ): a wrong label of a node costs 1/n_example less
    predicted = separable_map(d - (1.0 - 2.0 * truth) / sizes, batch, envelopes).labels
    hamming = np.bincount(batch.node_example, weights=(predicted != truth) / sizes)
    constant = hamming + _envelope_sums(batch, envelopes, truth)
    constant -= _envelope_sums(batch, envelopes, predicted)
    difference = torch.from_numpy((truth - predicted).astype(np.float64))
    example = torch.from_numpy(batch.node_example.copy())  # the batch's arrays are read-only
    unary_gap = torch.zeros(batch.n_examples, dtype=unary_diff.dtype).index_add(
        0, example, unary_diff * difference.to(unary_diff.dtype)
    )
    return torch.from_numpy(constant).to(unary_diff.dtype) + unary_gap


@dataclass(frozen=True)
class _Steps:
    """The training split as (step, symbol) panels: what one batch of MRFs needs."""

    sample: NDArray[np.int64]  # (T, S), −1 where absent
    label_up: NDArray[np.int8]  # per sample of the dataset
    steps_per_batch: int


def _steps(dataset: MarketDataset, nodes_per_batch: int) -> _Steps:
    panel = make_panel(dataset, FIT_SPLIT)
    present = panel.mask.sum(axis=1)
    if present.size == 0:
        raise InputError("the training split holds no samples for the end-to-end stage")
    per_batch = max(1, round(nodes_per_batch / float(present.mean())))
    return _Steps(panel.sample, dataset.binary, per_batch)


def _stop_error(stop: StopRequest, epoch: int) -> InterruptedRunError:
    name = signal.Signals(stop.signal_number).name  # type: ignore[arg-type]
    return InterruptedRunError(
        f"interrupted ({name}) in epoch {epoch + 1} of the end-to-end stage; stage 1's "
        "checkpoint is kept, and a resume fits stage 2 and runs this stage again from it",
        int(stop.signal_number),  # type: ignore[arg-type]
    )


def end_to_end(
    model: nn.Module,
    unary_map: UnaryMap,
    envelopes: LowerLinearEnvelope | Sequence[LowerLinearEnvelope],
    dataset: MarketDataset,
    sector_codes: NDArray[np.int64],
    index_weights: NDArray[np.float64],
    *,
    epochs: int,
    lr: float,
    C: float,
    grad_clip: float,
    batch_size: int,
    seed: int,
    per_sector_envelopes: bool = False,
    validate: Callable[[nn.Module, UnaryMap], float] | None = None,
    echo: Callable[[str], None] = print,
) -> EndToEndResult:
    """Train ``model`` and the unary map together by sub-gradient steps of eq. 4.34 / 5.1.

    Parameters
    ----------
    model : nn.Module
        The stage-1 network (its logits are the unary features); trained in place.
    unary_map : UnaryMap
        Stage 2's map, the start.
    envelopes : LowerLinearEnvelope or list of them
        Stage 2's envelope(s), held fixed.
    dataset : MarketDataset
        Its training days are the MRFs (one per time step).
    sector_codes, index_weights : ndarray, shape (S,)
        The clique of every symbol and its index weight, as stage 2 used them.
    epochs : int
        Passes over the training steps (0 returns the map unchanged).
    lr : float
        Adam's step size for the network and the map.
    C : float
        The slack weight of eq. 4.34: the loss is mean hinge + ‖v‖² / (2C).
    grad_clip : float
        Gradient-norm clip of every step.
    batch_size : int
        Nodes per step, about: whole time steps are batched, never split.
    seed : int
        Seeds the order of the steps and the dropout masks of every epoch.
    per_sector_envelopes : bool
        One envelope per sector (``envelopes`` is then indexed by sector code).
    validate : callable, optional
        ``validate(model, unary_map)`` → a score, higher is better, of the model in evaluation
        mode on days the stage does not train on; the best epoch (or the start) is kept.
    echo : callable

    Returns
    -------
    EndToEndResult

    Raises
    ------
    InterruptedRunError
        On SIGINT / SIGTERM, between two steps.
    """
    from seqpgm.market.training import _seed

    started = time.perf_counter()
    steps = _steps(dataset, batch_size)
    windows = _Windows(dataset, dataset.label3)
    weights = torch.nn.Parameter(torch.from_numpy(unary_map.weights.astype(np.float64)))
    intercept = torch.nn.Parameter(torch.tensor(float(unary_map.intercept), dtype=torch.float64))
    parameters = [*model.parameters(), weights, intercept]
    optimizer = torch.optim.Adam(parameters, lr=lr)
    history: list[dict[str, float]] = []
    n_steps = steps.sample.shape[0]
    kept, best, start_score = 0, None, None
    if validate is not None:
        model.eval()
        best = start_score = validate(model, unary_map)
        saved = _snapshot(model, weights, intercept)
    with torch.random.fork_rng(devices=[]), stop_requests() as stop:
        for epoch in range(epochs):
            began = time.perf_counter()
            generator = torch.Generator().manual_seed(_seed(seed, epoch, _SEED_STREAM))
            torch.manual_seed(_seed(seed, epoch, _SEED_STREAM + 1))  # dropout masks
            order = torch.randperm(n_steps, generator=generator).numpy()
            model.train()
            total, counted = 0.0, 0
            for start in range(0, n_steps, steps.steps_per_batch):
                if stop.signal_number is not None:
                    raise _stop_error(stop, epoch)
                chosen = np.sort(order[start : start + steps.steps_per_batch])
                panel = steps.sample[chosen]
                mask = panel >= 0
                samples = panel[mask]  # row-major: the node order of sector_batch
                cliques = sector_batch(
                    mask, sector_codes, index_weights, per_sector_envelopes=per_sector_envelopes
                )
                x, _ = windows.batch(torch.from_numpy(samples))
                unary_diff = model(x).double() @ weights + intercept
                hinge = structured_hinge(
                    unary_diff, steps.label_up[samples], cliques.batch, envelopes
                )
                penalty = (weights.square().sum() + intercept.square()) / (2.0 * C)
                loss = hinge.mean() + penalty
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(parameters, grad_clip)
                optimizer.step()
                total += float(hinge.detach().sum())
                counted += int(hinge.numel())
            row = {
                "epoch": epoch + 1,
                "hinge": total / max(counted, 1),
                "steps": counted,
                "seconds": time.perf_counter() - began,
            }
            line = (
                f"end-to-end epoch {epoch + 1}/{epochs}: mean structured hinge "
                f"{row['hinge']:.4f} over {counted:,} training steps"
            )
            if validate is not None:
                model.eval()
                row["score"] = validate(model, _current(weights, intercept))
                line += f", validation score {row['score']:.4f}"
                if row["score"] > best:
                    kept, best = epoch + 1, row["score"]
                    saved = _snapshot(model, weights, intercept)
            else:
                kept = epoch + 1
            history.append(row)
            echo(f"{line} ({row['seconds']:.1f} s)")
    model.eval()
    tuned = _current(weights, intercept)
    if validate is not None:
        model.load_state_dict(saved[0])
        tuned = saved[1]
    return EndToEndResult(tuned, history, time.perf_counter() - started, kept, start_score)


def _current(weights: torch.Tensor, intercept: torch.Tensor) -> UnaryMap:
    return UnaryMap(weights.detach().numpy().copy(), float(intercept.detach()))


def _snapshot(
    model: nn.Module, weights: torch.Tensor, intercept: torch.Tensor
) -> tuple[dict[str, torch.Tensor], UnaryMap]:
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    return state, _current(weights, intercept)
