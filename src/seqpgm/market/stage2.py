"""Stage 2 of the two-stage models (§5.6.1): the sector MRF fitted on the stage-1 logits.

Stage 1 trains the network (DARNN, or MMPL of §5.2.1) on the training days only. Its logits
(the softmax removed, §5.6.1) on the validation days, which it never trained on, are the
unary features of :class:`~seqpgm.market.mrf_head.SectorMRFHead`: the latent structural SVM
of §4.3 learns the envelope(s) and the linear map from the logits to the unary costs there,
because on the training days the logits are over-confident. The test days are then labelled
by MAP, all steps at once. The end-to-end stage that follows (eq. 5.1,
:mod:`seqpgm.market.end_to_end`) is run by :func:`run_end_to_end`; it writes ``e2e.pt`` (the
network after it) and the tuned unary map into ``mrf_head.json``.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from seqpgm._util.io import write_json
from seqpgm.errors import DataError
from seqpgm.market.data import SPLITS, MarketDataset, Sectors, make_panel
from seqpgm.market.end_to_end import E2E_FILE, UnaryMap
from seqpgm.market.mrf_head import SectorMRFHead, sector_assignment, sector_batch
from seqpgm.market.windows import predict_logits
from seqpgm.mrf.envelope import LowerLinearEnvelope
from seqpgm.mrf.learning import ConvergenceWarning
from seqpgm.mrf.separable import separable_map

if TYPE_CHECKING:
    from torch import nn

    from seqpgm.market.training import TrainConfig

__all__ = [
    "E2E_FILE",
    "MRFStage",
    "fit_sector_mrf",
    "panel_arrays",
    "predict_sector_mrf",
    "run_end_to_end",
    "run_stage2",
    "saved_stage",
]

FIT_SPLIT = "val"
_REPORT_KEYS = (
    "lines", "C", "envelope_sharing", "n_sectors", "sectors_source", "fit_split", "fit_days",
    "fit_steps", "fit_nodes", "converged", "n_outer", "n_inner", "fit_seconds",
    "predict_seconds", "n_uniform_cliques",
)  # fmt: skip


@dataclass(frozen=True)
class MRFStage:
    """Stage 2 of a run: the fitted head and its test predictions.

    Attributes
    ----------
    head : SectorMRFHead or None
        None when rebuilt from a run's ``mrf_head.json`` (:func:`saved_stage`).
    logits : ndarray of float32, shape (N, n_classes)
        Stage-1 logits of the test samples, in the order of ``dataset.indices('test')``.
    pred_up : ndarray of int8, shape (N,)
        MAP labels (1 = up) of the same samples.
    unary_diff : ndarray, shape (N,)
        Their unary cost of 'up' minus that of 'not up' (the learned map of the logits).
    report : dict
        Settings, fitting and prediction figures (for ``metrics.json``).
    """

    head: SectorMRFHead | None
    logits: NDArray[np.float32]
    pred_up: NDArray[np.int8]
    unary_diff: NDArray[np.float64]
    report: dict[str, Any]


def panel_arrays(
    dataset: MarketDataset, split: str, logits: NDArray[np.floating]
) -> tuple[NDArray[np.float64], NDArray[np.int8], NDArray[np.bool_], NDArray[np.int64]]:
    """The samples of ``split`` as (step, symbol) arrays for the head.

    Parameters
    ----------
    dataset : MarketDataset
    split : {'train', 'val', 'test'}
    logits : ndarray, shape (N, n_classes)
        Of the samples ``dataset.indices(split)``, in that order.

    Returns
    -------
    features : ndarray, shape (T, S, n_classes)
        NaN where no sample exists.
    labels : ndarray of int8, shape (T, S)
        1 = up (0 where no sample exists).
    mask : ndarray of bool, shape (T, S)
    position : ndarray of int64, shape (M,)
        Row of ``logits`` of every present node, in the order of ``np.nonzero(mask)``.
    """
    samples = dataset.indices(split)
    panel = make_panel(dataset, split)
    mask = panel.mask
    row = np.full(len(dataset), -1, dtype=np.int64)
    row[samples] = np.arange(samples.size)
    position = row[panel.sample[mask]]
    features = np.full((*mask.shape, logits.shape[1]), np.nan)
    features[mask] = logits[position]
    labels = np.zeros(mask.shape, dtype=np.int8)
    labels[mask] = dataset.binary[panel.sample[mask]]
    return features, labels, mask, position


def _empty_split(dataset: MarketDataset, split: str) -> DataError:
    days = int((dataset.day_split == SPLITS.index(split)).sum())
    return DataError(
        f"the {split} split holds no samples ({days} day(s)): stage 2 fits the MRF on the "
        "validation days; raise --val-fraction or use more days"
    )


def fit_sector_mrf(
    dataset: MarketDataset,
    logits: NDArray[np.floating],
    sectors: Sectors,
    head: SectorMRFHead,
) -> SectorMRFHead:
    """Fit ``head`` on the validation samples' logits.

    Parameters
    ----------
    dataset : MarketDataset
    logits : ndarray, shape (N_val, n_classes)
        Stage-1 logits of ``dataset.indices('val')``, in that order.
    sectors : Sectors
        Disjoint sectors covering every symbol (:func:`~seqpgm.market.sector_assignment`).
    head : SectorMRFHead
        Unfitted; fitted in place and returned.

    Raises
    ------
    DataError
        For an empty validation split, or symbols in no sector or in several.
    """
    if dataset.indices(FIT_SPLIT).size == 0:
        raise _empty_split(dataset, FIT_SPLIT)
    names, weights = sector_assignment(sectors, dataset.symbols)
    features, labels, mask, _ = panel_arrays(dataset, FIT_SPLIT, logits)
    return head.fit(features, labels, names, weights, mask)


def predict_sector_mrf(
    head: SectorMRFHead, dataset: MarketDataset, split: str, logits: NDArray[np.floating]
) -> tuple[NDArray[np.int8], NDArray[np.float64]]:
    """MAP labels and unary cost differences of the samples of ``split``, in their order.

    Parameters
    ----------
    head : SectorMRFHead
        Fitted on the same symbols.
    dataset : MarketDataset
    split : {'train', 'val', 'test'}
    logits : ndarray, shape (N, n_classes)
        Of ``dataset.indices(split)``, in that order.

    Returns
    -------
    pred_up : ndarray of int8, shape (N,)
    unary_diff : ndarray, shape (N,)
    """
    features, _, mask, position = panel_arrays(dataset, split, logits)
    pred_up = np.empty(position.size, dtype=np.int8)
    unary_diff = np.empty(position.size)
    pred_up[position] = head.predict(features, mask)[mask]
    unary_diff[position] = head.unary_diff(features, mask)[mask]
    return pred_up, unary_diff


def _days(dataset: MarketDataset, split: str) -> list[Any]:
    chosen = dataset.days[dataset.day_split == SPLITS.index(split)]
    return [str(chosen[0])[:10], str(chosen[-1])[:10], int(chosen.size)] if chosen.size else []


def _head_json(
    head: SectorMRFHead, dataset: MarketDataset, sectors: Sectors, n_classes: int
) -> dict[str, Any]:
    inputs = ["logit_not_up", "logit_up"]
    if n_classes == 3:
        inputs = ["logit_down", "logit_flat", "logit_up"]
    names = head.sector_names_ if head.envelopes == "per_sector" else ("all sectors",)
    return {
        "unary_map": {
            "inputs": inputs,
            "weights": head.unary_weights_.tolist(),
            "intercept": head.intercept_,
            "meaning": "cost of 'up' minus cost of 'not up' = weights · logits + intercept",
        },
        "envelopes": [
            {"sectors": str(name), "a": envelope.a.tolist(), "b": envelope.b.tolist()}
            for name, envelope in zip(names, head.envelopes_, strict=True)
        ],
        "sector_names": [str(name) for name in head.sector_names_],
        "assignment": {
            symbol: [str(head.sector_names_[code]), float(weight)]
            for symbol, code, weight in zip(
                dataset.symbols, head.sector_codes_, head.index_weights_, strict=True
            )
        },
        "sectors_source": sectors.source,
    }


def run_stage2(
    model: nn.Module,
    dataset: MarketDataset,
    config: TrainConfig,
    sectors: Sectors,
    out: Path,
    echo: Any,
) -> MRFStage:
    """Fit the sector MRF on the validation logits, label the test days; write its files.

    Writes ``mrf_head.json`` (the head and its figures) and ``envelope.png`` into ``out``.

    Parameters
    ----------
    model : nn.Module
        The stage-1 network, trained.
    dataset : MarketDataset
    config : TrainConfig
        An MRF model's (``mrf_lines``, ``mrf_c``, ``mrf_envelopes``, ``seed``).
    sectors : Sectors
    out : Path
        The run directory.
    echo : callable
        Where the report lines go.

    Returns
    -------
    MRFStage

    Raises
    ------
    DataError
        For an empty validation or test split, or sectors that are not disjoint or miss a
        symbol.
    """
    from seqpgm.market.plots import save_envelopes

    val_idx, test_idx = dataset.indices(FIT_SPLIT), dataset.indices("test")
    if val_idx.size == 0:
        raise _empty_split(dataset, FIT_SPLIT)
    if test_idx.size == 0:
        raise _empty_split(dataset, "test")
    learner = SectorMRFHead.default_learner(
        n_lines=config.mrf_lines, C=config.mrf_c, random_state=config.seed
    )
    head = SectorMRFHead(learner, envelopes=config.mrf_envelopes)
    val_logits = predict_logits(model, dataset, val_idx)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        fit_sector_mrf(dataset, val_logits, sectors, head)
    for warning in caught:
        echo(f"warning: stage 2: {warning.message}")
    test_logits = predict_logits(model, dataset, test_idx)
    began = time.perf_counter()
    pred_up, unary_diff = predict_sector_mrf(head, dataset, "test", test_logits)
    predict_seconds = time.perf_counter() - began
    report = {
        "lines": config.mrf_lines,
        "C": config.mrf_c,
        "envelope_sharing": config.mrf_envelopes,
        "n_sectors": len(head.sector_names_),
        "sectors_source": sectors.source,
        "fit_split": FIT_SPLIT,
        "fit_days": _days(dataset, FIT_SPLIT),
        "fit_steps": int(np.unique(dataset.target_times(val_idx)).size),
        "fit_nodes": int(val_idx.size),
        "converged": bool(head.converged_),
        "n_outer": int(head.n_outer_),
        "n_inner": int(head.n_inner_),
        "fit_seconds": float(head.fit_seconds_),
        "predict_seconds": predict_seconds,
        "n_uniform_cliques": int(head.n_uniform_cliques_),
    }
    saved = {**report, **_head_json(head, dataset, sectors, config.n_classes)}
    write_json(out / "mrf_head.json", saved)
    labels = [e["sectors"] for e in saved["envelopes"]]
    save_envelopes(out / "envelope.png", head.envelopes_, labels, f"{config.model}: ψ(W), eq. 4.16")
    echo(
        f"stage 2: sector MRF ({len(head.sector_names_)} sectors, K = {config.mrf_lines}, "
        f"C = {config.mrf_c:g}, {config.mrf_envelopes} envelope) fitted on the logits of "
        f"{report['fit_steps']:,} validation steps in {head.fit_seconds_:.1f} s "
        f"({'converged' if head.converged_ else 'not converged'}, {head.n_outer_} outer "
        f"iterations); MAP over the test days in {predict_seconds:.2f} s"
    )
    return MRFStage(head, test_logits, pred_up, unary_diff, report)


def _saved_head(run: Path) -> dict[str, Any]:
    import json

    path = run / "mrf_head.json"
    if not path.is_file():
        raise DataError(
            f"{run} holds no mrf_head.json: its training stopped before stage 2; resume the "
            "training to fit the MRF (stage 1 is not trained again)"
        )
    try:
        saved = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError) as exc:
        raise DataError(f"{path} cannot be read as a fitted sector MRF ({exc!r})") from None
    keys = ("unary_map", "envelopes", "assignment", "sector_names", "envelope_sharing")
    missing = [k for k in keys if not isinstance(saved, dict) or k not in saved]
    if missing:
        raise DataError(f"{path} is not a fitted sector MRF: it lacks {', '.join(missing)}")
    return saved


def saved_stage(
    run: Path, model: nn.Module, dataset: MarketDataset, split: str, end_to_end: bool = False
) -> MRFStage:
    """Stage 2 of a trained run on ``split`` of ``dataset``, from its ``mrf_head.json``.

    The saved unary map and envelope(s) label the (step, sector) cliques by the closed-form
    MAP, as :meth:`SectorMRFHead.predict` does; every symbol of ``dataset`` keeps the sector
    and index weight it had in training. With ``end_to_end`` (``model`` holds the weights of
    ``e2e.pt``) the unary map is the one the end-to-end stage tuned.

    Raises
    ------
    DataError
        When the run has no fitted MRF, or ``dataset`` holds symbols it had no sector for.
    """

    saved = _saved_head(run)
    assignment = saved["assignment"]
    unknown = [s for s in dataset.symbols if s not in assignment]
    if unknown:
        raise DataError(
            f"the MRF of {run} has no sector for {len(unknown)} symbol(s) of the data (first: "
            f"{', '.join(unknown[:5])}); it can only label the symbols it was fitted on"
        )
    samples = dataset.indices(split)
    if samples.size == 0:
        raise _empty_split(dataset, split)
    logits = predict_logits(model, dataset, samples)
    lookup = {name: code for code, name in enumerate(saved["sector_names"])}
    codes = np.array([lookup[assignment[s][0]] for s in dataset.symbols], dtype=np.int64)
    weights = np.array([assignment[s][1] for s in dataset.symbols], dtype=np.float64)
    per_sector = saved["envelope_sharing"] == "per_sector"
    envelopes = [LowerLinearEnvelope(e["a"], e["b"]) for e in saved["envelopes"]]
    saved_map = saved["unary_map"]
    if end_to_end:
        if "end_to_end" not in saved:
            raise DataError(
                f"{run} was trained with an end-to-end stage but its mrf_head.json holds no "
                "end_to_end map: resume the training to run that stage"
            )
        saved_map = saved["end_to_end"]["unary_map"]
    unary_map = UnaryMap(np.asarray(saved_map["weights"], dtype=np.float64), saved_map["intercept"])
    chosen = envelopes[: int(codes.max()) + 1] if per_sector else envelopes[:1]
    pred_up, unary_diff = _label_split(
        dataset, split, logits, codes, weights, per_sector, chosen, unary_map
    )
    report = {k: saved[k] for k in _REPORT_KEYS if k in saved}
    if end_to_end:
        report["end_to_end"] = _e2e_report(saved["end_to_end"])
    return MRFStage(None, logits, pred_up, unary_diff, report)


def _label_split(
    dataset: MarketDataset,
    split: str,
    logits: NDArray[np.floating],
    codes: NDArray[np.int64],
    weights: NDArray[np.float64],
    per_sector: bool,
    envelopes: list[LowerLinearEnvelope],
    unary_map: UnaryMap,
) -> tuple[NDArray[np.int8], NDArray[np.float64]]:
    """MAP labels and unary cost differences of the samples of ``split``, in their order."""
    features, _, mask, position = panel_arrays(dataset, split, logits)
    cliques = sector_batch(mask, codes, weights, per_sector_envelopes=per_sector)
    unary = unary_map(features[mask])
    labels = separable_map(unary, cliques.batch, envelopes).labels
    pred_up = np.empty(position.size, dtype=np.int8)
    unary_diff = np.empty(position.size)
    pred_up[position], unary_diff[position] = labels, unary
    return pred_up, unary_diff


_E2E_REPORT_KEYS = (
    "epochs", "lr", "fit_split", "fit_steps", "seconds", "selected_by", "start_score", "epoch_kept",
)  # fmt: skip


def _e2e_report(saved: dict[str, Any]) -> dict[str, Any]:
    return {k: saved[k] for k in _E2E_REPORT_KEYS if k in saved}


def _signed(value: float) -> str:
    """``+ 0.053`` or ``− 0.053``: an intercept after a sum, never ``+ -0.053``."""
    return f"{'−' if value < 0 else '+'} {abs(value):.3f}"


def run_end_to_end(
    model: nn.Module,
    stage: MRFStage,
    dataset: MarketDataset,
    config: TrainConfig,
    out: Path,
    echo: Any,
) -> MRFStage:
    """The end-to-end stage (eq. 5.1) after stage 2; the test days labelled again.

    ``model`` is trained in place, from stage 1's weights and stage 2's unary map, with
    stage 2's envelope(s) held (:func:`seqpgm.market.end_to_end.end_to_end`), and ends at
    the epoch (or the start) whose MAP is most accurate on the validation days. Writes
    ``e2e.pt`` (the network's weights after it) and adds ``end_to_end`` (the tuned map, the
    settings and the epochs' hinge) to ``mrf_head.json``.

    Returns
    -------
    MRFStage
        The test logits of the tuned network and its MAP labels; ``report['end_to_end']``
        holds the stage's settings and time.
    """
    import json

    import torch

    from seqpgm._util.io import atomic_write
    from seqpgm.market.end_to_end import FIT_SPLIT as E2E_SPLIT
    from seqpgm.market.end_to_end import end_to_end

    head = stage.head
    if head is None:
        raise DataError("the end-to-end stage needs the fitted stage-2 head, not a saved one")
    per_sector = head.envelopes == "per_sector"
    envelopes = head.envelopes_ if per_sector else head.envelopes_[:1]
    val_idx = dataset.indices(FIT_SPLIT)
    val_truth = dataset.binary[val_idx]

    def validation_accuracy(network: nn.Module, unary_map: UnaryMap) -> float:
        """MAP accuracy on the validation days (stage 2's), which the stage never trains on."""
        logits = predict_logits(network, dataset, val_idx)
        pred_up, _ = _label_split(
            dataset, FIT_SPLIT, logits, head.sector_codes_, head.index_weights_, per_sector,
            envelopes, unary_map,
        )  # fmt: skip
        return float(np.mean(pred_up == val_truth))

    result = end_to_end(
        model,
        UnaryMap(head.unary_weights_.astype(np.float64), head.intercept_),
        head.envelopes_,
        dataset,
        head.sector_codes_,
        head.index_weights_,
        epochs=config.e2e_epochs,
        lr=config.e2e_lr,
        C=config.mrf_c,
        grad_clip=config.grad_clip,
        batch_size=config.batch_size,
        seed=config.seed,
        per_sector_envelopes=per_sector,
        validate=validation_accuracy,
        echo=echo,
    )
    state = {k: v.detach().clone() for k, v in model.state_dict().items()}
    atomic_write(out / E2E_FILE, lambda tmp: torch.save({"model": state}, tmp))
    saved = json.loads((out / "mrf_head.json").read_text(encoding="utf-8"))
    tuned = result.unary_map
    saved["end_to_end"] = {
        "epochs": config.e2e_epochs,
        "lr": config.e2e_lr,
        "fit_split": E2E_SPLIT,
        "fit_steps": int(result.history[0]["steps"]) if result.history else 0,
        "seconds": result.seconds,
        "selected_by": f"MAP accuracy on the {FIT_SPLIT} days",
        "start_score": result.start_score,
        "epoch_kept": result.epoch_kept,
        "unary_map": {
            **saved["unary_map"],
            "weights": tuned.weights.tolist(),
            "intercept": tuned.intercept,
        },
        "history": result.history,
    }
    write_json(out / "mrf_head.json", saved)
    test_logits = predict_logits(model, dataset, dataset.indices("test"))
    pred_up, unary_diff = _label_split(
        dataset, "test", test_logits, head.sector_codes_, head.index_weights_, per_sector,
        envelopes, tuned,
    )  # fmt: skip
    report = {**stage.report, "end_to_end": _e2e_report(saved["end_to_end"])}
    kept = (
        f"kept epoch {result.epoch_kept}"
        if result.epoch_kept
        else "kept the two-stage model (no epoch beat it)"
    )
    echo(
        f"end-to-end stage: {config.e2e_epochs} epoch(s) of eq. 5.1's sub-gradient over the "
        f"training days in {result.seconds:.1f} s; {kept} by the validation days' MAP accuracy "
        f"(two-stage {result.start_score:.2%}); unary map {np.round(tuned.weights, 3)} "
        f"{_signed(tuned.intercept)} (stage 2: {np.round(head.unary_weights_, 3)} "
        f"{_signed(head.intercept_)})"
    )
    return MRFStage(None, test_logits, pred_up, unary_diff, report)
