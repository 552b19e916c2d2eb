"""One training run from a config: run directory, logs, checkpoints, resume, evaluation.

A run directory holds

* ``config.json`` — algorithm, environment, seed, steps, number of envs, every hyper-parameter
  of the algorithm's config (defaults included, so that a run reads the same under any later
  version of the code), checkpoint cadence, and whether a resume is exact
  (``exact_resume``, with ``resume_note`` saying why not);
* ``progress.csv`` — one row per finished episode (``kind = episode``) and per update
  (``kind = update``) with the global step, the ``task`` (environment id), returns, lengths,
  and a column for every statistic the algorithm's update returns, named as the algorithm
  names it (DAC's ``high_value_loss`` and ``low_value_loss``, OC's ``termination_rate``, …);
* ``skills.csv`` — (env, episode, t, skill) for every step of a hierarchical agent (SA and
  the option baselines, which add ``termination``: 1 where the option was chosen anew), for
  the interpretation tools (PPO's holds the header only);
* ``tb/`` — TensorBoard events;
* ``checkpoint.pt`` — the latest full state, rewritten atomically every ``checkpoint_every``
  updates, on SIGINT / SIGTERM and at the end, from which ``--resume`` continues;
  ``checkpoints/step_N.pt`` — copies kept every ``snapshot_every`` steps;
* ``final.pt`` — the finished agent (a checkpoint; its ``"model"`` entry is the state dict).

A transfer run (``--env dmc-transfer:NAME``, thesis §3.2) trains its first half on the pair's
first task and its second half on the second (:mod:`seqpgm.rl.envs.transfer`); the ``task``
column of ``progress.csv`` says which, and a resume continues in whichever half it stopped.

``--resume`` reads the run's settings from ``config.json``, truncates the CSV files to the
sizes recorded in the checkpoint and restores every RNG. For gymnasium MuJoCo envs and
dm_control tasks it restores the environments' state too, so a run killed at any moment (even
by SIGKILL) and resumed from its last checkpoint ends bit-identical to a run that was never
interrupted. Any other task resumes with fresh episodes from the saved agent, normaliser and
RNG streams; the run says so when it starts and in ``config.json``.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import shlex
import signal
import sys
import tomllib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

from seqpgm._util.io import write_json
from seqpgm.errors import ConfigError, DataError, InputError, InterruptedRunError
from seqpgm.rl.envs.transfer import TransferPair, is_transfer_id, switch_step, transfer_pair

if TYPE_CHECKING:
    from seqpgm._util.interrupt import StopRequest
    from seqpgm.rl.algos.base import OnPolicyAlgorithm

__all__ = [
    "DEFAULT_CHECKPOINT_EVERY",
    "EVAL_MODES",
    "RunLogger",
    "eval_mode",
    "evaluate",
    "load_hparams",
    "train",
]

PROGRESS_COLUMNS = ["step", "task", "kind", "episode_return", "episode_length"]
"""The columns of every ``progress.csv``; each algorithm's update statistics follow them, one
column each, named as the algorithm names them
(:meth:`~seqpgm.rl.algos.base.OnPolicyAlgorithm.progress_stats`)."""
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


def _header(path: Path) -> list[str]:
    """The column names in the first line of a CSV file."""
    with open(path, newline="", encoding="utf-8") as handle:
        header = next(csv.reader(handle), None)
    if not header or header[: len(PROGRESS_COLUMNS)] != PROGRESS_COLUMNS:
        raise DataError(f"{path} does not start with the columns {', '.join(PROGRESS_COLUMNS)}")
    return header


class RunLogger:
    """Writes progress.csv, skills.csv and TensorBoard events; shows a progress bar."""

    def __init__(
        self,
        run_dir: Path,
        task: str,
        total_steps: int,
        start_step: int,
        progress: bool,
        skill_columns: list[str] | None = None,
        stat_columns: tuple[str, ...] = ("steps_per_second",),
    ) -> None:
        from torch.utils.tensorboard import SummaryWriter

        self.task = task
        self.progress_file = open(run_dir / "progress.csv", "a", newline="", encoding="utf-8")  # noqa: SIM115
        self.skills_file = open(run_dir / "skills.csv", "a", newline="", encoding="utf-8")  # noqa: SIM115
        self.progress = csv.writer(self.progress_file)
        if self.progress_file.tell() == 0:
            self.columns = [*PROGRESS_COLUMNS, *stat_columns]
            self.progress.writerow(self.columns)
        else:  # a resumed run keeps the columns it started with
            self.columns = _header(run_dir / "progress.csv")
        if self.skills_file.tell() == 0:
            self.skills_file.write(",".join(skill_columns or SKILL_COLUMNS) + "\n")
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
        row = dict.fromkeys(self.columns, "")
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
        row = dict.fromkeys(self.columns, "")
        row.update(step=step, task=self.task, kind="update")
        for key in self.columns[len(PROGRESS_COLUMNS) :]:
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

    def skills(
        self,
        env_index: NDArray,
        episode: NDArray,
        t: NDArray,
        skill: NDArray,
        termination: NDArray | None = None,
    ) -> None:
        columns = [env_index, episode, t, skill]
        if termination is not None:
            columns.append(termination)
        buffer = io.StringIO()
        np.savetxt(buffer, np.column_stack(columns), fmt="%d", delimiter=",")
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


DEFAULT_CHECKPOINT_EVERY = 5
"""Updates between rewrites of ``checkpoint.pt``: saving then costs < 1 % of training time with
the default settings (``benchmarks/rl_throughput.py`` measures it), and a run killed with
SIGKILL loses at most this many updates."""

_DEFAULTS: dict[str, Any] = {
    "algo": "sa",
    "steps": 1_000_000,
    "seed": 0,
    "num_envs": 1,
    "snapshot_every": 100_000,
    "checkpoint_every": DEFAULT_CHECKPOINT_EVERY,
    "preset": None,
}
# what config.json records about a run, besides the step count and the hyper-parameters
_FIXED = ("algo", "env", "seed", "num_envs", "snapshot_every", "checkpoint_every", "preset")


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
    checkpoint_every: int
    exact_resume: bool = True
    resume_note: str | None = None
    preset: str | None = None

    def to_dict(self) -> dict[str, Any]:
        from seqpgm import __version__

        return {
            "algo": self.algo,
            "env": self.env,
            "seed": self.seed,
            "steps": self.steps,
            "num_envs": self.num_envs,
            "preset": self.preset,
            "hparams": self.hparams,
            "snapshot_every": self.snapshot_every,
            "checkpoint_every": self.checkpoint_every,
            "exact_resume": self.exact_resume,
            "resume_note": self.resume_note,
            "seqpgm_version": __version__,
        }


def _check_spec(spec: RunSpec) -> None:
    from seqpgm.rl._registry import ALGORITHM_PATHS

    if spec.algo not in ALGORITHM_PATHS:
        raise InputError(f"algo must be one of {', '.join(ALGORITHM_PATHS)}, got {spec.algo!r}")
    if not isinstance(spec.env, str) or not spec.env:
        raise InputError(f"env must be a gymnasium id or dmc:domain/task, got {spec.env!r}")
    for name, low in (
        ("steps", 1),
        ("num_envs", 1),
        ("seed", 0),
        ("snapshot_every", 1),
        ("checkpoint_every", 1),
    ):
        value = getattr(spec, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < low:
            raise InputError(f"{name} must be an integer ≥ {low}, got {value!r}")


def _new_spec(given: dict[str, Any], hparams: dict[str, Any], out: Path) -> RunSpec:
    """The spec of a new run: the options given, defaults for the rest."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a directory")
    if out.exists() and any(out.iterdir()):
        raise InputError(
            f"--out {out} already holds files (another run?); pass --resume to continue it "
            "or choose an empty directory"
        )
    if given["env"] is None:
        raise InputError("--env is required for a new run (only --resume reads it from the run)")
    values = {key: _DEFAULTS[key] if given[key] is None else given[key] for key in _DEFAULTS}
    if values["preset"] is not None:  # the preset fills what the run does not set itself
        from seqpgm.rl.presets import preset_settings

        preset_hparams, preset_envs = preset_settings(
            values["preset"], values["algo"], given["env"]
        )
        hparams = {**preset_hparams, **hparams}
        if given["num_envs"] is None:
            values["num_envs"] = preset_envs
    return RunSpec(env=given["env"], hparams=dict(hparams), **values)


def _saved_spec(out: Path) -> RunSpec:
    """The spec in a run's config.json (older runs lack the newer keys: defaults)."""
    config_path = out / "config.json"
    if not out.is_dir():
        raise InputError(f"--resume: {out} is not a run directory")
    if not config_path.is_file():
        raise InputError(f"--resume: {out} holds no run (config.json is missing)")
    try:
        saved = json.loads(config_path.read_text(encoding="utf-8"))
        return RunSpec(
            algo=saved["algo"],
            env=saved["env"],
            seed=saved["seed"],
            steps=saved["steps"],
            num_envs=saved["num_envs"],
            hparams=dict(saved.get("hparams") or {}),
            snapshot_every=saved.get("snapshot_every", _DEFAULTS["snapshot_every"]),
            checkpoint_every=saved.get("checkpoint_every", DEFAULT_CHECKPOINT_EVERY),
            exact_resume=saved.get("exact_resume", True),
            resume_note=saved.get("resume_note"),
            preset=saved.get("preset"),
        )
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise DataError(f"{config_path} cannot be read as a run's config: {exc!r}") from None


def _resumed_spec(saved: RunSpec, given: dict[str, Any], hparams: dict[str, Any]) -> RunSpec:
    """The saved spec, with a larger step count if one is given; options that contradict the
    run are refused, naming both values."""
    from seqpgm.rl.algos import ALGORITHMS

    for key in _FIXED:
        if given[key] is not None and given[key] != getattr(saved, key):
            raise InputError(
                f"--resume: the run has {key} = {getattr(saved, key)!r}, the command gives "
                f"{given[key]!r}; leave the option out (the run's own value is used) or start "
                "a new run"
            )
    steps = saved.steps if given["steps"] is None else given["steps"]
    if is_transfer_id(saved.env) and steps != saved.steps:
        raise InputError(
            f"--resume: the transfer run {saved.env} has steps = {saved.steps} (its switch is "
            f"at step {switch_step(saved.steps)}); a transfer run's length cannot change"
        )
    if isinstance(steps, int) and not isinstance(steps, bool) and steps < saved.steps:
        raise InputError(
            f"--resume: the run has steps = {saved.steps}, the command gives {steps}; steps may "
            "only grow"
        )
    if hparams:
        config_class = ALGORITHMS[saved.algo].config_class
        where = f"{saved.algo} config"
        run_values = config_class.from_dict(saved.hparams, where=where).to_dict()
        new_values = config_class.from_dict(hparams, where=where).to_dict()
        for key in hparams:
            if new_values[key] != run_values[key]:
                raise InputError(
                    f"--resume: the run has {key} = {run_values[key]!r}, the config gives "
                    f"{new_values[key]!r}; hyper-parameters cannot change within a run"
                )
    return dataclasses.replace(saved, steps=steps)


def _restore_run(
    agent: OnPolicyAlgorithm, state: dict[str, Any] | None, out: Path, spec: RunSpec
) -> None:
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
        write_json(config_path, spec.to_dict())  # only ever to a larger run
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


def _to_stderr(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


def train(
    algo: str | None = None,
    env: str | None = None,
    steps: int | None = None,
    seed: int | None = None,
    out: str | os.PathLike[str] | None = None,
    num_envs: int | None = None,
    hparams: dict[str, Any] | None = None,
    resume: bool = False,
    snapshot_every: int | None = None,
    progress: bool = True,
    checkpoint_every: int | None = None,
    echo: Callable[[str], None] = _to_stderr,
    preset: str | None = None,
) -> dict[str, Any]:
    """Train one agent and write its run directory (see the module docstring).

    Parameters
    ----------
    algo, env, steps, seed, num_envs, snapshot_every, checkpoint_every
        The run's settings. A new run needs ``env``; the others default to ``"sa"``,
        1 000 000 steps, seed 0, 1 env, a kept snapshot every 100 000 steps and a checkpoint
        every :data:`DEFAULT_CHECKPOINT_EVERY` updates. With ``resume`` every setting left as
        None is the run's own (from its ``config.json``); one that contradicts it is an
        InputError naming both values, and ``steps`` may only grow.
    out : path
        The run directory: empty or absent for a new run.
    hparams : dict, optional
        Fields of the algorithm's config (see :func:`load_hparams`); with ``resume``, those
        given must equal the run's.
    preset : str, optional
        A named preset of :mod:`seqpgm.rl.presets` (``"author"`` for SA, ``"upstream"`` for
        the baselines): its settings, and its env count where ``num_envs`` is None, under
        those of ``hparams``; recorded in ``config.json`` (a resume keeps it).
    resume : bool
        Continue the run in ``out`` from its last checkpoint.
    progress : bool
        Show a progress bar on stderr.
    echo : callable
        Receives the run's notes, once each: where a resume picked up, and for tasks whose
        state cannot be captured, that resuming starts fresh episodes (stderr by default).

    Returns
    -------
    dict
        ``algo``, ``env``, ``steps``, ``episodes``, ``final_return_20`` (mean return of the
        last 20 training episodes, or of all of them when fewer finished; NaN when none did),
        ``final_return_episodes`` (how many episodes that mean is over), ``exact_resume``
        and ``run`` (the directory).

    Raises
    ------
    InterruptedRunError
        On SIGINT (Ctrl-C) or SIGTERM: the run saves a checkpoint at the end of the update in
        progress and stops; ``seqpgm rl train --out RUN --resume`` continues it.
    """
    from seqpgm._util.interrupt import stop_requests
    from seqpgm.rl.algos import ALGORITHMS
    from seqpgm.rl.algos.base import read_checkpoint

    if out is None:
        raise InputError("out (the run directory) is required")
    out = Path(out)
    given = {
        "algo": algo,
        "env": env,
        "steps": steps,
        "seed": seed,
        "num_envs": num_envs,
        "snapshot_every": snapshot_every,
        "checkpoint_every": checkpoint_every,
        "preset": preset,
    }
    hparams = dict(hparams or {})
    spec = _resumed_spec(_saved_spec(out), given, hparams) if resume else None
    spec = spec or _new_spec(given, hparams, out)
    _check_spec(spec)
    # Everything that can be refused is refused before the directory is touched.
    resolved = ALGORITHMS[spec.algo].config_class.from_dict(
        spec.hparams, where=f"{spec.algo} config"
    )
    if not resume:  # config.json records every setting, defaults included
        spec = dataclasses.replace(spec, hparams=resolved.to_dict())
    pair = transfer_pair(spec.env) if is_transfer_id(spec.env) else None
    checkpoint = out / "checkpoint.pt"
    state = read_checkpoint(checkpoint) if resume and checkpoint.exists() else None
    task = _task_to_start(spec, pair, state, checkpoint)
    agent = ALGORITHMS[spec.algo](task, spec.seed, spec.num_envs, **spec.hparams)
    if resume:
        _restore_run(agent, state, out, spec)
        picked = f"at step {agent.num_timesteps} of {spec.steps}" if state else "from step 0"
        fresh = "" if agent.exact_env_state or state is None else " with fresh episodes"
        echo(f"resuming {out} {picked}{fresh}")
    else:
        spec = dataclasses.replace(
            spec, exact_resume=agent.exact_env_state, resume_note=_resume_note(agent)
        )
        out.mkdir(parents=True, exist_ok=True)
        write_json(out / "config.json", spec.to_dict())
        if spec.resume_note:
            echo(f"note: {spec.resume_note}")
    with stop_requests() as stop:
        interrupted = _run(agent, spec, out, progress, stop)
    if interrupted is not None:
        raise InterruptedRunError(
            f"interrupted at step {interrupted} — resume with: seqpgm rl train --out "
            f"{shlex.quote(str(out))} --resume",
            stop.signal_number or signal.SIGINT,
        )
    recent = agent.recent_returns
    return {
        "run": str(out),
        "algo": spec.algo,
        "env": spec.env,
        "steps": agent.num_timesteps,
        "episodes": int(agent._episodes_done.sum()),
        "final_return_20": float(np.mean(recent)) if recent else float("nan"),
        "final_return_episodes": len(recent),
        "exact_resume": agent.exact_env_state,
    }


def _task_to_start(
    spec: RunSpec, pair: TransferPair | None, state: dict[str, Any] | None, checkpoint: Path
) -> str:
    """The task the agent is made on: the run's env, or a transfer run's first task, or the
    task its checkpoint was written on."""
    if pair is None:
        return spec.env
    if state is None:
        return pair.first
    task = state.get("env_id")
    if task not in pair:
        raise DataError(
            f"{checkpoint} was written on {task!r}, which is not a task of {spec.env} "
            f"({pair.first} → {pair.second})"
        )
    return str(task)


def _resume_note(agent: OnPolicyAlgorithm) -> str | None:
    """What config.json and the log say about a task whose state cannot be captured."""
    if agent.exact_env_state:
        return None
    return (
        f"exact resume is not possible for {agent.env_state_note}; the run trains and saves "
        "as usual, and a resume starts fresh episodes from the saved agent, normaliser and "
        "RNG streams (bit-identical resume needs a gymnasium MuJoCo env or a dmc: task)"
    )


def _run(
    agent: OnPolicyAlgorithm, spec: RunSpec, out: Path, progress: bool, stop: StopRequest
) -> int | None:
    """Train to ``spec.steps`` with checkpoints; the step where a stop request ended it, or
    None when it ran to the end (``final.pt`` written)."""
    terminations = getattr(agent, "termination_field", None) is not None
    columns = SKILL_COLUMNS + (["termination"] if terminations else [])
    logger = RunLogger(
        out,
        agent.env_id,
        spec.steps,
        agent.num_timesteps,
        progress,
        columns,
        agent.progress_stats(),
    )
    (out / "checkpoints").mkdir(exist_ok=True)

    def save(name: str) -> dict[str, Any]:
        return _save_checkpoint(agent, logger, out / name)

    def after_update(agent_: OnPolicyAlgorithm, stats: dict[str, float]) -> bool:
        # the state at an update boundary is all a resume needs
        now, before = agent_.num_timesteps, agent_.num_timesteps - int(stats["rollout_steps"])
        snapshot = now // spec.snapshot_every > before // spec.snapshot_every
        stopping = stop.signal_number is not None
        if stopping or snapshot or agent_.num_updates % spec.checkpoint_every == 0:
            data = save("checkpoint.pt")
            if snapshot:
                _atomic_torch_save(out / "checkpoints" / f"step_{now}.pt", data)
        return not stopping

    try:
        if stop.signal_number is not None:
            return agent.num_timesteps
        for end, task in _segments(spec):
            if agent.num_timesteps >= end:  # a part done before a resume
                continue
            if task is not None and agent.env_id != task:  # a transfer run's switch
                agent.switch_task(task)
                logger.task = task
            agent.learn(
                end - agent.num_timesteps,
                callback=after_update,
                logger=logger,
                reset_num_timesteps=False,
            )
            if agent.num_timesteps < end:  # stopped by a signal
                return agent.num_timesteps
        save("checkpoint.pt")  # a later, longer resume continues from the end
        save("final.pt")
    finally:
        logger.close()
        agent.close()
    return None


def _segments(spec: RunSpec) -> list[tuple[int, str | None]]:
    """(step at which it ends, task) of each part of a run; the task is None for a run on one
    env, and a transfer run has two parts that meet at its switch step."""
    if not is_transfer_id(spec.env):
        return [(spec.steps, None)]
    pair = transfer_pair(spec.env)
    return [(switch_step(spec.steps), pair.first), (spec.steps, pair.second)]


def _save_checkpoint(agent: OnPolicyAlgorithm, logger: RunLogger, path: Path) -> dict[str, Any]:
    """The agent's checkpoint with the log sizes it belongs to, written atomically."""
    data = agent.checkpoint()
    data["extra_logs"] = logger.flush()
    _atomic_torch_save(path, data)
    return data


def _atomic_torch_save(path: Path, data: dict[str, Any]) -> None:
    import torch

    from seqpgm._util.io import atomic_write

    atomic_write(path, lambda tmp: torch.save(data, tmp))


EVAL_MODES: dict[str, tuple[bool, bool]] = {
    "sampled": (False, False),
    "mean_action": (True, False),
    "deterministic": (True, True),
}
"""How an evaluation acts, as (mean actions, most likely skills): "sampled" as in training;
"mean_action": sampled skills (and option terminations) with mean actions; "deterministic":
the most likely skills with mean actions. For a flat agent (PPO) the last two are the same.
SA's skill policy may spread its probability over skills it switches between from step to
step, which its decoder then relies on: its argmax can be far worse than its samples
(docs/reproduction.md), so which mode a figure uses is always said."""


def eval_mode(mode: str | bool) -> tuple[bool, bool]:
    """(mean actions, most likely skills) of an :data:`EVAL_MODES` name; True is
    "deterministic" and False "sampled" (the older ``deterministic`` flag)."""
    if isinstance(mode, bool):
        mode = "deterministic" if mode else "sampled"
    if mode not in EVAL_MODES:
        raise InputError(f"mode must be one of {', '.join(EVAL_MODES)}, got {mode!r}")
    return EVAL_MODES[mode]


def evaluate(
    run: str | os.PathLike[str],
    episodes: int = 10,
    deterministic: bool = False,
    seed_offset: int = 10_000,
    mode: str | None = None,
) -> dict[str, Any]:
    """Run ``episodes`` fresh episodes with a run's agent (final.pt, else checkpoint.pt).

    The evaluation environment and the agent's sampling (``predict_generator``) are seeded
    with the training seed + ``seed_offset``, so an evaluation is a function of the run and
    these arguments. ``mode`` (one of :data:`EVAL_MODES`) says how the agent acts; None is
    "deterministic" where ``deterministic``, else "sampled".

    Returns
    -------
    dict
        ``mean``, ``std``, ``returns``, ``lengths``, ``mode`` and, for a hierarchical agent,
        ``skill_durations``: the lengths of its runs of one skill (consecutive steps with the
        same skill or option, within an episode), and ``skill_use``: the share of steps of
        each skill (None for a flat agent).
    """
    _check_episodes(episodes)
    directory = Path(run)
    if not directory.is_dir():
        raise InputError(f"--run {directory} is not a run directory")
    name = mode if mode is not None else ("deterministic" if deterministic else "sampled")
    eval_mode(name)
    skills: list[NDArray[np.int64]] = []
    returns, lengths, _ = _run_episodes(
        _latest_agent_file(directory), episodes, name, seed_offset, on_state=skills.append
    )
    durations, use = _skill_runs(skills, lengths)
    return {
        "mean": float(np.mean(returns)),
        "std": float(np.std(returns)),
        "returns": returns,
        "lengths": lengths,
        "mode": name,
        "skill_durations": durations,
        "skill_use": use,
    }


def _skill_runs(
    states: list[Any], lengths: list[int]
) -> tuple[list[int] | None, list[float] | None]:
    """The lengths of the runs of one skill within each episode, and each skill's share of
    the steps, from the per-step states ``predict`` returned (None for a flat agent)."""
    if not states or states[0] is None:
        return None, None
    skills = np.concatenate([np.asarray(state).reshape(-1) for state in states])
    durations: list[int] = []
    start = 0
    for length in lengths:
        episode = skills[start : start + length]
        start += length
        change = np.flatnonzero(np.diff(episode)) + 1
        edges = np.concatenate([[0], change, [episode.size]])
        durations.extend(np.diff(edges).tolist())
    counts = np.bincount(skills, minlength=int(skills.max()) + 1)
    return durations, (counts / counts.sum()).tolist()


def _check_episodes(episodes: int) -> None:
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise InputError(f"episodes must be a positive integer, got {episodes!r}")


def _latest_agent_file(directory: Path) -> Path:
    """The run's finished agent (final.pt), else its latest checkpoint (checkpoint.pt)."""
    for name in ("final.pt", "checkpoint.pt"):
        if (directory / name).exists():
            return directory / name
    raise DataError(f"{directory} holds no final.pt or checkpoint.pt to evaluate")


def _run_episodes(
    agent_file: Path,
    episodes: int,
    deterministic: bool | str,
    seed_offset: int,
    before_step: Callable[[Any], None] | None = None,
    on_state: Callable[[Any], None] | None = None,
) -> tuple[list[float], list[int], int]:
    """The evaluation loop of :func:`evaluate`, shared with the analysis tools.

    Loads the agent in ``agent_file``, seeds a fresh single (synchronous) env and the agent's
    ``predict_generator`` with its seed + ``seed_offset``, and runs ``episodes`` episodes,
    acting as ``deterministic`` says (a bool, or an :data:`EVAL_MODES` name).
    ``before_step(env)`` sees the vector env before every step (its state is the one the
    agent acts on); ``on_state(state)`` every state ``predict`` returns (a hierarchical
    agent's skills). Returns the episode returns, their lengths and the agent's step count.
    """
    from seqpgm.rl.algos.base import OnPolicyAlgorithm
    from seqpgm.rl.envs import make_env

    _check_episodes(episodes)
    mean_actions, likely_skills = eval_mode(deterministic)
    agent = OnPolicyAlgorithm.load(agent_file)
    agent.predict_generator.manual_seed(agent.seed + seed_offset)
    env = make_env(agent.env_id, agent.seed + seed_offset, 1)
    returns, lengths = [], []
    try:
        obs, _ = env.reset(seed=agent.seed + seed_offset)
        state = None
        total, length = 0.0, 0
        while len(returns) < episodes:
            action, state = agent.predict(
                obs, state, deterministic=mean_actions, deterministic_skills=likely_skills
            )
            if on_state is not None:
                on_state(state)
            if before_step is not None:
                before_step(env)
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
    return returns, lengths, agent.num_timesteps
