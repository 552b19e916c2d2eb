"""Learning on the checkerboards of thesis §4.4: accuracy, iterations, time (JSON lines).

One object per board kind, with both methods' test accuracy (on a fresh board) and train
accuracy (on the training board, as the author scored), mean ± std over seeds, CCCP outer and
cutting-plane inner iterations, fit seconds and active lines, next to the thesis' figures and
the accuracy of the labellings that need no learning (one colour, each square's majority or
minority colour), and the targets:

* monotonous: both methods ≥ 99.5 % test accuracy, LSSVM ≤ 3 active lines, LSSVM fit ≤ 10 s;
* uniform and banded (fig. 4.11 as described and as the author generated it): over 5 seeds,
  LSSVM's mean accuracy ≥ SSVM's (the thesis' headline claim).

Usage: ``python benchmarks/mrf_learning.py [--seeds 5] [--kinds monotonous uniform ...]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys

from seqpgm.mrf.datasets import CHECKERBOARD_KINDS
from seqpgm.mrf.experiments import run_checkerboard

# Thesis §4.4.2-4.4.4: iterations (LSSVM outer / inner, SSVM), active lines, "recovered" share.
THESIS = {
    "monotonous": {
        "lssvm": {"n_outer": 2, "n_inner": 47, "active_lines": 2, "accuracy": "100 %"},
        "ssvm": {"n_inner": 27, "active_lines": 10, "accuracy": "100 %"},
    },
    "unbalanced": {
        "lssvm": {"n_inner": 89, "active_lines": 2, "accuracy": "45-50 % recovered"},
        "ssvm": {"n_inner": 10, "active_lines": 10, "accuracy": "45-50 % recovered"},
    },
    "uniform": {
        "lssvm": {"n_outer": 2, "n_inner": 129, "accuracy": "45-50 % recovered"},
        "ssvm": {"n_inner": 75, "accuracy": "25-30 % recovered"},
    },
}
THESIS["banded"] = THESIS["uniform"]  # the same figure 4.11, as the author generated the board


def _brief(summary: dict) -> dict:
    return {
        key: {"mean": round(value["mean"], 4), "std": round(value["std"], 4)}
        for key, value in summary.items()
    }


def measure(kind: str, seeds: int) -> dict:
    results = run_checkerboard(kind, ("lssvm", "ssvm"), seeds, echo=lambda line: None)
    summary = results["summary"]
    row = {
        "benchmark": "mrf_learning",
        "kind": kind,
        "seeds": seeds,
        "lssvm": _brief(summary["lssvm"]),
        "ssvm": _brief(summary["ssvm"]),
        "per_seed_test_accuracy": {
            method: [r["test_accuracy"] for r in results["runs"] if r["method"] == method]
            for method in ("lssvm", "ssvm")
        },
        "per_seed_train_accuracy": {
            method: [r["train_accuracy"] for r in results["runs"] if r["method"] == method]
            for method in ("lssvm", "ssvm")
        },
        "reference_mean": {
            board: {
                key: round(statistics.fmean(r[board][key] for r in results["reference"]), 4)
                for key in results["reference"][0][board]
            }
            for board in ("train", "test")
        },
        "thesis": THESIS[kind],
    }
    lssvm_runs = [r for r in results["runs"] if r["method"] == "lssvm"]
    ssvm_runs = [r for r in results["runs"] if r["method"] == "ssvm"]
    if kind == "monotonous":
        row["targets"] = {
            "both_accuracy_ge_99.5": all(r["test_accuracy"] >= 0.995 for r in results["runs"]),
            "lssvm_active_lines_le_3": all(r["active_lines"] <= 3 for r in lssvm_runs),
            "lssvm_fit_le_10s": all(r["fit_seconds"] <= 10.0 for r in lssvm_runs),
        }
    if kind in ("uniform", "banded"):
        lssvm_mean = summary["lssvm"]["test_accuracy"]["mean"]
        ssvm_mean = summary["ssvm"]["test_accuracy"]["mean"]
        row["targets"] = {
            "lssvm_mean_accuracy_ge_ssvm": lssvm_mean >= ssvm_mean,
            "seeds_lssvm_better": sum(
                a["test_accuracy"] > b["test_accuracy"]
                for a, b in zip(lssvm_runs, ssvm_runs, strict=True)
            ),
            "seeds_tied": sum(
                a["test_accuracy"] == b["test_accuracy"]
                for a, b in zip(lssvm_runs, ssvm_runs, strict=True)
            ),
        }
    return row


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument(
        "--kinds",
        nargs="+",
        default=list(CHECKERBOARD_KINDS),
        choices=list(CHECKERBOARD_KINDS),
    )
    args = parser.parse_args(argv)
    for kind in args.kinds:
        print(json.dumps(measure(kind, args.seeds)), flush=True)


if __name__ == "__main__":
    sys.exit(main())
