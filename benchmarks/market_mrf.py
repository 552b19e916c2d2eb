"""Speed of the sector MRF head (issue 11, "The MRF head"): batched MAP and batched learning.

Prints one JSON object per measurement:

* ``map``: exact MAP over a test split of 300 symbols × 60 000 steps (10 sectors of 30, a
  presence mask with 5 % of the nodes absent, K = 10 lines), once as the bare closed form
  (``separable_map`` on a built batch) and once end to end (``SectorMRFHead.predict``: clique
  building with weights renormalised over the symbols present, the unary map, the MAP). Best
  of ``--repeats`` wall times. Target: ≤ 10 s (the thesis: 34 s per single graph cut).
* ``fit``: ``SectorMRFHead.fit`` on 24 symbols × 10 000 steps (4 sectors of 6; three
  logit-like features per node whose signal is the node's own label; labels that agree with
  a per-(step, sector) direction 90 % of the time), with the iterations, the final
  objective, whether it converged, and the accuracy on a fresh test split next to the best
  unary-only rule (the sign of the signal). Target: ≤ 60 s and converged.

Single-threaded by design (no BLAS in the hot paths); run it pinned to one free core, e.g.
``OMP_NUM_THREADS=1 taskset -c 1 python benchmarks/market_mrf.py``.

Usage: ``python benchmarks/market_mrf.py [--repeats N] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import os
import time
import warnings

import numpy as np

from seqpgm.market.mrf_head import SectorMRFHead, sector_batch
from seqpgm.mrf import ConvergenceWarning, LowerLinearEnvelope
from seqpgm.mrf.separable import separable_map


def _planted(n_steps: int, n_sectors: int, per_sector: int, seed: int):
    """Features (T, S, 3), labels (T, S), sectors (S,): sector agreement planted."""
    rng = np.random.default_rng(seed)
    sectors = np.repeat(np.arange(n_sectors), per_sector)
    direction = rng.random((n_steps, n_sectors)) < 0.5
    agree = rng.random((n_steps, sectors.size)) < 0.9
    labels = np.where(agree, direction[:, sectors], ~direction[:, sectors]).astype(np.int8)
    signal = (2.0 * labels - 1.0) * 0.5 + rng.normal(size=labels.shape)
    # three "logits" (down, flat, up) that carry the signal and noise
    features = np.stack(
        [-signal, rng.normal(size=labels.shape), signal + 0.3 * rng.normal(size=labels.shape)],
        axis=-1,
    )
    return features, labels, sectors, signal


def _best_seconds(function, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return min(times)


def bench_map(n_steps: int, n_symbols: int, n_sectors: int, repeats: int) -> dict:
    rng = np.random.default_rng(0)
    sectors = np.repeat(np.arange(n_sectors), n_symbols // n_sectors)
    index_weights = rng.uniform(0.1, 1.0, size=n_symbols)
    mask = rng.random((n_steps, n_symbols)) >= 0.05
    features = rng.normal(size=(n_steps, n_symbols, 3))
    envelope = LowerLinearEnvelope.tangents(2.0, 10)

    built = sector_batch(mask, sectors, index_weights)
    unary_diff = rng.normal(size=built.batch.n_nodes)
    bare = _best_seconds(lambda: separable_map(unary_diff, built.batch, envelope), repeats)

    # a head fitted on a short split of the same symbols, then asked for the long one
    small_features, small_labels, _, _ = _planted(200, n_sectors, n_symbols // n_sectors, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        head = SectorMRFHead(SectorMRFHead.default_learner(n_lines=10, random_state=0)).fit(
            small_features, small_labels, sectors, index_weights
        )
    end_to_end = _best_seconds(lambda: head.predict(features, mask), repeats)
    return {
        "measurement": "map",
        "symbols": n_symbols,
        "steps": n_steps,
        "sectors": n_sectors,
        "nodes": int(built.batch.n_nodes),
        "cliques": int(built.batch.n_cliques),
        "lines": envelope.n_lines,
        "separable_map_seconds": round(bare, 3),
        "head_predict_seconds": round(end_to_end, 3),
        "target_seconds": 10.0,
    }


def bench_fit(n_steps: int, n_sectors: int, per_sector: int) -> dict:
    features, labels, sectors, signal = _planted(n_steps, n_sectors, per_sector, 2)
    test_features, test_labels, _, test_signal = _planted(n_steps, n_sectors, per_sector, 3)
    head = SectorMRFHead(SectorMRFHead.default_learner(n_lines=10, random_state=0))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        start = time.perf_counter()
        head.fit(features, labels, sectors)
        seconds = time.perf_counter() - start
    return {
        "measurement": "fit",
        "symbols": int(sectors.size),
        "steps": n_steps,
        "sectors": n_sectors,
        "lines": head.n_lines,
        "C": head.C,
        "tol": head.tol,
        "fit_seconds": round(seconds, 3),
        "converged": bool(head.converged_),
        "convergence_warnings": len(caught),
        "outer_iterations": head.n_outer_,
        "inner_iterations": head.n_inner_,
        # the latent objective (eq. 4.32) of the θ kept: CCCP keeps the lowest it reached
        "final_objective": min(
            e["latent_objective"] for e in head.history_ if "latent_objective" in e
        ),
        "active_lines": int(head.envelopes_[0].n_active),
        "test_accuracy": round(head.score(test_features, test_labels), 4),
        "test_accuracy_unary_sign": round(float(np.mean((test_signal > 0) == test_labels)), 4),
        "train_accuracy_unary_sign": round(float(np.mean((signal > 0) == labels)), 4),
        "target_seconds": 60.0,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="a tenth of the sizes")
    args = parser.parse_args()
    scale = 10 if args.quick else 1
    context = {
        "cpu_affinity": sorted(os.sched_getaffinity(0)),
        "omp_num_threads": os.environ.get("OMP_NUM_THREADS"),
    }
    print(json.dumps({**bench_map(60_000 // scale, 300, 10, args.repeats), **context}))
    print(json.dumps({**bench_fit(10_000 // scale, 4, 6), **context}))


if __name__ == "__main__":
    main()
