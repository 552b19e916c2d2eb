"""One training run from a config: run directory, logs, checkpoints, resume, evaluation.

A run directory holds

* ``config.json`` — algorithm, environment, seed, steps, number of envs, hyper-parameters;
* ``progress.csv`` — one row per finished episode (``kind = episode``) and per update
  (``kind = update``) with the global step, the ``task`` (environment id), returns, lengths,
  losses, steps per second and skill entropy;
* ``skills.csv`` — (env, episode, t, skill) for every SA step, for the interpretation tools;
* ``tb/`` — TensorBoard events;
* ``checkpoint.pt`` — the latest full state, rewritten atomically after every update, from
  which ``--resume`` continues; ``checkpoints/step_N.pt`` — periodic copies;
* ``final.pt`` — the finished agent (a checkpoint; its ``"model"`` entry is the state dict).

Resuming truncates the CSV files to the sizes recorded in the checkpoint and restores every
RNG and environment state, so a run killed at any moment and resumed ends with parameters
bit-identical to a run that was never interrupted.
"""

from __future__ import annotations

import csv
import io
import json
import os
import sys
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from seqpgm._util.io import write_json
from seqpgm.errors import ConfigError, DataError, InputError

__all__ = ["RunLogger", "evaluate", "load_hparams", "train"]

PROGRESS_COLUMNS = [
    "step",
    "task",
    "kind",
    "episode_return",
    "episode_length",
    "steps_per_second",
    "policy_loss",
    "value_loss",
    "entropy",
    "skill_entropy",
    "skill_policy_loss",
    "approx_kl",
    "clip_fraction",
]
SKILL_COLUMNS = ["env", "episode", "t", "skill"]


def load_hparams(path: str | os.PathLike[str] | None) -> dict[str, Any]:
    """Hyper-parameters from a JSON or TOML file (a flat table of config fields)."""
    if path is None:
        return {}
    source = Path(path)
    try:
        text = source.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read config {source}: {exc.strerror}") from None
    try:
        data = json.loads(text) if source.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(
            f"{source} is not valid {source.suffix.lstrip('.') or 'TOML'}: {exc}"
        ) from None
    if not isinstance(data, dict):
        raise ConfigError(f"{source} must hold a table of hyper-parameters")
    return data


class RunLogger:
    """Writes progress.csv, skills.csv and TensorBoard events; shows a progress bar."""

    def __init__(
        self, run_dir: Path, task: str, total_steps: int, start_step: int, progress: bool
    ) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.task = task
        self.progress_file = open(run_dir / "progress.csv", "a", newline="", encoding="utf-8")  # noqa: SIM115
        self.skills_file = open(run_dir / "skills.csv", "a", newline="", encoding="utf-8")  # noqa: SIM115
        self.progress = csv.writer(self.progress_file)
        if self.progress_file.tell() == 0:
            self.progress.writerow(PROGRESS_COLUMNS)
        if self.skills_file.tell() == 0:
            self.skills_file.write(",".join(SKILL_COLUMNS) + "\n")
        # purge_step drops events a killed run wrote after its last checkpoint
        self.tensorboard = SummaryWriter(str(run_dir / "tb"), purge_step=start_step or None)
        self.bar = None
        if progress:
            from tqdm import tqdm

            self.bar = tqdm(
                total=total_steps,
                initial=start_step,
                unit="step",
                dynamic_ncols=True,
                file=sys.stderr,
            )
        self._last_step = start_step
        self._recent: list[float] = []

    def episode(self, step: int, env_index: int, episode_return: float, length: int) -> None:
        row = dict.fromkeys(PROGRESS_COLUMNS, "")
        row.update(
            step=step,
            task=self.task,
            kind="episode",
            episode_return=f"{episode_return:.6g}",
            episode_length=length,
        )
        self.progress.writerow(row.values())
        self.tensorboard.add_scalar("episode/return", episode_return, step)
        self.tensorboard.add_scalar("episode/length", length, step)
        self._recent = [*self._recent, episode_return][-20:]

    def update(self, step: int, stats: dict[str, float]) -> None:
        row = dict.fromkeys(PROGRESS_COLUMNS, "")
        row.update(step=step, task=self.task, kind="update")
        for key in PROGRESS_COLUMNS[5:]:
            if key in stats:
                row[key] = f"{stats[key]:.6g}"
        self.progress.writerow(row.values())
        for key, value in stats.items():
            self.tensorboard.add_scalar(f"train/{key}", value, step)
        if self.bar is not None:
            self.bar.update(step - self._last_step)
            postfix = {"steps/s": f"{stats['steps_per_second']:.0f}"}
            if self._recent:
                postfix["return(20)"] = f"{np.mean(self._recent):.1f}"
            self.bar.set_postfix(postfix)
        self._last_step = step

    def skills(self, env_index: NDArray, episode: NDArray, t: NDArray, skill: NDArray) -> None:
        buffer = io.StringIO()
        np.savetxt(buffer, np.column_stack([env_index, episode, t, skill]), fmt="%d", delimiter=",")
        self.skills_file.write(buffer.getvalue())

    def flush(self) -> dict[str, int]:
        """Flush everything; return the CSV sizes a checkpoint records."""
        self.progress_file.flush()
        self.skills_file.flush()
        self.tensorboard.flush()
        return {"progress.csv": self.progress_file.tell(), "skills.csv": self.skills_file.tell()}

    def close(self) -> None:
        self.flush()
        self.progress_file.close()
        self.skills_file.close()
        self.tensorboard.close()
        if self.bar is not None:
            self.bar.close()


@dataclass(frozen=True)
class RunSpec:
    """What ``config.json`` records about a run."""

    algo: str
    env: str
    seed: int
    steps: int
    num_envs: int
    hparams: dict[str, Any]
    snapshot_every: int

    def to_dict(self) -> dict[str, Any]:
        from seqpgm import __version__

        return {
            "algo": self.algo,
            "env": self.env,
            "seed": self.seed,
            "steps": self.steps,
            "num_envs": self.num_envs,
            "hparams": self.hparams,
            "snapshot_every": self.snapshot_every,
            "seqpgm_version": __version__,
        }


def _check_spec(algo: str, steps: int, seed: int, num_envs: int, snapshot_every: int) -> None:
    from seqpgm.rl.algos import ALGORITHMS

    if algo not in ALGORITHMS:
        raise InputError(f"algo must be one of {', '.join(ALGORITHMS)}, got {algo!r}")
    for name, value, low in (
        ("steps", steps, 1),
        ("num_envs", num_envs, 1),
        ("seed", seed, 0),
        ("snapshot_every", snapshot_every, 1),
    ):
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise InputError(f"{name} must be an integer ≥ {low}, got {value!r}")


def _prepare_run_dir(out: Path, spec: RunSpec, resume: bool) -> tuple[RunSpec, Path | None]:
    """Create or reopen the run directory; return the spec to run and the checkpoint to load."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a directory")
    config_path = out / "config.json"
    if not resume:
        if out.exists() and any(out.iterdir()):
            raise InputError(
                f"--out {out} already holds files (another run?); pass --resume to continue it "
                "or choose an empty directory"
            )
        out.mkdir(parents=True, exist_ok=True)
        write_json(config_path, spec.to_dict())
        return spec, None
    if not config_path.is_file():
        raise InputError(f"--resume: {out} holds no run (config.json is missing)")
    try:
        saved = json.loads(config_path.read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError) as exc:
        raise DataError(f"{config_path} cannot be read: {exc}") from None
    for key in ("algo", "env", "seed", "num_envs"):
        if saved.get(key) != getattr(spec, key):
            raise InputError(
                f"--resume: the run in {out} has {key} = {saved.get(key)!r}, not "
                f"{getattr(spec, key)!r}; use the same settings to continue it"
            )
    if saved.get("hparams") != spec.hparams and spec.hparams:
        raise InputError(f"--resume: the hyper-parameters differ from those of the run in {out}")
    resumed = RunSpec(
        spec.algo,
        spec.env,
        spec.seed,
        spec.steps,
        spec.num_envs,
        saved.get("hparams", {}),
        int(saved.get("snapshot_every", spec.snapshot_every)),
    )
    # (a new step count is written to config.json once the checkpoint has loaded)
    checkpoint = out / "checkpoint.pt"
    return resumed, (checkpoint if checkpoint.exists() else None)


def _resume(agent: Any, state: dict[str, Any] | None, out: Path, spec: RunSpec) -> None:
    """Load the checkpoint (if the run wrote one), then record the new step count and cut
    the logs back to the checkpoint; nothing in ``out`` changes when the load fails."""
    if state is not None:
        try:
            agent.restore(state)
        except DataError as exc:
            agent.close()
            raise DataError(f"cannot resume {out}: {exc}") from None
    config_path = out / "config.json"
    if json.loads(config_path.read_text(encoding="utf-8")).get("steps") != spec.steps:
        write_json(config_path, spec.to_dict())
    _truncate_logs(out, state.get("extra_logs", {}) if state is not None else {})


def _truncate_logs(out: Path, sizes: dict[str, int]) -> None:
    for name in ("progress.csv", "skills.csv"):
        path = out / name
        size = int(sizes.get(name, 0))
        if path.exists() and path.stat().st_size > size:
            with open(path, "r+b") as handle:
                handle.truncate(size)
        elif not path.exists() and size:
            raise DataError(f"{path} is missing; it held {size} bytes at the last checkpoint")


def train(
    algo: str,
    env: str,
    steps: int,
    seed: int,
    out: str | os.PathLike[str],
    num_envs: int = 1,
    hparams: dict[str, Any] | None = None,
    resume: bool = False,
    snapshot_every: int = 100_000,
    progress: bool = True,
) -> dict[str, Any]:
    """Train one agent and write its run directory (see the module docstring).

    Returns
    -------
    dict
        ``steps``, ``episodes``, ``final_return_20`` (mean of the last 20 training episodes)
        and ``run`` (the directory).
    """
    from seqpgm.rl.algos import ALGORITHMS
    from seqpgm.rl.algos.base import read_checkpoint

    _check_spec(algo, steps, seed, num_envs, snapshot_every)
    out = Path(out)
    spec = RunSpec(algo, env, seed, steps, num_envs, dict(hparams or {}), snapshot_every)
    # Validate the hyper-parameters before the directory is touched.
    ALGORITHMS[algo].config_class.from_dict(spec.hparams, where=f"{algo} config")
    spec, checkpoint = _prepare_run_dir(out, spec, resume)
    state = read_checkpoint(checkpoint) if checkpoint is not None else None
    try:
        agent = ALGORITHMS[algo](env, seed, num_envs, **spec.hparams)
    except Exception:
        if not resume and not state:
            # a run that could not even start leaves no half-made directory behind
            for name in ("config.json",):
                (out / name).unlink(missing_ok=True)
            if out.exists() and not any(out.iterdir()):
                out.rmdir()
        raise
    if resume:
        _resume(agent, state, out, spec)
    else:
        _truncate_logs(out, {})
    logger = RunLogger(out, env, steps, agent.num_timesteps, progress)
    (out / "checkpoints").mkdir(exist_ok=True)

    def save_checkpoint(agent_: Any, stats: dict[str, float]) -> None:
        # after every update: the state at an update boundary is all a resume needs
        data = agent_.checkpoint()
        data["extra_logs"] = logger.flush()
        _atomic_torch_save(out / "checkpoint.pt", data)
        now, before = agent_.num_timesteps, agent_.num_timesteps - int(stats["rollout_steps"])
        if now // spec.snapshot_every > before // spec.snapshot_every:
            _atomic_torch_save(out / "checkpoints" / f"step_{now}.pt", data)

    try:
        if agent.num_timesteps < steps:
            agent.learn(steps, callback=save_checkpoint, logger=logger)
        final = agent.checkpoint()
        final["extra_logs"] = logger.flush()
        _atomic_torch_save(out / "final.pt", final)
    finally:
        logger.close()
        agent.close()
    recent = agent.recent_returns
    return {
        "run": str(out),
        "steps": agent.num_timesteps,
        "episodes": int(agent._episodes_done.sum()),
        "final_return_20": float(np.mean(recent)) if recent else float("nan"),
    }


def _atomic_torch_save(path: Path, data: dict[str, Any]) -> None:
    import torch

    from seqpgm._util.io import atomic_write

    atomic_write(path, lambda tmp: torch.save(data, tmp))


def evaluate(
    run: str | os.PathLike[str],
    episodes: int = 10,
    deterministic: bool = False,
    seed_offset: int = 10_000,
) -> dict[str, Any]:
    """Run ``episodes`` fresh episodes with a run's agent (final.pt, else checkpoint.pt).

    The evaluation environment is seeded with the training seed + ``seed_offset``.

    Returns
    -------
    dict
        ``mean``, ``std``, ``returns`` and ``lengths``.
    """
    from seqpgm.rl.algos.base import OnPolicyAlgorithm
    from seqpgm.rl.envs import make_env

    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise InputError(f"episodes must be a positive integer, got {episodes!r}")
    directory = Path(run)
    if not directory.is_dir():
        raise InputError(f"--run {directory} is not a run directory")
    path = directory / "final.pt"
    if not path.exists():
        path = directory / "checkpoint.pt"
    if not path.exists():
        raise DataError(f"{directory} holds no final.pt or checkpoint.pt to evaluate")
    agent = OnPolicyAlgorithm.load(path)
    env = make_env(agent.env_id, agent.seed + seed_offset, 1)
    returns, lengths = [], []
    try:
        obs, _ = env.reset(seed=agent.seed + seed_offset)
        state = None
        total, length = 0.0, 0
        while len(returns) < episodes:
            action, state = agent.predict(obs, state, deterministic=deterministic)
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward[0])
            length += 1
            if terminated[0] or truncated[0]:
                returns.append(total)
                lengths.append(length)
                total, length, state = 0.0, 0, None
    finally:
        env.close()
        agent.close()
    return {
        "mean": float(np.mean(returns)),
        "std": float(np.std(returns)),
        "returns": returns,
        "lengths": lengths,
    }
