"""RL sweeps: env × algo × seed grids of ``seqpgm rl train`` runs (``seqpgm rl sweep``).

The config (``experiments/mujoco.toml`` is one)::

    [grid]                      # required
    envs = ["HalfCheetah-v5", "dmc:cheetah/run"]
    algos = ["ppo", "sa"]
    seeds = [0, 1, 2]
    steps = 1_000_000
    snapshot_every = 100_000    # optional, as `rl train --snapshot-every`
    checkpoint_every = 5        # optional, as `rl train --checkpoint-every`

    [num_envs]                  # optional: parallel environments per env (default 1)
    "HalfCheetah-v5" = 4

    [num_envs_by_algo]          # optional: per algorithm, overriding [num_envs]
    ppo = 1

    [seeds_by_algo]             # optional: per algorithm, instead of grid.seeds
    ppo = [0, 1, 2]

    [hparams]                   # optional: hyper-parameters of every algorithm …
    rollout_length = 2048
    [hparams.sa]                # … and of one, overriding them
    num_skills = 4

An entry of ``algos`` may name a preset of :mod:`seqpgm.rl.presets` as ``ALGO+PRESET``
(``"sa+author"``, ``"dac+upstream"``): the algorithm with the preset's settings (under
``[hparams]``'s) and env counts (under ``[num_envs_by_algo]``'s, over ``[num_envs]``'s); the
other tables key it by the whole entry (``[hparams."sa+author"]``).

A run is named ``ENV_ENTRY_sSEED`` (``HalfCheetah-v5_sa_s0``, ``Swimmer-v5_sa+author_s1``,
``dmc-cheetah-run_ppo_s1``) and is an ordinary ``rl train`` run directory; runs start seed by
seed, then env by env in the order given, so that a grid stopped early has every (env, entry)
pair at least once.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from seqpgm._util.keys import check_known_keys
from seqpgm.errors import ConfigError, SeqpgmError
from seqpgm.rl.presets import PRESETS, preset_settings
from seqpgm.sweep.plan import (
    SweepPlan,
    SweepRun,
    check_run_fits,
    read_sweep_config,
    run_config,
    run_name,
)

__all__ = ["plan_rl_sweep", "read_rl_results", "train_run"]

_TABLES = ("grid", "num_envs", "num_envs_by_algo", "seeds_by_algo", "hparams")
_GRID_REQUIRED = ("envs", "algos", "seeds", "steps")
_RESULT_COLUMNS = ("steps", "episodes", "final_return")
_LAST_EPISODES = 20  # the final return of tables 3.1-3.2: the mean of the last 20 episodes


def plan_rl_sweep(config: Path, out: Path) -> SweepPlan:
    """The checked runs of an RL sweep config for the sweep directory ``out``.

    Every algorithm's hyper-parameters are checked against its config class and every env id
    is built once, so a typo anywhere in the grid is refused before any run starts; a run
    directory that ``out`` already holds must be a run of the same settings.

    Raises
    ------
    ConfigError
        Naming the file, the table and the key or value that is wrong, or the run directory
        that does not match the config.
    """
    from seqpgm.rl.training import DEFAULT_CHECKPOINT_EVERY

    # the defaults of `rl train`, written into each run's arguments so that a run found in
    # --out can be compared with the config
    defaults = {"snapshot_every": 100_000, "checkpoint_every": DEFAULT_CHECKPOINT_EVERY}
    tables = read_sweep_config(config)
    where = str(config)
    check_known_keys(tables, _TABLES, f"{where}: tables", what="table")
    grid = _table(tables, "grid", where, required=True)
    missing = [key for key in _GRID_REQUIRED if key not in grid]
    if missing:
        raise ConfigError(
            f"{where}: [grid] needs {', '.join(missing)} (a list of each, steps: an int)"
        )
    check_known_keys(grid, [*_GRID_REQUIRED, *defaults], f"{where}: [grid]")
    envs = _names(grid["envs"], f"{where}: grid.envs")
    entries = _algos(grid["algos"], f"{where}: grid.algos")
    seeds = _seeds(grid["seeds"], f"{where}: grid.seeds")
    seeds_by_algo = _table(tables, "seeds_by_algo", where)
    check_known_keys(seeds_by_algo, entries, f"{where}: [seeds_by_algo]", what="grid name")
    entry_seeds = {
        entry: _seeds(seeds_by_algo[entry], f"{where}: seeds_by_algo.{entry!r}")
        if entry in seeds_by_algo
        else seeds
        for entry in entries
    }
    steps = _positive_int(grid["steps"], f"{where}: grid.steps")
    every = {
        key: _positive_int(grid.get(key, value), f"{where}: grid.{key}")
        for key, value in defaults.items()
    }
    num_envs = _per_name(tables, "num_envs", envs, where)
    num_envs_by_algo = _per_name(tables, "num_envs_by_algo", entries, where)
    hparams = _hparams(tables, entries, where)
    _check_distinct_names(envs, where)
    _check_envs(envs, where)

    runs = []
    all_seeds = sorted({seed for values in entry_seeds.values() for seed in values})
    for seed in all_seeds:
        for env in envs:
            for entry in entries:
                if seed not in entry_seeds[entry]:
                    continue
                algo, preset = split_entry(entry)
                entry_hparams, entry_envs = dict(hparams[entry]), num_envs.get(env, 1)
                if preset is not None:
                    preset_hparams, entry_envs = preset_settings(preset, algo, env)
                    entry_hparams = {**preset_hparams, **entry_hparams}
                arguments = {
                    "algo": algo,
                    "env": env,
                    "seed": seed,
                    "steps": steps,
                    "num_envs": num_envs_by_algo.get(entry, entry_envs),
                    "hparams": entry_hparams,
                    "preset": preset,
                    **every,
                }
                name = run_name(env, entry, f"s{seed}")
                finished = _existing_run(out / name, arguments)
                threads = int(entry_hparams.get("num_threads", 1))
                cpus = max(arguments["num_envs"], threads)
                runs.append(SweepRun(name, f"{__name__}:train_run", arguments, cpus, finished))
    return SweepPlan(runs, _RESULT_COLUMNS, read_rl_results, source=where)


def train_run(run_dir: Path, echo: Callable[[str], None], **arguments: Any) -> None:
    """A sweep worker's target: train (or resume) the run in ``run_dir`` to its end.

    ``arguments`` are those of :func:`seqpgm.rl.training.train`: algo, env, seed, steps,
    num_envs, hparams, snapshot_every, checkpoint_every. A run found finished (by another
    sweep, since this one was planned) is left as it is.
    """
    from seqpgm.rl.training import train

    if _finished(run_dir, arguments["steps"]):
        echo(f"{run_dir} is finished already")
        return
    resume = (run_dir / "config.json").is_file()
    summary = train(out=run_dir, resume=resume, progress=False, echo=echo, **arguments)
    echo(
        f"{summary['steps']} steps, {summary['episodes']} episodes, mean return of the last "
        f"{summary['final_return_episodes']} episodes {summary['final_return_20']:.2f}"
    )


def read_rl_results(run_dir: Path) -> dict[str, Any]:
    """``steps`` (the last step in progress.csv), ``episodes`` (finished training episodes)
    and ``final_return`` (the mean return of the last 20 of them; None before the first)."""
    path = run_dir / "progress.csv"
    if not path.is_file():
        return {"steps": 0, "episodes": 0, "final_return": None}
    steps, returns = 0, []
    try:
        with open(path, newline="", encoding="utf-8") as handle:
            for row in csv.DictReader(handle):
                steps = int(row["step"])
                if row["kind"] == "episode":
                    returns.append(float(row["episode_return"]))
    except (OSError, KeyError, ValueError, csv.Error) as exc:
        raise SeqpgmError(f"{path} cannot be read: {exc!r}") from None
    recent = returns[-_LAST_EPISODES:]
    final = math.fsum(recent) / len(recent) if recent else None
    return {"steps": steps, "episodes": len(returns), "final_return": final}


def _table(tables: dict[str, Any], name: str, where: str, required: bool = False) -> dict[str, Any]:
    if name not in tables:
        if required:
            raise ConfigError(f"{where} has no [{name}] table (envs, algos, seeds, steps)")
        return {}
    table = tables[name]
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: {name} must be a table ([{name}]), got {table!r}")
    return table


def _names(values: Any, where: str) -> list[str]:
    if (
        not isinstance(values, list)
        or not values
        or not all(isinstance(v, str) and v for v in values)
    ):
        raise ConfigError(f"{where} must be a non-empty list of names, got {values!r}")
    twice = sorted({v for v in values if values.count(v) > 1})
    if twice:
        raise ConfigError(f"{where} lists {', '.join(map(repr, twice))} more than once")
    return list(values)


def split_entry(entry: str) -> tuple[str, str | None]:
    """(algorithm, preset or None) of a grid entry ``ALGO`` or ``ALGO+PRESET``."""
    algo, _, preset = entry.partition("+")
    return algo, preset or None


def _algos(values: Any, where: str) -> list[str]:
    from seqpgm.rl._registry import ALGORITHM_PATHS

    entries = _names(values, where)
    check_known_keys([split_entry(e)[0] for e in entries], ALGORITHM_PATHS, where, "algorithm")
    for entry in entries:
        algo, preset = split_entry(entry)
        if preset is not None:
            check_known_keys([preset], PRESETS, f"{where}: {entry!r}", what="preset")
            try:
                preset_settings(preset, algo, "")
            except ConfigError as exc:
                raise ConfigError(f"{where}: {entry!r}: {exc}") from None
    return entries


def _seeds(values: Any, where: str) -> list[int]:
    from seqpgm.rl.envs.make import SEED_LIMIT

    ok = (
        isinstance(values, list)
        and values
        and all(
            isinstance(v, int) and not isinstance(v, bool) and 0 <= v < SEED_LIMIT for v in values
        )
    )
    if not ok:
        raise ConfigError(
            f"{where} must be a non-empty list of integers in [0, 2**32), got {values!r}"
        )
    if len(set(values)) != len(values):
        raise ConfigError(f"{where} lists a seed more than once: {values!r}")
    return list(values)


def _positive_int(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ConfigError(f"{where} must be an integer ≥ 1, got {value!r}")
    return value


def _per_name(tables: dict[str, Any], name: str, valid: list[str], where: str) -> dict[str, int]:
    """A table of positive ints keyed by the grid's envs or algos (a key outside the grid is a
    typo, not a setting to ignore)."""
    table = _table(tables, name, where)
    check_known_keys(table, valid, f"{where}: [{name}]", what="grid name")
    return {key: _positive_int(value, f"{where}: {name}.{key!r}") for key, value in table.items()}


def _hparams(tables: dict[str, Any], entries: list[str], where: str) -> dict[str, dict[str, Any]]:
    """Each grid entry's hyper-parameters: [hparams]'s plain keys, then its own sub-table
    (keyed by the entry, ``[hparams."sa+author"]`` for a preset's); checked, with the preset's
    settings under them, against the algorithm's config class."""
    from seqpgm.rl._registry import ALGORITHM_PATHS
    from seqpgm.rl.algos import ALGORITHMS

    table = _table(tables, "hparams", where)
    tabled = set(ALGORITHM_PATHS) | set(entries)
    shared = {key: value for key, value in table.items() if key not in tabled}
    for key, value in shared.items():
        if isinstance(value, dict):
            check_known_keys([key], entries, f"{where}: [hparams.{key}]", what="grid entry")
    by_entry = {key: value for key, value in table.items() if key in tabled}
    check_known_keys(by_entry, entries, f"{where}: [hparams] sub-tables", what="entry of the grid")
    merged = {}
    for entry in entries:
        own = by_entry.get(entry, {})
        if not isinstance(own, dict):
            raise ConfigError(
                f"{where}: hparams.{entry} must be a table ([hparams.{entry}]), got {own!r}"
            )
        values = {**shared, **own}
        algo, preset = split_entry(entry)
        checked = {**preset_settings(preset, algo, "")[0], **values} if preset else values
        ALGORITHMS[algo].config_class.from_dict(
            checked, where=f"{where}: hyper-parameters of {entry}"
        )
        merged[entry] = values
    return merged


def _check_envs(envs: list[str], where: str) -> None:
    """Build each env once (a second or so each), so that an unknown id fails the sweep up
    front; a transfer id (``dmc-transfer:PAIR``) is checked as its two tasks."""
    from seqpgm.rl.envs import make_env
    from seqpgm.rl.envs.transfer import is_transfer_id, transfer_pair

    for env_id in envs:
        try:
            tasks = transfer_pair(env_id) if is_transfer_id(env_id) else (env_id,)
            for task in tasks:
                make_env(task, 0, 1).close()
        except SeqpgmError as exc:
            raise ConfigError(f"{where}: grid.envs: {exc}") from None


def _check_distinct_names(envs: list[str], where: str) -> None:
    """Two env ids that differ only in characters a directory name cannot hold would share
    their runs' directories."""
    seen: dict[str, str] = {}
    for env in envs:
        name = run_name(env)
        if name in seen:
            raise ConfigError(
                f"{where}: envs {seen[name]!r} and {env!r} give the same run directory names "
                f"({name}_…); keep one of them"
            )
        seen[name] = env


_COMPARED = ("algo", "env", "seed", "num_envs", "snapshot_every", "checkpoint_every", "preset")


def _existing_run(run_dir: Path, arguments: dict[str, Any]) -> bool:
    """Whether the run is finished already; a directory that holds another run (different
    settings), or files that are not a run, is refused."""
    from seqpgm.rl.algos import ALGORITHMS

    config_path = run_config(run_dir)
    if config_path is None:
        return False
    try:
        saved = json.loads(config_path.read_text(encoding="utf-8"))
        # older runs lack "preset": they ran none
        differ = [key for key in _COMPARED if saved.get(key) != arguments[key]]
        config_class = ALGORITHMS[arguments["algo"]].config_class
        if not differ and config_class.from_dict(saved["hparams"] or {}).to_dict() != (
            config_class.from_dict(arguments["hparams"]).to_dict()
        ):
            differ.append("hparams")
        saved_steps = saved["steps"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ConfigError(f"{config_path} cannot be read as a run's config: {exc!r}") from None
    check_run_fits(
        run_dir,
        {key: (saved.get(key), arguments[key]) for key in differ},
        "steps",
        saved_steps,
        arguments["steps"],
    )
    return _finished(run_dir, arguments["steps"])


def _finished(run_dir: Path, steps: int) -> bool:
    """``final.pt`` is there and the run's config.json planned at least ``steps``."""
    if not (run_dir / "final.pt").is_file():
        return False
    saved = json.loads((run_dir / "config.json").read_text(encoding="utf-8"))
    return int(saved["steps"]) >= steps
