"""Training speed and memory of the market baselines (issue: market baselines, targets).

Prints one JSON object per measurement:

* ``throughput`` (one per model and feature set): training samples per second of LSTM,
  ALSTM, DARNN and MMPL on the default synthetic market (``seqpgm market synth`` defaults: 4 sectors
  × 6 stocks × 20 days of 240 minute bars), timed over ``--batches`` batches of the default
  size after two warm-up batches, with the default hidden sizes; and the peak resident memory
  of the process that did it (a fresh process per measurement: load, features, samples,
  model, training), with the peak before training began beside it. For MMPL a step trains
  one task drawn with the default proportions (§5.6.1) and an epoch has n_batches / 0.5 of
  them; its samples per second are those of the epoch (training samples over the time of
  one epoch's steps), so they compare with DARNN's.
* ``baseline_run`` (one per model) and ``baseline_runs``: each baseline trained end to end
  with the ``seqpgm market train`` defaults (market features, default epochs) on that market,
  wall time including loading and evaluation, test accuracy; the total against the target of
  600 s for the three together.

The machine is shared: the load average at the start and end is printed with each object.
torch uses ``--threads`` threads (default 1: on a busy 2-core machine two threads that wait
for each other at every barrier run many times slower than one).

Usage: ``python benchmarks/market_throughput.py [--batches N] [--threads T] [--skip-runs]``
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

MODELS = ("lstm", "alstm", "darnn")
THROUGHPUT_MODELS = (*MODELS, "mmpl")
TARGET_SECONDS = 600.0


def _peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def _load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def _throughput(args: tuple[str, str, str, int, int]) -> dict:
    """Runs in a fresh process, so that its peak memory is its own."""
    data, model_name, features, batches, threads = args
    import torch

    from seqpgm.market import multitask
    from seqpgm.market.data import load_bars, make_dataset, regression_targets
    from seqpgm.market.models import DEFAULT_HIDDEN, build_model
    from seqpgm.market.training import TrainConfig, _Windows

    torch.set_num_threads(threads)
    torch.manual_seed(0)
    config = TrainConfig(data=data, model=model_name, features=features)
    dataset = make_dataset(load_bars(data), features)
    windows = _Windows(dataset, dataset.label3)
    model = build_model(
        model_name,
        len(dataset.feature_names),
        dataset.target_index,
        config.lag,
        config.n_classes,
        dropout=config.dropout,
    )
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr)
    order = torch.from_numpy(dataset.indices("train"))
    order = order[torch.randperm(order.numel())]
    size = config.batch_size
    steps_per_epoch = -(-order.numel() // size)
    if config.is_multitask:
        optimizers = multitask.TaskOptimizers(model, config.lr)
        probabilities = multitask.task_probabilities(config.task_weights, config.model)
        plan = multitask.epoch_plan(order, size, probabilities, torch.Generator().manual_seed(0))
        targets = torch.from_numpy(regression_targets(dataset).values)
        steps_per_epoch = len(plan)
    before_training = _peak_mib()

    def step(k: int) -> None:
        if config.is_multitask:
            task, samples = plan.step(k)
            x, y = windows.batch(samples)
            model.zero_grad(set_to_none=True)
            loss, _ = multitask.task_loss(model, task, x, y, targets[samples])
            loss.backward()
            torch.nn.utils.clip_grad_norm_(optimizers.parameters[task], config.grad_clip)
            optimizers[task].step()
            return
        x, y = windows.batch(order[k * size : (k + 1) * size])
        loss = torch.nn.functional.cross_entropy(model(x), y)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), config.grad_clip)
        optimizer.step()

    for k in range(2):
        step(k)
    start = time.perf_counter()
    for k in range(2, 2 + batches):
        step(k)
    seconds = time.perf_counter() - start
    epoch_seconds = seconds / batches * steps_per_epoch
    return {
        "model": model_name,
        "features": features,
        "n_features": len(dataset.feature_names),
        "hidden": DEFAULT_HIDDEN[model_name],
        "batch_size": size,
        "batches": batches,
        "samples_per_second": round(order.numel() / epoch_seconds, 1),
        "train_samples": int(order.numel()),
        "steps_per_epoch": steps_per_epoch,
        "epoch_seconds_estimate": round(epoch_seconds, 1),
        "peak_rss_mib": round(_peak_mib(), 1),
        "peak_rss_before_training_mib": round(before_training, 1),
        "threads": threads,
    }


def _runs(data: str, out: Path, threads: int) -> list[dict]:
    import torch

    from seqpgm.market.training import TrainConfig, train

    torch.set_num_threads(threads)
    rows = []
    for model in MODELS:
        config = TrainConfig(data=data, model=model)
        start = time.perf_counter()
        metrics = train(config, out / model, echo=lambda line: None, progress=False)
        rows.append(
            {
                "measurement": "baseline_run",
                "model": model,
                "features": config.features,
                "epochs": config.epochs,
                "seconds": round(time.perf_counter() - start, 1),
                "test_accuracy": round(metrics["accuracy"], 4),
                "test_f1": round(metrics["f1"], 4),
                "threads": threads,
                "load_average": _load(),
            }
        )
        print(json.dumps(rows[-1]), flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--batches", type=int, default=20, help="timed batches per model")
    parser.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    parser.add_argument("--skip-runs", action="store_true", help="only the throughput part")
    args = parser.parse_args()

    from seqpgm.market.synthetic import write_synthetic

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        write_synthetic(folder / "market")  # the `seqpgm market synth` defaults
        data = str(folder / "market" / "bars.parquet")
        context = mp.get_context("spawn")
        for features in ("market", "indicator"):
            for model in THROUGHPUT_MODELS:
                load = _load()
                with context.Pool(1) as pool:
                    row = pool.map(
                        _throughput, [(data, model, features, args.batches, args.threads)]
                    )
                out = {"measurement": "throughput", **row[0], "load_average": [load, _load()]}
                print(json.dumps(out), flush=True)
        if args.skip_runs:
            return
        rows = _runs(data, folder / "runs", args.threads)
        total = sum(r["seconds"] for r in rows)
        summary = {
            "measurement": "baseline_runs",
            "models": list(MODELS),
            "seconds": round(total, 1),
            "target_seconds": TARGET_SECONDS,
            "met": total <= TARGET_SECONDS,
            "threads": args.threads,
            "load_average": _load(),
            "python": sys.version.split()[0],
        }
        print(json.dumps(summary), flush=True)


if __name__ == "__main__":
    main()
