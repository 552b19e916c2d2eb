"""Training throughput of every algorithm beside PPO's, and start-up time (JSON lines).

* ``throughput``: steady-state environment steps per second on HalfCheetah-v5 with 1 env and
  each algorithm's default settings (PPO, SA, PPOC, AHP: rollout 2048, 10 epochs, minibatch
  64; DAC: 5 epochs on each of its two MDPs; OC: A2C rollouts of 5 steps, iterations of 2000
  steps). The first iteration is a warm-up and is excluded; then ``--updates`` iterations of
  each are timed, the algorithms alternating in one process so that all see the same machine;
  medians are reported. Where the time goes: the rollout and update shares, µs per
  environment step in the rollout, ms per gradient step in the update, and the raw
  environment's own steps per second.
* ``checkpoint``: what saving costs in a real ``seqpgm.rl.training.train`` run of
  ``--checkpoint-updates`` iterations (default settings), per algorithm, with a checkpoint
  after every iteration and with the default cadence (``DEFAULT_CHECKPOINT_EVERY``): seconds
  per checkpoint (the agent's state, log flush, atomic write with fsync; median) and the
  share of training time the periodic checkpoints take (the one-off saves at the end left
  out).
* ``startup``: wall time of ``seqpgm rl train --steps 1`` (imports, environment creation, one
  step, one update, the run directory) and of importing the package.

Targets: PPO ≥ 1500 steps/s here; SA, PPOC, AHP and DAC ≥ 0.8 × PPO and OC ≥ 0.5 × PPO,
measured in the same run; checkpoints < 5 % of training time at the default cadence.

Usage: ``python benchmarks/rl_throughput.py [--updates 3] [--env HalfCheetah-v5]
[--algos ppo sa oc ppoc ahp dac]``
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np


def raw_env_steps_per_second(env_id: str, steps: int = 5000) -> float:
    from seqpgm.rl.envs import make_env

    envs = make_env(env_id, 0, 1)
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(steps, 1, envs.single_action_space.shape[0]))
    start = time.perf_counter()
    for action in actions:
        envs.step(action)
    elapsed = time.perf_counter() - start
    envs.close()
    return steps / elapsed


ALGOS = ("ppo", "sa", "oc", "ppoc", "ahp", "dac")
TARGET_OVER_PPO = {"sa": 0.8, "ppoc": 0.8, "ahp": 0.8, "dac": 0.8, "oc": 0.5}


def iteration_steps(agent) -> int:
    """Environment steps of one logged update (OC: one iteration of its short rollouts)."""
    config = agent.config
    return config.rollout_length * getattr(config, "iteration_rollouts", 1)


def gradient_steps(algo: str, agent, steps: int) -> int:
    """Optimiser steps an iteration of ``steps`` environment steps takes."""
    config = agent.config
    if algo == "oc":
        return steps // config.rollout_length
    passes = 2 if algo == "dac" else 1  # DAC: its high and its low MDP
    return passes * config.epochs * math.ceil(steps / config.minibatch_size)


def throughput(env_id: str, updates: int, algos: tuple[str, ...] = ALGOS) -> list[dict]:
    """Time the algorithms' iterations alternately, so that load on the machine hits all alike."""
    from seqpgm.rl.algos import ALGORITHMS

    agents = {algo: ALGORITHMS[algo](env_id, seed=0) for algo in algos}
    stats: dict[str, list[dict[str, float]]] = {algo: [] for algo in agents}
    seconds: dict[str, list[float]] = {algo: [] for algo in agents}
    for agent in agents.values():
        agent.learn(iteration_steps(agent))  # warm-up: first allocations, lazy imports
    for _ in range(updates):
        for algo, agent in agents.items():
            start = time.perf_counter()
            agent.learn(
                iteration_steps(agent),
                callback=lambda _, s, algo=algo: stats[algo].append(dict(s)),
                reset_num_timesteps=False,
            )
            seconds[algo].append(time.perf_counter() - start)
    rows = []
    for algo, agent in agents.items():
        config = agent.config
        steps = iteration_steps(agent)
        rollout_s = float(np.median([s["rollout_seconds"] for s in stats[algo]]))
        update_s = float(np.median([s["update_seconds"] for s in stats[algo]]))
        rows.append(
            {
                "benchmark": "rl_throughput",
                "measurement": "throughput",
                "algo": algo,
                "env": env_id,
                "num_envs": 1,
                "rollout_length": config.rollout_length,
                "iteration_steps": steps,
                "epochs": config.epochs,
                "minibatch_size": config.minibatch_size,
                "timed_updates": updates,
                "steps_per_second": round(steps / float(np.median(seconds[algo])), 1),
                "rollout_seconds_per_update": round(rollout_s, 4),
                "update_seconds_per_update": round(update_s, 4),
                "rollout_share": round(rollout_s / (rollout_s + update_s), 3),
                "rollout_us_per_step": round(1e6 * rollout_s / steps, 1),
                "update_ms_per_gradient_step": round(
                    1e3 * update_s / gradient_steps(algo, agent, steps), 3
                ),
            }
        )
        agent.close()
    return rows


def checkpoint_cost(env_id: str, updates: int, algos: tuple[str, ...] = ALGOS) -> list[dict]:
    """Time every checkpoint of real training runs, at cadence 1 and the default."""
    from seqpgm.rl import training
    from seqpgm.rl.algos import ALGORITHMS

    rows = []
    original = training._save_checkpoint
    for algo in algos:
        defaults = ALGORITHMS[algo].config_class()
        rollout = defaults.rollout_length * getattr(defaults, "iteration_rollouts", 1)
        for every in (1, training.DEFAULT_CHECKPOINT_EVERY):
            seconds: list[float] = []

            def timed(*args, seconds=seconds):
                start = time.perf_counter()
                result = original(*args)
                seconds.append(time.perf_counter() - start)
                return result

            training._save_checkpoint = timed
            try:
                with tempfile.TemporaryDirectory() as tmp:
                    run = Path(tmp) / "run"
                    training.train(
                        algo,
                        env_id,
                        updates * rollout,
                        0,
                        run,
                        progress=False,
                        checkpoint_every=every,
                        echo=lambda _: None,
                    )
                    with open(run / "progress.csv", newline="") as handle:
                        sps = [
                            float(r["steps_per_second"])
                            for r in csv.DictReader(handle)
                            if r["kind"] == "update"
                        ]
            finally:
                training._save_checkpoint = original
            periodic = seconds[:-2]  # the run's end writes checkpoint.pt and final.pt once
            train_s = sum(rollout / v for v in sps)
            rows.append(
                {
                    "benchmark": "rl_throughput",
                    "measurement": "checkpoint",
                    "algo": algo,
                    "env": env_id,
                    "updates": updates,
                    "checkpoint_every": every,
                    "checkpoints": len(periodic),
                    "seconds_per_checkpoint": round(float(np.median(seconds)), 4),
                    "seconds_per_update": round(train_s / len(sps), 4),
                    "checkpoint_share_of_training": round(
                        sum(periodic) / (train_s + sum(periodic)), 4
                    ),
                    "target_share": 0.05,
                }
            )
    return rows


def startup(env_id: str) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "seqpgm",
                "rl",
                "train",
                "--env",
                env_id,
                "--steps",
                "1",
                "--out",
                f"{tmp}/run",
                "--no-progress",
            ],
            capture_output=True,
            text=True,
            check=False,
        )
        train_s = time.perf_counter() - start
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", "import seqpgm.cli"], check=True)
    import_s = time.perf_counter() - start
    return {
        "benchmark": "rl_throughput",
        "measurement": "startup",
        "env": env_id,
        "train_steps_1_seconds": round(train_s, 3),
        "import_cli_seconds": round(import_s, 3),
        "ok": proc.returncode == 0,
    }


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--updates", type=int, default=5)
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--checkpoint-updates", type=int, default=10)
    parser.add_argument(
        "--only", choices=["throughput", "checkpoint", "startup"], help="One measurement."
    )
    parser.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    args = parser.parse_args(argv)
    algos = tuple(dict.fromkeys(["ppo", *args.algos]))  # PPO is the reference of the ratios
    if args.only in (None, "checkpoint"):
        for row in checkpoint_cost(args.env, args.checkpoint_updates, algos):
            print(json.dumps(row), flush=True)
    if args.only == "checkpoint":
        return
    if args.only == "startup":
        print(json.dumps(startup(args.env)), flush=True)
        return
    raw = raw_env_steps_per_second(args.env)
    rows = {row["algo"]: row for row in throughput(args.env, args.updates, algos)}
    for row in rows.values():
        row["raw_env_steps_per_second"] = round(raw, 1)
        print(json.dumps(row), flush=True)
    ppo = rows["ppo"]["steps_per_second"]
    ratios = {algo: round(row["steps_per_second"] / ppo, 3) for algo, row in rows.items()}
    print(
        json.dumps(
            {
                "benchmark": "rl_throughput",
                "measurement": "ratio",
                "over_ppo": {a: r for a, r in ratios.items() if a != "ppo"},
                "target_over_ppo": {a: TARGET_OVER_PPO[a] for a in ratios if a != "ppo"},
                "meets_target": {
                    a: r >= TARGET_OVER_PPO[a] for a, r in ratios.items() if a != "ppo"
                },
                "target_ppo_steps_per_second": 1500,
                "meets_ppo_target": ppo >= 1500,
            }
        ),
        flush=True,
    )
    print(json.dumps(startup(args.env)), flush=True)


if __name__ == "__main__":
    sys.exit(main())
