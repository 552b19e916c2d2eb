"""Final training returns of SA and PPO at 1M steps (long: hours; not part of CI).

For every (env, algo, seed) one run directory under ``--root`` (default ``runs/returns``) is
trained with ``seqpgm.rl.training`` (resumed if it was interrupted, skipped if finished). The
final return is the mean of the last 20 training episodes (thesis §3.1). Prints one JSON line
per finished run and one per (env, algo) with mean ± std over seeds, beside the thesis'
anchors (gym v2, SA / PPO at 1M steps).

Usage: ``python benchmarks/rl_returns.py [--envs HalfCheetah-v5 Swimmer-v5] [--seeds 3]
[--steps 1000000]``
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

import numpy as np

ANCHORS = {  # REFERENCE.md, from the author's logs (gym v2), mean ± std at 1M steps
    "HalfCheetah-v5": {"sa": "3461 ± 221", "ppo": "2858 ± 733"},
    "Swimmer-v5": {"sa": "107.7 ± 5.7", "ppo": "75.9 ± 20.8"},
}


def final_return(run: Path, window: int = 20) -> float:
    with open(run / "progress.csv", newline="", encoding="utf-8") as handle:
        rows = [r for r in csv.DictReader(handle) if r["kind"] == "episode"]
    return float(np.mean([float(r["episode_return"]) for r in rows[-window:]]))


def main(argv: list[str] | None = None) -> None:
    from seqpgm.rl.training import train

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah-v5", "Swimmer-v5"])
    parser.add_argument("--algos", nargs="+", default=["sa", "ppo"])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=1_000_000)
    parser.add_argument("--root", type=Path, default=Path("runs/returns"))
    args = parser.parse_args(argv)
    for env in args.envs:
        finals: dict[str, list[float]] = {algo: [] for algo in args.algos}
        # seeds outermost, so that a partial sweep still compares the algorithms
        for seed in range(args.seeds):
            for algo in args.algos:
                run = args.root / f"{env}-{algo}-s{seed}"
                if not (run / "final.pt").exists():
                    train(algo, env, args.steps, seed, run, resume=run.exists(), progress=False)
                value = final_return(run)
                finals[algo].append(value)
                print(
                    json.dumps(
                        {
                            "benchmark": "rl_returns",
                            "env": env,
                            "algo": algo,
                            "seed": seed,
                            "steps": args.steps,
                            "final_return_20": value,
                        }
                    ),
                    flush=True,
                )
        for algo, values in finals.items():
            print(
                json.dumps(
                    {
                        "benchmark": "rl_returns",
                        "env": env,
                        "algo": algo,
                        "seeds": len(values),
                        "mean": float(np.mean(values)),
                        "std": float(np.std(values)),
                        "thesis_anchor": ANCHORS.get(env, {}).get(algo),
                    }
                ),
                flush=True,
            )


if __name__ == "__main__":
    sys.exit(main())
