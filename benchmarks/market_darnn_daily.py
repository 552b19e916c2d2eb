"""Why DARNN answers 'not up' for every sample on daily prices (issue 9), measured.

A daily random walk with a slight upward drift stands in for real daily prices: ``--symbols``
symbols × ``--days`` days, log-returns N(``--drift``, ``--vol``²), OHLC around the close,
log-normal volume; so 'up' is the majority (≈ Φ(drift / vol)) and nothing is predictable.
DARNN (``seqpgm market train`` defaults: market features, lag 20, hidden 128, Adam 3e-3,
three classes, tolerance 0, 5 epochs) is trained on it, and then the variants that each change
one suspect:

* ``binary``: up / not up labels instead of down / flat / up;
* ``lr=1e-3``, ``lr=3e-4``: smaller Adam steps;
* ``tolerance=0.002``: a flat class that is not empty;
* ``levels_in_range``: the same returns, but the price levels pulled back to their start
  every day (the log price an AR(1) with coefficient 0.98), so that the test days' z-scored
  levels stay in the training range.

Prints one JSON object per run (``kind: darnn_daily``): the variant; the class shares of the
training and test samples; the test metrics and the majority-class baseline; the share
predicted up on the test and on the training samples; the mean and the 5 / 95 % quantiles
of the z-scored close on the training and test rows (how far the test days lie outside
what training saw); and the predicted-up share of the untrained model (initial bias).

Usage: ``python benchmarks/market_darnn_daily.py [--symbols 20] [--days 750] [--epochs 5]
[--variants default,binary,...] [--threads 1]``
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

VARIANTS = ("default", "binary", "lr=1e-3", "lr=3e-4", "tolerance=0.002", "levels_in_range")


def random_walk(
    symbols: int, days: int, drift: float, vol: float, seed: int, revert: float = 1.0
) -> pd.DataFrame:
    """Daily bars of ``symbols`` random walks: log-returns N(drift, vol²).

    ``revert`` < 1 makes the log price (relative to its start) an AR(1) with that coefficient
    *before* the returns are formed, keeping the levels in range (the ``levels_in_range``
    variant); 1 is a plain random walk.
    """
    rng = np.random.default_rng(seed)
    shocks = rng.normal(drift, vol, (days, symbols))
    log_price = np.zeros((days, symbols))
    for t in range(1, days):  # days × symbols, a few thousand steps: clearer than lfilter
        log_price[t] = revert * log_price[t - 1] + shocks[t]
    close = 50.0 * np.exp(log_price)
    opening = np.vstack([close[:1], close[:-1]]) * np.exp(rng.normal(0, vol / 4, close.shape))
    top = np.maximum(opening, close) * np.exp(np.abs(rng.normal(0, vol / 2, close.shape)))
    bottom = np.minimum(opening, close) * np.exp(-np.abs(rng.normal(0, vol / 2, close.shape)))
    volume = np.round(rng.lognormal(12, 0.5, close.shape))
    stamps = pd.bdate_range("2012-01-02", periods=days)
    frame = pd.DataFrame(
        {
            "symbol": np.tile([f"S{i:02d}" for i in range(symbols)], days),
            "timestamp": np.repeat(stamps.to_numpy(), symbols),
            "open": opening.ravel(),
            "high": top.ravel(),
            "low": bottom.ravel(),
            "close": close.ravel(),
            "volume": volume.ravel(),
        }
    )
    frame["amount"] = frame["volume"] * frame["close"]
    return frame.sort_values(["symbol", "timestamp"], kind="stable").reset_index(drop=True)


def _shares(labels: np.ndarray, names: tuple[str, ...]) -> dict[str, float]:
    counts = np.bincount(labels, minlength=len(names))
    return {n: round(float(c) / max(1, labels.size), 4) for n, c in zip(names, counts, strict=True)}


def _quantiles(values: np.ndarray) -> dict[str, float]:
    return {
        "mean": round(float(values.mean()), 3),
        "q05": round(float(np.quantile(values, 0.05)), 3),
        "q95": round(float(np.quantile(values, 0.95)), 3),
    }


def run_variant(variant: str, args: argparse.Namespace, folder: Path) -> dict:
    """Train DARNN on the walk with one variant; measure what the docstring lists."""
    import torch

    from seqpgm.market.data import LABELS, load_bars, make_dataset
    from seqpgm.market.training import TrainConfig, load_run, predict_proba, train

    revert = 0.98 if variant == "levels_in_range" else 1.0
    data = folder / f"walk-{revert}.parquet"
    if not data.exists():
        random_walk(args.symbols, args.days, args.drift, args.vol, args.seed, revert).to_parquet(
            data, index=False
        )
    options: dict = {"labels": "three", "tolerance": 0.0, "lr": 3e-3}
    if variant == "binary":
        options["labels"] = "binary"
    elif variant.startswith("lr="):
        options["lr"] = float(variant[3:])
    elif variant.startswith("tolerance="):
        options["tolerance"] = float(variant[10:])
    config = TrainConfig(data=str(data), model="darnn", epochs=args.epochs, **options)
    dataset = make_dataset(load_bars(data), lag=config.lag, tolerance=config.tolerance)
    names = LABELS if config.labels == "three" else ("not up", "up")
    train_idx, test_idx = dataset.indices("train"), dataset.indices("test")
    labels = dataset.labels(config.labels)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        from seqpgm.market.models import build_model

        untrained = build_model("darnn", len(dataset.feature_names), dataset.target_index,
                                config.lag, config.n_classes)  # fmt: skip
    initial_up = float(
        (predict_proba(untrained, dataset, test_idx).argmax(1) == config.up_class).mean()
    )
    began = time.perf_counter()
    metrics = train(config, folder / f"run-{variant}", echo=lambda line: None, progress=False)
    seconds = time.perf_counter() - began
    model = load_run(folder / f"run-{variant}").model
    train_up = float((predict_proba(model, dataset, train_idx).argmax(1) == config.up_class).mean())
    close = dataset.features[:, dataset.target_index]
    day = dataset.timestamps.astype("datetime64[D]")
    row_split = dataset.day_split[np.searchsorted(dataset.days.astype("datetime64[D]"), day)]
    return {
        "kind": "darnn_daily",
        "variant": variant,
        "config": {k: getattr(config, k) for k in ("labels", "tolerance", "lr", "epochs")},
        "samples": dataset.counts(),
        "train_classes": _shares(labels[train_idx], names),
        "test_classes": _shares(labels[test_idx], names),
        "test_accuracy": round(metrics["accuracy"], 4),
        "majority_baseline": metrics["baselines"]["majority"]["predicts"],
        "majority_accuracy": round(metrics["baselines"]["majority"]["accuracy"], 4),
        "test_predicted_up": round(metrics["predicted_up_rate"], 4),
        "train_predicted_up": round(train_up, 4),
        "untrained_predicted_up": round(initial_up, 4),
        "constant_prediction": metrics["constant_prediction"],
        "scaled_close_train": _quantiles(close[row_split == 0]),
        "scaled_close_test": _quantiles(close[row_split == 2]),
        "seconds": round(seconds, 1),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--symbols", type=int, default=20)
    parser.add_argument("--days", type=int, default=750)
    parser.add_argument("--drift", type=float, default=0.0008)
    parser.add_argument("--vol", type=float, default=0.015)
    parser.add_argument("--epochs", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--variants", default=",".join(VARIANTS))
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        for variant in args.variants.split(","):
            print(json.dumps(run_variant(variant, args, Path(tmp))), flush=True)


if __name__ == "__main__":
    main()
