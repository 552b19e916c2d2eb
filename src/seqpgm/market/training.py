"""Training and evaluation runs of the baselines and MMPL: run directories, checkpoints, resume.

The baselines train one task, the three-class (or binary) movement; MMPL and its ablations
train several, one per step, with an optimiser each (:mod:`seqpgm.market.multitask`). Both
write the same run directory. The two-stage models of §5.6.1 (``darnn-mrf``, ``mmpl-mrf``)
train their network on the training days only (stage 1), then fit the sector MRF on its logits
of the validation days and predict the test days by MAP (stage 2, :mod:`seqpgm.market.stage2`).

A run directory holds

``config.json``
    The :class:`TrainConfig`, the data it saw (symbols, features, days per split, sample counts,
    a fingerprint, what loading changed) and the model.
``checkpoint.pt``
    Written atomically after every epoch, and when SIGINT / SIGTERM stops training between two
    batches; ``torch.load(..., weights_only=True)`` reads it: model and optimiser state, epochs
    done, history, scaler statistics, the best validation weights when there is a validation
    part, and (after a stop inside an epoch) the progress of that epoch.
``curves.csv``, ``curves.png``
    Loss and accuracy per epoch.
``predictions.parquet``
    One row per test sample: symbol, the bar predicted, label, prediction, probabilities.
``metrics.json``
    Accuracy, precision, recall and F1 with 'up' positive, pooled over all symbols of the test
    split (table 5.2), and per symbol (and per sector with a sectors file). For the MRF models
    these are the MRF's, with the stage-1 network's under ``without_mrf`` and the difference
    under ``mrf_gain``.
``mrf_head.json``, ``envelope.png``, ``e2e.pt``, ``auto_sectors.csv``
    MRF models only: the fitted head (envelope lines, unary map, convergence; the end-to-end
    stage's map and epochs), its envelope(s) plotted, the network after the end-to-end stage
    (:mod:`seqpgm.market.end_to_end`), and the clusters of ``--sectors auto``.

The settings are :class:`~seqpgm.market.train_config.TrainConfig`; batches of windows and
logits are :mod:`seqpgm.market.windows`; the metrics written are :mod:`seqpgm.market.scoring`.

Runs are pure functions of the config and seed on CPU (for a fixed number of torch threads):
the shuffle and dropout of epoch e are seeded by (seed, e), and a stop inside an epoch keeps
the batches done, their sums and the RNG state, so a run resumed after a stop anywhere ends
bit-identical to one that was not stopped. The caller's global torch RNG is left as it was.
"""

from __future__ import annotations

import json
import os
import shlex
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import torch
from torch import nn

from seqpgm import __version__
from seqpgm._util.interrupt import StopRequest, stop_requests
from seqpgm._util.io import atomic_write, output_dir, write_json
from seqpgm.errors import ConfigError, DataError, InputError, InterruptedRunError
from seqpgm.market import multitask
from seqpgm.market._epoch_stop import EpochStopError as _StopError
from seqpgm.market.data import (
    LABELS,
    SPLITS,
    Bars,
    LoadPolicy,
    MarketDataset,
    Scaler,
    Sectors,
    check_zone,
    label_warnings,
    load_bars,
    make_dataset,
    read_sectors,
    regression_targets,
    shift_warnings,
)
from seqpgm.market.end_to_end import E2E_FILE
from seqpgm.market.metrics import (
    format_table,
)
from seqpgm.market.models import (
    DEFAULT_HIDDEN,
    build_model,
)
from seqpgm.market.models.mmpl import DEFAULT_HIDDEN_LOW
from seqpgm.market.scoring import _score, _summary
from seqpgm.market.train_config import AUTO_SECTORS, TrainConfig
from seqpgm.market.windows import _Windows, predict_logits, predict_proba

__all__ = [
    "RUN_FILES",
    "Run",
    "TrainConfig",
    "evaluate",
    "load_run",
    "predict_logits",
    "predict_proba",
    "resume_command",
    "train",
]

RUN_FILES = (
    "config.json",
    "checkpoint.pt",
    "curves.csv",
    "curves.png",
    "predictions.parquet",
    "metrics.json",
    "mrf_head.json",
    "envelope.png",
    E2E_FILE,
    "auto_sectors.csv",
)
_FORMAT = "seqpgm.market.checkpoint/1"
_CHECKPOINT_KEYS = {
    "epoch", "model", "optimizer", "history", "best", "best_epoch", "best_score", "scaler",
}  # fmt: skip
Echo = Callable[[str], None]


# ---------------------------------------------------------------------------------------------
# data and model


def _prepare(
    config: TrainConfig,
    data: str,
    echo: Echo,
    scaler: Scaler | None = None,
    tz: str | None = None,
) -> tuple[Bars, MarketDataset]:
    policy = LoadPolicy.parse(config.policy)
    bars = load_bars(data, policy, tz=tz or config.tz, adjust=config.adjust)
    for line in bars.actions:
        echo(f"loading: {line}")
    dataset = make_dataset(
        bars,
        config.features,
        lag=config.lag,
        tolerance=config.tolerance,
        test_fraction=config.test_fraction,
        val_fraction=config.val_fraction,
        scaler=scaler,
    )
    for line in dataset.notes:
        echo(line)
    return bars, dataset


def _model(config: TrainConfig, dataset: MarketDataset) -> nn.Module:
    return build_model(
        config.network,
        len(dataset.feature_names),
        dataset.target_index,
        config.lag,
        config.n_classes,
        config.hidden,
        config.dropout,
        config.hidden_low,
    )


def _optimizer(model: nn.Module, config: TrainConfig) -> Any:
    """Adam for a baseline; one Adam per task for MMPL (:class:`~.multitask.TaskOptimizers`)."""
    if config.is_multitask:
        return multitask.TaskOptimizers(model, config.lr, config.weight_decay)  # type: ignore[arg-type]
    return torch.optim.Adam(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)


def _seed(*parts: int) -> int:
    return int(np.random.SeedSequence(list(parts)).generate_state(1, dtype=np.uint64)[0] >> 1)


# ---------------------------------------------------------------------------------------------
# checkpoints and the run directory


def _save_checkpoint(path: Path, state: dict[str, Any]) -> None:
    atomic_write(path, lambda tmp: torch.save(state, tmp))


def _load_checkpoint(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise DataError(f"{path.parent} holds no checkpoint.pt: the run has no finished epoch")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises RuntimeError, UnpicklingError, EOFError, …
        raise DataError(
            f"checkpoint {path} cannot be read ({type(exc).__name__}: {str(exc)[:200]}); "
            "it is truncated, corrupt, or not a seqpgm market checkpoint"
        ) from None
    if not isinstance(state, dict) or state.get("format") != _FORMAT:
        raise DataError(f"{path} is not a seqpgm market checkpoint (format {_FORMAT})")
    missing = sorted(_CHECKPOINT_KEYS - set(state))
    if missing:
        raise DataError(f"checkpoint {path} lacks {', '.join(missing)}")
    return state


def _restore(module: Any, weights: Any, path: Path, what: str) -> None:
    """``load_state_dict`` with a clear error for weights that do not fit."""
    try:
        module.load_state_dict(weights)
    except (RuntimeError, KeyError, ValueError, TypeError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DataError(f"the {what} in {path} does not fit this run: {first}") from None


def _read_json(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DataError(f"cannot read {path}: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path} is not valid JSON: {exc}") from None


def _run_config(run: Path) -> tuple[TrainConfig, dict[str, Any]]:
    if not run.is_dir():
        raise InputError(f"--run {run} is not a directory")
    path = run / "config.json"
    if not path.is_file():
        raise DataError(f"{run} is not a run directory: it holds no config.json")
    saved = _read_json(path)
    if not isinstance(saved, dict) or "config" not in saved or "data" not in saved:
        raise DataError(f"{path} is not the config.json of a seqpgm market run")
    return TrainConfig.from_dict(saved["config"], where=str(path)), saved


def _check_resumable(config: TrainConfig, saved: TrainConfig, run: Path) -> None:
    ours, theirs = config.to_dict(), saved.to_dict()
    ours.pop("epochs")
    theirs.pop("epochs")
    differ = [k for k in ours if ours[k] != theirs[k]]
    if differ:
        shown = "; ".join(f"{k}: saved {theirs[k]!r}, given {ours[k]!r}" for k in differ)
        raise ConfigError(
            f"cannot resume {run} with different settings ({shown}); only --epochs may change"
        )


def _train_labels(dataset: MarketDataset, labels: str) -> dict[str, int]:
    """Training samples per class of the labels trained on."""
    names = LABELS if labels == "three" else ("not up", "up")
    counts = np.bincount(dataset.labels(labels)[dataset.indices("train")], minlength=len(names))
    return dict(zip(names, counts.tolist(), strict=True))


def _describe_data(dataset: MarketDataset, bars: Bars, labels: str) -> dict[str, Any]:
    days = {}
    for code, name in enumerate(SPLITS):
        chosen = dataset.days[dataset.day_split == code]
        if chosen.size:
            days[name] = [str(chosen[0])[:10], str(chosen[-1])[:10], int(chosen.size)]
    return {
        "source": str(Path(bars.source).resolve()),  # tables tell datasets apart by it
        "frequency": dataset.frequency,
        "symbols": list(dataset.symbols),
        "feature_names": list(dataset.feature_names),
        "target_index": dataset.target_index,
        "samples": dataset.counts(),
        "train_labels": _train_labels(dataset, labels),
        "days": days,
        "fingerprint": dataset.fingerprint(),
        "load_actions": list(bars.actions),
        "notes": list(dataset.notes),
    }


@dataclass
class _State:
    """Training state carried from epoch to epoch (and through checkpoints).

    ``partial`` is the progress inside an epoch that was interrupted: batches done, their
    summed loss and correct count, seconds spent, and the torch RNG state after the last of
    them (the dropout masks); with it a resumed run continues that epoch bit-identically.
    """

    epoch: int = 0
    history: list[dict[str, float]] = field(default_factory=list)
    best: dict[str, torch.Tensor] | None = None
    best_epoch: int | None = None
    best_score: float = -1.0
    partial: dict[str, Any] | None = None


def _checkpoint(model: nn.Module, optimizer, state: _State, scaler: Scaler) -> dict[str, Any]:
    return {
        "format": _FORMAT,
        "epoch": state.epoch,
        "model": model.state_dict(),
        "optimizer": optimizer.state_dict(),
        "history": state.history,
        "best": state.best,
        "best_epoch": state.best_epoch,
        "best_score": state.best_score,
        "scaler": scaler.state(),
        "partial": state.partial,
    }


def _write_curves(path: Path, history: list[dict[str, float]]) -> None:
    frame = pd.DataFrame(history)
    atomic_write(path, lambda tmp: frame.to_csv(tmp, index=False))


# ---------------------------------------------------------------------------------------------
# training


def _n_batches(n: int, batch_size: int) -> int:
    return -(-n // batch_size)


def _train_epoch(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    windows: _Windows,
    train_idx: torch.Tensor,
    config: TrainConfig,
    epoch: int,
    progress: bool,
    stop: StopRequest,
    partial: dict[str, Any] | None = None,
) -> tuple[float, float]:
    """One epoch from batch ``partial['batch']`` on (0 without ``partial``).

    Raises
    ------
    _StopError
        When ``stop`` is set before a batch: the progress so far, for the checkpoint.
    """
    from tqdm import tqdm

    model.train()
    torch.manual_seed(_seed(config.seed, epoch, 1))  # the dropout masks of this epoch
    order = train_idx[torch.randperm(train_idx.numel(), generator=_generator(config.seed, epoch))]
    n_batches = _n_batches(order.numel(), config.batch_size)
    first, total_loss, correct = 0, 0.0, 0
    if partial is not None:
        first, total_loss, correct = partial["batch"], partial["total_loss"], partial["correct"]
        torch.set_rng_state(partial["rng"])
    bar = tqdm(
        range(first, n_batches),
        desc=f"epoch {epoch + 1}/{config.epochs}",
        unit="batch",
        total=n_batches,
        initial=first,
        leave=False,
        disable=None if progress else True,
        file=sys.stderr,
    )
    for batch in bar:
        if stop.signal_number is not None:
            bar.close()
            done = {"batch": batch, "total_loss": total_loss, "correct": correct}
            raise _StopError(
                {**done, "rng": torch.get_rng_state()} if batch else None, stop.signal_number
            )
        start = batch * config.batch_size
        x, y = windows.batch(order[start : start + config.batch_size])
        logits = model(x)
        loss = nn.functional.cross_entropy(logits, y)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()
        total_loss += float(loss.detach()) * y.numel()
        correct += int((logits.detach().argmax(1) == y).sum())
    n = max(1, order.numel())
    return total_loss / n, correct / n


def _generator(seed: int, epoch: int) -> torch.Generator:
    return torch.Generator().manual_seed(_seed(seed, epoch, 0))


def _evaluate_split(
    model: nn.Module, dataset: MarketDataset, samples: np.ndarray, config: TrainConfig
) -> tuple[float, float]:
    probs = predict_proba(model, dataset, samples)
    labels = dataset.labels(config.labels)[samples]
    picked = np.clip(probs[np.arange(labels.size), labels], 1e-12, None)
    return float(-np.log(picked).mean()), float((probs.argmax(1) == labels).mean())


_FLAGS = {
    "model": "--model",
    "features": "--features",
    "sectors": "--sectors",
    "n_sectors": "--n-sectors",
    "epochs": "--epochs",
    "lag": "--lag",
    "labels": "--labels",
    "tolerance": "--tolerance",
    "hidden": "--hidden",
    "hidden_low": "--hidden-low",
    "task_weights": "--task-weights",
    "dropout": "--dropout",
    "batch_size": "--batch-size",
    "lr": "--lr",
    "test_fraction": "--test-fraction",
    "val_fraction": "--val-fraction",
    "mrf_lines": "--mrf-lines",
    "mrf_c": "--mrf-c",
    "mrf_envelopes": "--mrf-envelopes",
    "e2e_epochs": "--e2e-epochs",
    "e2e_lr": "--e2e-lr",
    "seed": "--seed",
    "tz": "--tz",
}


def resume_command(config: TrainConfig, run: str | os.PathLike[str]) -> str:
    """The ``seqpgm market train … --resume`` command that continues the run ``run``.

    Settings at their defaults are left out. A config with settings the command line has
    no option for (``grad_clip``, ``weight_decay``) gets the Python call instead.
    """
    defaults = TrainConfig(data=config.data)
    if (config.grad_clip, config.weight_decay) != (defaults.grad_clip, defaults.weight_decay):
        return f"seqpgm.market.train(config, {str(run)!r}, resume=True)"
    # Dropout and the task weights default per model: compare them with that model's.
    # The MRF models have no default sectors: theirs are always given.
    model_defaults = TrainConfig(data=config.data, model=config.model, sectors=config.sectors)
    parts = ["seqpgm market train", "--data", shlex.quote(config.data)]
    parts += ["--out", shlex.quote(str(run))]
    for name, flag in _FLAGS.items():
        value = getattr(config, name)
        reference = defaults if name in ("model", "sectors", "n_sectors") else model_defaults
        if value != getattr(reference, name):
            shown = ",".join(f"{w:g}" for w in value) if name == "task_weights" else str(value)
            parts += [flag, shlex.quote(shown)]
    if config.adjust:
        parts.append("--adjust")
    parts += [
        f"--policy {key}={value}"
        for key, value in config.policy.items()
        if value != defaults.policy[key]
    ]
    return " ".join([*parts, "--resume"])


def _start(
    config: TrainConfig, run: Path, resume: bool, echo: Echo
) -> tuple[dict[str, Any] | None, bool]:
    """Refuse to clobber an earlier run; returns the saved config.json when resuming."""
    taken = [f for f in RUN_FILES if (run / f).exists()] if run.is_dir() else []
    if not taken:
        if resume:
            echo(f"nothing to resume in {run}: starting a new run")
        return None, False
    if not resume:
        raise InputError(
            f"--out {run} already holds a run ({', '.join(taken)}); pass --resume to continue "
            "it, or choose another directory"
        )
    saved_config, saved = _run_config(run)
    _check_resumable(config, saved_config, run)
    return saved, True


def train(
    config: TrainConfig,
    out: str | os.PathLike[str],
    resume: bool = False,
    echo: Echo = print,
    progress: bool = True,
) -> dict[str, Any]:
    """Train a baseline and evaluate it on the test days; write the run directory ``out``.

    Parameters
    ----------
    config : TrainConfig
    out : path-like
        Run directory. One that holds another run is refused unless ``resume``.
    resume : bool
        Continue the run in ``out`` from its last checkpoint (the settings must match, but
        ``epochs`` may grow); with nothing there, start a new run.
    echo : callable
        Where progress lines go.
    progress : bool
        Show a progress bar per epoch (on a terminal).

    Returns
    -------
    dict
        The contents of ``metrics.json``.

    Raises
    ------
    InterruptedRunError
        On SIGINT (Ctrl-C) or SIGTERM during training: the run stops before the next batch,
        saves a checkpoint of where it is (mid-epoch, resumed bit-identically), and the message
        gives the command that resumes it.
    SeqpgmError
        For bad settings or data, a run directory holding another run, settings or data that
        differ from those of the run resumed, or an unreadable checkpoint. Nothing saved is
        lost: files are replaced atomically, and only after the data have been checked.
    """
    run = Path(out)
    if run.exists() and not run.is_dir():
        raise InputError(f"--out {run} exists and is not a directory")
    saved, resuming = _start(config, run, resume, echo)
    try:
        bars, dataset = _prepare(config, config.data, echo)
    except KeyboardInterrupt:  # Ctrl-C while loading: nothing to save yet
        raise InterruptedRunError(
            "interrupted while loading the data, before training: nothing was written",
            signal.SIGINT,
        ) from None
    sectors, found = _training_sectors(config, bars, dataset)
    if found is not None:
        echo(found.describe())
    elif sectors is not None:
        echo(sectors.describe())
    warnings = label_warnings(dataset, config.labels) + shift_warnings(dataset)
    for line in warnings:
        echo(f"warning: {line}")
    described = {**_describe_data(dataset, bars, config.labels), "warnings": warnings}
    if resuming and saved is not None and saved["data"]["fingerprint"] != described["fingerprint"]:
        raise DataError(
            f"the data at {config.data} differ from those the run in {run} was trained on; "
            "start a new run to train on them"
        )
    train_idx = dataset.indices("train")
    if train_idx.size == 0:
        raise DataError(f"{config.data}: no training samples (every window is in the test days)")

    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = _model(config, dataset)
        optimizer = _optimizer(model, config)
        state = _State()
        if resuming and not (run / "checkpoint.pt").exists():
            echo(f"{run} has no finished epoch: starting from the first")
        elif resuming:
            state = _resume(model, optimizer, config, run, echo)
        output_dir(run)
        write_json(run / "config.json", _config_json(config, described, model, sectors))
        if found is not None:
            _write_auto_sectors(run / AUTO_SECTORS_FILE, found, echo)
        n_params = sum(p.numel() for p in model.parameters())
        counts = dataset.counts()
        echo(
            f"{config.model} on {config.features} features ({len(dataset.feature_names)}): "
            f"{n_params:,} parameters; samples train {counts['train']:,}, val {counts['val']:,}, "
            f"test {counts['test']:,}"
        )
        _fit(model, optimizer, state, dataset, config, run, progress, echo)
    try:
        return _finish(model, state, dataset, config, run, sectors, echo)
    except KeyboardInterrupt:  # after the last epoch's checkpoint: stage 1 is kept
        raise InterruptedRunError(
            f"interrupted after training ({state.epoch} epoch(s) saved in {run / 'checkpoint.pt'})"
            f", before the results were written; resume with: {resume_command(config, run)} "
            "(it trains nothing again)",
            signal.SIGINT,
        ) from None


AUTO_SECTORS_FILE = "auto_sectors.csv"


def _training_sectors(
    config: TrainConfig, bars: Bars, dataset: MarketDataset
) -> tuple[Sectors | None, Any]:
    """The run's sectors (file or ``auto``), and the :class:`AutoSectors` found for ``auto``."""
    if config.sectors is None:
        return None, None
    if config.sectors != AUTO_SECTORS:
        sectors = read_sectors(config.sectors, dataset.symbols)
        if config.has_mrf:  # disjoint and complete, checked before anything is trained
            from seqpgm.market.mrf_head import sector_assignment

            sector_assignment(sectors, dataset.symbols)
        return sectors, None
    from seqpgm.market.auto_sectors import auto_sectors

    training_days = dataset.days[dataset.day_split == SPLITS.index("train")]
    found = auto_sectors(bars, training_days, config.n_sectors)
    return found.sectors, found


def _write_auto_sectors(path: Path, found: Any, echo: Echo) -> None:
    from seqpgm.market.auto_sectors import sectors_frame

    frame = sectors_frame(found.sectors)
    atomic_write(path, lambda tmp: frame.to_csv(tmp, index=False))
    echo(f"wrote the clusters to {path} (a sectors file: pass it as --sectors to reuse them)")


def _run_sectors(config: TrainConfig, run: Path, symbols: tuple[str, ...]) -> Sectors | None:
    """The sectors a trained run used: its file, or the clusters it wrote for ``auto``."""
    if config.sectors is None:
        return None
    if config.sectors != AUTO_SECTORS:
        return read_sectors(config.sectors, symbols)
    path = run / AUTO_SECTORS_FILE
    if not path.is_file():
        raise DataError(
            f"{run} was trained with --sectors auto but holds no {AUTO_SECTORS_FILE}: "
            "resume the training to write it"
        )
    return read_sectors(path, symbols)


def _resume(
    model: nn.Module, optimizer: torch.optim.Optimizer, config: TrainConfig, run: Path, echo: Echo
) -> _State:
    """Restore the model, optimiser and training state of the checkpoint in ``run``."""
    path = run / "checkpoint.pt"
    checkpoint = _load_checkpoint(path)
    partial = checkpoint.get("partial")
    needed = checkpoint["epoch"] + (partial is not None)
    if needed > config.epochs:
        done = (
            f"was interrupted in epoch {needed}"
            if partial is not None
            else f"has done {checkpoint['epoch']} epochs already"
        )
        raise ConfigError(
            f"the run in {run} {done}; --epochs must be at least {needed}, got {config.epochs}"
        )
    _restore(model, checkpoint["model"], path, "model")
    _restore(optimizer, checkpoint["optimizer"], path, "optimizer state")
    state = _State(
        checkpoint["epoch"],
        list(checkpoint["history"]),
        checkpoint["best"],
        checkpoint["best_epoch"],
        checkpoint["best_score"],
        partial,
    )
    if partial is None:
        echo(f"resuming {run} after epoch {state.epoch}")
    else:
        echo(
            f"resuming {run} in epoch {state.epoch + 1} at batch {partial['batch'] + 1} of "
            f"{partial['n_batches']} (where it was interrupted)"
        )
    return state


def _config_json(
    config: TrainConfig, data: dict[str, Any], model: nn.Module, sectors: Sectors | None
) -> dict[str, Any]:
    return {
        "seqpgm_version": __version__,
        "config": config.to_dict(),
        "data": data,
        "model": {
            "class": type(model).__name__,
            "hidden": config.hidden or DEFAULT_HIDDEN[config.network],
            "n_classes": config.n_classes,
            "parameters": int(sum(p.numel() for p in model.parameters())),
            **(_tasks_json(config) if config.is_multitask else {}),
        },
        "sectors": None
        if sectors is None
        else {
            "source": sectors.source,
            "names": list(sectors.names),
            "unassigned": list(sectors.unassigned),
            "unknown": list(sectors.unknown),
        },
    }


def _tasks_json(config: TrainConfig) -> dict[str, Any]:
    weights = multitask.check_task_weights(config.task_weights, config.network)
    return {
        "hidden_low": config.hidden_low or DEFAULT_HIDDEN_LOW,
        "task_probabilities": multitask.task_probabilities(weights, config.network),
        "regression_targets": {
            "trend": "close of the bar predicted, z-scored per symbol (training samples)",
            "volat": "std of the 10 closes ending at the bar predicted, z-scored likewise",
        },
    }


def _fit(
    model: nn.Module,
    optimizer: torch.optim.Optimizer,
    state: _State,
    dataset: MarketDataset,
    config: TrainConfig,
    run: Path,
    progress: bool,
    echo: Echo,
) -> None:
    """Train epochs ``state.epoch + 1 …`` and checkpoint after each; stop cleanly on a signal."""
    fitting = _Fitting(model, optimizer, state, dataset, config, run)
    windows = _Windows(dataset, dataset.labels(config.labels))
    train_idx = torch.from_numpy(dataset.indices("train"))
    epoch_steps = _epoch_steps(config, dataset, windows, train_idx)
    n_batches = epoch_steps.n_steps
    with stop_requests() as stop:
        for epoch in range(state.epoch, config.epochs):
            partial, state.partial = state.partial, None
            began = time.perf_counter() - (partial["seconds"] if partial else 0.0)
            try:
                loss, accuracy, extra = epoch_steps(
                    model, optimizer, epoch, progress, stop, partial
                )
            except _StopError as stopped:
                if stopped.partial is not None:
                    seconds = time.perf_counter() - began
                    stopped.partial.update(seconds=seconds, n_batches=n_batches)
                _interrupted(fitting, stopped)
            _end_epoch(fitting, echo, epoch, loss, accuracy, began, extra)
        if stop.signal_number is not None:
            _interrupted(fitting, _StopError(None, stop.signal_number))


@dataclass
class _EpochSteps:
    """One training epoch of the run's model: single-task batches, or MMPL's task steps.

    Calling it trains epoch ``epoch`` (from ``partial`` on) and returns the classification
    loss and accuracy over the epoch, and the per-task figures of a multi-task epoch.
    """

    config: TrainConfig
    windows: _Windows
    train_idx: torch.Tensor
    n_steps: int
    targets: torch.Tensor | None = None
    probabilities: dict[str, float] | None = None

    def __call__(
        self,
        model: nn.Module,
        optimizer: Any,
        epoch: int,
        progress: bool,
        stop: StopRequest,
        partial: dict[str, Any] | None,
    ) -> tuple[float, float, dict[str, float]]:
        config = self.config
        if self.targets is None or self.probabilities is None:
            loss, accuracy = _train_epoch(
                model,
                optimizer,
                self.windows,
                self.train_idx,
                config,
                epoch,
                progress,
                stop,
                partial,
            )
            return loss, accuracy, {}
        plan_generator = _generator(config.seed, epoch)
        plan = multitask.epoch_plan(
            self.train_idx, config.batch_size, self.probabilities, plan_generator
        )
        torch.manual_seed(_seed(config.seed, epoch, 1))  # this epoch's dropout masks
        result = multitask.train_epoch(
            model,  # type: ignore[arg-type]
            optimizer,
            self.windows.batch,
            self.targets,
            plan,
            config.grad_clip,
            stop,
            partial,
            desc=f"epoch {epoch + 1}/{config.epochs}",
            progress=progress,
        )
        return result.loss, result.accuracy, result.extra


def _epoch_steps(
    config: TrainConfig, dataset: MarketDataset, windows: _Windows, train_idx: torch.Tensor
) -> _EpochSteps:
    n_train = train_idx.numel()
    if not config.is_multitask:
        return _EpochSteps(config, windows, train_idx, _n_batches(n_train, config.batch_size))
    weights = multitask.check_task_weights(config.task_weights, config.network)
    probabilities = multitask.task_probabilities(weights, config.network)
    targets = torch.from_numpy(regression_targets(dataset).values)
    n_steps = multitask.plan_length(n_train, config.batch_size, probabilities)
    return _EpochSteps(config, windows, train_idx, n_steps, targets, probabilities)


@dataclass
class _Fitting:
    """What the epochs of one training run share; :meth:`save` writes its checkpoint."""

    model: nn.Module
    optimizer: torch.optim.Optimizer
    state: _State
    dataset: MarketDataset
    config: TrainConfig
    run: Path

    def save(self) -> Path:
        path = self.run / "checkpoint.pt"
        state = _checkpoint(self.model, self.optimizer, self.state, self.dataset.scaler)
        _save_checkpoint(path, state)
        return path


def _end_epoch(
    fitting: _Fitting,
    echo: Echo,
    epoch: int,
    loss: float,
    accuracy: float,
    began: float,
    extra: dict[str, float] | None = None,
) -> None:
    """Validate, report, checkpoint and write the curves after an epoch.

    ``extra`` (a multi-task epoch's per-task losses and step counts) joins the epoch's row.
    """
    model, state, dataset, config = fitting.model, fitting.state, fitting.dataset, fitting.config
    seconds = time.perf_counter() - began
    n_train = int(dataset.counts()["train"])
    row = {
        "epoch": epoch + 1,
        "train_loss": loss,
        "train_accuracy": accuracy,
        "seconds": seconds,
        "samples_per_second": n_train / seconds,
        **(extra or {}),
    }
    line = f"epoch {epoch + 1}/{config.epochs}: train loss {loss:.4f}, accuracy {accuracy:.2%}"
    if extra:
        regressions = [k for k in extra if k.startswith("train_loss_") and k != "train_loss_multi"]
        line += "".join(f", {k[11:]} MSE {extra[k]:.4f}" for k in regressions)
    val_idx = dataset.indices("val")
    if val_idx.size:
        row["val_loss"], row["val_accuracy"] = _evaluate_split(model, dataset, val_idx, config)
        line += f" | val loss {row['val_loss']:.4f}, accuracy {row['val_accuracy']:.2%}"
        # The MRF models fit stage 2 on these days: stage 1 must not choose its epoch by them.
        if row["val_accuracy"] > state.best_score and not config.has_mrf:
            state.best_score = row["val_accuracy"]
            state.best_epoch = epoch + 1
            state.best = {k: v.clone() for k, v in model.state_dict().items()}
    echo(f"{line} | {seconds:.1f} s ({row['samples_per_second']:,.0f} samples/s)")
    state.epoch = epoch + 1
    state.history.append(row)
    fitting.save()
    _write_curves(fitting.run / "curves.csv", state.history)


def _interrupted(fitting: _Fitting, stopped: _StopError) -> None:
    """Save where training stopped and raise :class:`InterruptedRunError`."""
    state = fitting.state
    state.partial = stopped.partial
    saved = fitting.save()
    if stopped.partial is not None:
        where = (
            f"epoch {state.epoch + 1}, batch {stopped.partial['batch']}/"
            f"{stopped.partial['n_batches']}"
        )
    else:
        where = f"the end of epoch {state.epoch}" if state.epoch else "the start of epoch 1"
    name = signal.Signals(stopped.signal_number).name
    raise InterruptedRunError(
        f"interrupted ({name}) at {where}; saved {saved} — resume with: "
        f"{resume_command(fitting.config, fitting.run)}",
        stopped.signal_number,
    )


def _finish(
    model: nn.Module,
    state: _State,
    dataset: MarketDataset,
    config: TrainConfig,
    run: Path,
    sectors: Sectors | None,
    echo: Echo,
) -> dict[str, Any]:
    from seqpgm.market.plots import save_curves

    if state.history:
        save_curves(run / "curves.png", state.history, f"{config.model}, {config.features}")
    if state.best is not None:
        model.load_state_dict(state.best)
        echo(f"evaluating the weights of epoch {state.best_epoch} (best validation accuracy)")
    train_labels = _train_labels(dataset, config.labels)
    mrf = two_stage = None
    if config.has_mrf:
        from seqpgm.market.stage2 import run_end_to_end, run_stage2

        if sectors is None:
            raise ConfigError(f"{config.model} needs sectors, the cliques of its MRF")
        mrf = run_stage2(model, dataset, config, sectors, run, echo)
        if config.e2e_epochs:
            two_stage, mrf = mrf, run_end_to_end(model, mrf, dataset, config, run, echo)
    metrics = _score(model, dataset, config, "test", run, sectors, train_labels, mrf, two_stage)
    metrics["epoch_evaluated"] = state.best_epoch or state.epoch
    write_json(run / "metrics.json", metrics)
    for line in _summary(metrics):
        echo(line)
    echo(f"wrote {run}")
    return metrics


# ---------------------------------------------------------------------------------------------
# loading and evaluating runs


@dataclass(frozen=True)
class Run:
    """A trained run, loaded back: its config, model (evaluation mode) and scaler.

    ``partial`` is set when training was stopped inside an epoch (the weights are those of
    that moment; ``train(..., resume=True)`` finishes the run). ``end_to_end`` is True for an
    MRF model whose end-to-end stage ran: ``model`` then holds the weights after it, and
    ``stage1`` the network as stage 1 left it (what the two-stage model and "stage 1 alone"
    are scored with); for every other run ``stage1`` is ``model``.
    """

    path: Path
    config: TrainConfig
    model: nn.Module
    scaler: Scaler
    epoch: int
    epoch_evaluated: int
    saved: dict[str, Any]
    partial: dict[str, Any] | None = None
    end_to_end: bool = False
    stage1: nn.Module | None = None


def load_run(run: str | os.PathLike[str]) -> Run:
    """Load the config, scaler and model of a run directory (the best validation weights when
    the run had a validation part, else the last epoch's; an MRF model's after its end-to-end
    stage, from ``e2e.pt``).

    Raises
    ------
    DataError
        When ``run`` holds no run, or its config or checkpoint cannot be read or do not match.
    """
    path = Path(run)
    config, saved = _run_config(path)
    checkpoint = _load_checkpoint(path / "checkpoint.pt")
    try:
        scaler = Scaler.from_state(checkpoint["scaler"])
        n_features, target = len(saved["data"]["feature_names"]), int(saved["data"]["target_index"])
    except (KeyError, TypeError, ValueError) as exc:
        raise DataError(f"{path}: config.json or checkpoint.pt is incomplete ({exc!r})") from None

    def network(weights: Any, where: Path) -> nn.Module:
        with torch.random.fork_rng(devices=[]):
            model = build_model(
                config.network,
                n_features,
                target,
                config.lag,
                config.n_classes,
                config.hidden,
                config.dropout,
                config.hidden_low,
            )
        _restore(model, weights, where, "model")
        return model.eval()

    weights = checkpoint["best"] if checkpoint["best"] is not None else checkpoint["model"]
    stage1 = network(weights, path / "checkpoint.pt")
    end_to_end = bool(config.has_mrf and config.e2e_epochs)
    model = network(_end_to_end_weights(path), path / E2E_FILE) if end_to_end else stage1
    epoch = int(checkpoint["epoch"])
    evaluated = checkpoint["best_epoch"] or epoch
    partial = checkpoint.get("partial")
    return Run(path, config, model, scaler, epoch, evaluated, saved, partial, end_to_end, stage1)


def _end_to_end_weights(run: Path) -> Any:
    """The network's weights after the end-to-end stage, from ``run/e2e.pt``."""
    path = run / E2E_FILE
    if not path.is_file():
        raise DataError(
            f"{run} holds no {E2E_FILE}: its training stopped before the end-to-end stage "
            "finished; resume the training to run it (stage 1 is not trained again)"
        )
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
        return state["model"]
    except Exception as exc:
        raise DataError(f"{path} cannot be read as end-to-end weights ({exc!r})") from None


def _fitted_days(days: dict[str, Any]) -> tuple[np.datetime64, np.datetime64] | None:
    """First and last day the run fitted anything on: its training and validation days.

    The splits are consecutive runs of days (train, then val, then test), so the two ends
    recorded in config.json bound them.
    """
    fitted = [days[name] for name in ("train", "val") if days.get(name)]
    if not fitted:
        return None
    return np.datetime64(fitted[0][0], "D"), np.datetime64(fitted[-1][1], "D")


def _outside_fitted_days(
    dataset: MarketDataset, days: dict[str, Any], split: str, echo: Echo
) -> MarketDataset:
    """``dataset`` without the samples that predict a day the run trained or validated on.

    Other data is split anew by its own days; the run's training and validation days can
    fall into any of its splits. Scoring their samples would score the model on labels it
    was fitted on (and an MRF model's map on the days stage 2 was fitted on), so they are
    left out, loudly.

    Raises
    ------
    DataError
        When every sample of ``split`` predicts such a day.
    """
    bounds = _fitted_days(days)
    if bounds is None:
        return dataset
    first, last = bounds
    predicted = dataset.target_times().astype("datetime64[D]")
    inside = (predicted >= first) & (predicted <= last)
    chosen = np.zeros(len(dataset), dtype=bool)
    chosen[dataset.indices(split)] = True
    overlap = inside & chosen
    if not overlap.any():
        return dataset
    hit = np.unique(predicted[overlap])
    span = f"{hit[0]!s} … {hit[-1]!s}, {hit.size} day(s)"
    kept = int((chosen & ~inside).sum())
    if kept == 0:
        raise DataError(
            f"every {split} sample of the data predicts a day the run trained or validated on "
            f"({first!s} … {last!s}; the data's: {span}): scoring them would score the "
            "model on what it was fitted on; evaluate on days after "
            f"{last!s}, or on the run's own data"
        )
    echo(
        f"WARNING: {int(overlap.sum()):,} of the {int(chosen.sum()):,} {split} samples of the "
        f"data predict days the run trained or validated on ({span}; the run fitted on "
        f"{first!s} … {last!s}): left out; scoring the other {kept:,}"
    )
    keep = ~inside
    return replace(
        dataset, ends=dataset.ends[keep], label3=dataset.label3[keep], split=dataset.split[keep]
    )


def _in_sample(config: TrainConfig, split: str, chosen_on_val: bool) -> str | None:
    """What of a run's own ``split`` it was fitted on, in words, or None (the test days)."""
    if split == "train":
        return "the network was trained on these days: every figure is in-sample"
    if split == "all":
        return (
            "these samples include the training (and validation) days: their figures are "
            "in-sample, only the test days' are not"
        )
    if split == "val" and config.has_mrf:
        e2e = " and the end-to-end stage kept its epoch by them" if config.e2e_epochs else ""
        return (
            f"stage 2 fitted the MRF on these validation days{e2e}: the MRF's figures and its "
            "gain here are in-sample, not a measure of what it adds on unseen days"
        )
    if split == "val" and chosen_on_val:
        return (
            "the epoch evaluated was chosen by these days' accuracy: its figures here are "
            "optimistic"
        )
    return None


def _saved_stages(loaded: Run, dataset: MarketDataset, split: str) -> tuple[nn.Module, Any, Any]:
    """The network scored alone, and the MRF stages, of a loaded run, as training scored them.

    Training scores "stage 1 alone" with the network stage 1 left, the two-stage model with
    that network and stage 2's map, and the final model with the end-to-end stage's network
    and map; so does this (``None`` for the stages a run lacks).
    """
    if not loaded.config.has_mrf:
        return loaded.model, None, None
    from seqpgm.market.stage2 import saved_stage

    stage1 = loaded.stage1 if loaded.stage1 is not None else loaded.model
    if not loaded.end_to_end:
        return stage1, saved_stage(loaded.path, stage1, dataset, split), None
    two_stage = saved_stage(loaded.path, stage1, dataset, split)
    final = saved_stage(loaded.path, loaded.model, dataset, split, end_to_end=True)
    return stage1, final, two_stage


def evaluate(
    run: str | os.PathLike[str],
    data: str | os.PathLike[str] | None = None,
    split: str = "test",
    out: str | os.PathLike[str] | None = None,
    echo: Echo = print,
    tz: str | None = None,
) -> dict[str, Any]:
    """Evaluate a trained run; write ``metrics.json`` and ``predictions.parquet``.

    Prints the pooled metrics, the majority-class and always-up baselines, a warning when the
    model predicts one class for every sample, and the metrics per symbol.

    Parameters
    ----------
    run : path-like
        Run directory written by :func:`train`.
    data : path-like, optional
        Other bar data with the same features and (a subset of the) symbols; the run's own
        data when omitted. They are scaled with the run's training statistics and split by
        their own days; samples that predict a day of the run's training or validation days
        (config.json) are left out, with a warning naming those days.
    split : {'test', 'val', 'train', 'all'}
        The days to evaluate, split as in training.
    out : path-like, optional
        Where to write; default ``RUN/eval-<data name>-<split>``. Never the run directory
        itself: evaluation leaves what training wrote as it is (on the run's own data and
        test split it reproduces those numbers exactly, every stage of an MRF model
        included).
    echo : callable
        Where the lines go.
    tz : str, optional
        The exchange's time zone for tz-aware timestamps in ``data`` (default: the run's).

    Returns
    -------
    dict
        The metrics written.
    """
    loaded = load_run(run)
    config = loaded.config
    source = str(data) if data is not None else config.data
    _, dataset = _prepare(config, source, echo, scaler=loaded.scaler, tz=check_zone(tz))
    if data is None and dataset.fingerprint() != loaded.saved["data"]["fingerprint"]:
        echo(f"note: the data at {source} changed since the run was trained")
    if data is not None:
        dataset = _outside_fitted_days(dataset, loaded.saved["data"].get("days", {}), split, echo)
    partial = loaded.partial
    if partial is not None:
        echo(
            f"note: the run was interrupted in epoch {loaded.epoch + 1} (batch "
            f"{partial['batch']} of {partial['n_batches']}): these are the weights at that "
            f"point; finish it with: {resume_command(config, loaded.path)}"
        )
    sectors = _run_sectors(config, loaded.path, dataset.symbols)
    if out is None:
        out = loaded.path / f"eval-{Path(source).stem}-{split}"
    if Path(out).resolve() == loaded.path.resolve():
        raise InputError(
            f"--out {out} is the run directory: evaluation never replaces what training wrote "
            "there; choose another directory (default RUN/eval-<data>-<split>)"
        )
    target = output_dir(out)
    train_labels = loaded.saved["data"].get("train_labels") or _train_labels(dataset, config.labels)
    network, mrf, two_stage = _saved_stages(loaded, dataset, split)
    metrics = _score(network, dataset, config, split, target, sectors, train_labels, mrf, two_stage)
    metrics["epoch_evaluated"] = loaded.epoch_evaluated
    metrics["data"] = source
    in_sample = _in_sample(config, split, loaded.epoch_evaluated != loaded.epoch)
    if data is None and in_sample:
        metrics["in_sample"] = in_sample
    write_json(target / "metrics.json", metrics)
    for line in _summary(metrics):
        echo(line)
    echo(format_table(metrics["per_symbol"]))
    echo(f"wrote {target / 'metrics.json'} and predictions.parquet")
    return metrics
