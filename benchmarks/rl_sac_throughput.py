"""Training throughput of SAC and SA-SAC, and what a replay-buffer checkpoint costs (JSON lines).

* ``throughput``: environment steps per second on ``--env`` (HalfCheetah-v5) with 1 env,
  1 thread and each agent's default settings (256-256 ReLU, batch 256, one gradient step per
  env step; SA-SAC: M = 4 skills, E = 40) once past ``learning_starts``. Each agent first
  learns ``--warmup`` steps (past learning starts), then ``--rounds`` rounds of ``--steps``
  steps are timed, the agents alternating in one process so that both see the same machine;
  the median is reported, with ms per step (env step + gradient step).
* ``checkpoint``: seconds to ``torch.save`` / load a full replay buffer of ``--buffer``
  transitions with the env's shapes (and SA-SAC's two skill fields), and its size.

Issue 25's targets (against Stable-Baselines3's SAC, measured separately: 57 steps/s there):
SAC ≥ 1.5 × SB3, SA-SAC ≥ 1.2 × SB3; a checkpoint < 5 % of training time.

Usage: ``python benchmarks/rl_sac_throughput.py [--env HalfCheetah-v5] [--steps 300]
[--rounds 3] [--buffer 1000000]``
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time

import numpy as np
import torch


def throughput(env_id: str, steps: int, rounds: int, warmup: int) -> None:
    from seqpgm.rl.algos import SAC, SkillActionSAC

    agents = {
        "sac": SAC(env_id, seed=0, buffer_size=warmup + steps * rounds + 10),
        "sa-sac": SkillActionSAC(env_id, seed=0, buffer_size=warmup + steps * rounds + 10),
    }
    for agent in agents.values():
        agent.learn(warmup)
    times: dict[str, list[float]] = {name: [] for name in agents}
    for _ in range(rounds):
        for name, agent in agents.items():
            start = time.perf_counter()
            agent.learn(steps, reset_num_timesteps=False)
            times[name].append(time.perf_counter() - start)
    for name, agent in agents.items():
        median = statistics.median(times[name])
        print(
            json.dumps(
                {
                    "measure": "throughput",
                    "algo": name,
                    "env": env_id,
                    "steps_per_second": round(steps / median, 1),
                    "ms_per_step": round(1000 * median / steps, 2),
                    "rounds": rounds,
                    "steps_per_round": steps,
                    "torch_threads": torch.get_num_threads(),
                }
            ),
            flush=True,
        )
        agent.close()


def checkpoint_cost(env_id: str, transitions: int) -> None:
    from seqpgm.rl.algos.off_policy import ReplayBuffer
    from seqpgm.rl.envs import make_env

    envs = make_env(env_id, 0, 1)
    obs_dim = int(np.prod(envs.single_observation_space.shape))
    action_dim = int(np.prod(envs.single_action_space.shape))
    envs.close()
    fields = {
        "obs": ((obs_dim,), np.float32),
        "action": ((action_dim,), np.float32),
        "reward": ((), np.float32),
        "next_obs": ((obs_dim,), np.float32),
        "bootstrap": ((), np.float32),
        "prev_skill": ((), np.int64),
        "skill": ((), np.int64),
    }
    buffer = ReplayBuffer(transitions, fields)
    rng = np.random.default_rng(0)
    for name, array in buffer.arrays.items():  # touch every page, as a full buffer does
        array[...] = rng.integers(0, 4, array.shape) if name.endswith("skill") else 1.0
    buffer.size = transitions
    with tempfile.TemporaryDirectory() as directory:
        path = os.path.join(directory, "buffer.pt")
        start = time.perf_counter()
        torch.save({"replay": buffer.state_dict()}, path)
        saved = time.perf_counter() - start
        size = os.path.getsize(path)
        start = time.perf_counter()
        buffer.load_state_dict(torch.load(path, weights_only=True)["replay"])
        loaded = time.perf_counter() - start
    print(
        json.dumps(
            {
                "measure": "checkpoint",
                "env": env_id,
                "transitions": transitions,
                "megabytes": round(size / 1e6, 1),
                "save_seconds": round(saved, 3),
                "load_seconds": round(loaded, 3),
            }
        ),
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="HalfCheetah-v5")
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=400)
    parser.add_argument("--buffer", type=int, default=1_000_000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    throughput(args.env, args.steps, args.rounds, args.warmup)
    checkpoint_cost(args.env, args.buffer)


if __name__ == "__main__":
    main()
