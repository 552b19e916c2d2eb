"""What a sweep is made of: the runs of a grid, each one directory under the sweep's ``--out``.

A part of seqpgm that offers sweeps (:mod:`seqpgm.sweep.rl`; a market adapter would be the
second) turns its config file into a :class:`SweepPlan`: the runs, checked against each other
and against what ``--out`` already holds, and how to read a run's results for the summary. The
engine (:mod:`seqpgm.sweep.engine`) knows runs only through this contract.
"""

from __future__ import annotations

import os
import re
import tomllib
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from seqpgm.errors import ConfigError

__all__ = [
    "SWEEP_DIR", "SweepPlan", "SweepRun", "read_sweep_config", "run_name", "sweep_run_dirs",
]  # fmt: skip

SWEEP_DIR = ".sweep"
"""The sweep's own files under ``--out``: ``summary.json``, ``logs/``, the lock. Hidden, so that
``--out/*`` names the run directories only (``seqpgm rl table runs/mujoco/*``)."""


@dataclass(frozen=True)
class SweepRun:
    """One run of a sweep.

    Attributes
    ----------
    name : str
        The run's directory name under ``--out`` (see :func:`run_name`).
    target : str
        ``"module:function"`` that a worker calls as ``function(run_dir, echo, **arguments)``
        to train the run to its end, resuming it when ``run_dir`` holds one (``echo(line)``
        writes to the run's log). It must be importable where the worker runs (every Ray
        node), leave a finished run as it is, and raise
        :class:`~seqpgm.errors.InterruptedRunError` when SIGINT / SIGTERM stopped it after
        saving.
    arguments : mapping
        Keyword arguments of ``target``: plain, picklable values.
    cpus : int
        CPU cores the run keeps busy (its Ray ``num_cpus`` request).
    finished : bool
        Whether ``--out`` already holds the run trained to its end; such runs are skipped.
    """

    name: str
    target: str
    arguments: Mapping[str, Any]
    cpus: int = 1
    finished: bool = False


@dataclass(frozen=True)
class SweepPlan:
    """The runs of a sweep and how to read their results.

    Attributes
    ----------
    runs : list of SweepRun
        In the order they start.
    result_columns : tuple of str
        The result columns of the summary, e.g. ``("steps", "final_return")``.
    read_results : callable
        ``read_results(run_dir)``: the values of ``result_columns`` for a run directory (None
        where a value is not known yet); runs in the sweep's process.
    source : str
        The config file the plan came from, for the summary.
    """

    runs: list[SweepRun]
    result_columns: tuple[str, ...]
    read_results: Callable[[Path], dict[str, Any]]
    source: str = ""


_UNSAFE = re.compile(r"[^A-Za-z0-9._+-]+")


def run_name(*parts: str) -> str:
    """A readable directory name from the values that identify a run, joined by ``_``.

    Characters other than letters, digits and ``. _ + -`` become ``-`` (so ``dmc:cheetah/run``
    gives ``dmc-cheetah-run``): ``run_name("HalfCheetah-v5", "sa", "s0")`` is
    ``"HalfCheetah-v5_sa_s0"``.
    """
    return "_".join(_UNSAFE.sub("-", part).strip("-") for part in parts)


def read_sweep_config(path: str | Path) -> dict[str, Any]:
    """The tables of a TOML sweep config.

    Raises
    ------
    ConfigError
        When the file cannot be read or is not valid TOML (the message names the file).
    """
    source = Path(path)
    if source.suffix != ".toml":
        raise ConfigError(f"sweep config {source} must be a .toml file")
    try:
        text = source.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"cannot read sweep config {source}: {exc.strerror}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source} is not valid TOML: {exc}") from None


def check_run_fits(
    run_dir: Path,
    differ: Mapping[str, tuple[Any, Any]],
    length: str,
    saved_length: int,
    length_now: int,
) -> None:
    """Refuse a run directory that holds another run: settings ``differ`` (name → (the run's
    value, the config's)), or a longer one (``length``, e.g. "steps", may only grow)."""
    if differ:
        shown = ", ".join(
            f"{key} = {saved!r} (the config: {given!r})" for key, (saved, given) in differ.items()
        )
        raise ConfigError(
            f"{run_dir} is a run of other settings: {shown}; use another --out, or move the "
            "run away"
        )
    if saved_length > length_now:
        raise ConfigError(
            f"{run_dir} was planned for {saved_length} {length}, the config gives "
            f"{length_now}; {length} may only grow"
        )


def run_config(run_dir: Path) -> Path | None:
    """The ``config.json`` of the run in ``run_dir``; None where no run began there (no
    directory, or an empty one a worker made before it stopped). Anything else in the way —
    a file, or files without a config.json — is refused."""
    if not run_dir.exists():
        return None
    if not run_dir.is_dir():
        raise ConfigError(f"{run_dir} is in the way of a run of the sweep and not a directory")
    config_path = run_dir / "config.json"
    if not config_path.is_file():
        if any(run_dir.iterdir()):
            raise ConfigError(
                f"{run_dir} holds files but no config.json: it is not a run; move it away"
            )
        return None
    return config_path


def sweep_run_dirs(paths: Iterable[str | os.PathLike[str]]) -> list[Path]:
    """``paths`` with each sweep directory (one holding ``.sweep/`` and no run of its own)
    replaced by its run directories, in name order, and likewise each directory of runs (no
    run of its own, run directories in it: ``evidence/table31``, a sweep's runs copied);
    other paths are kept as they are.

    So ``seqpgm market table runs/t52`` reads what ``seqpgm market table runs/t52/*`` does, and
    ``seqpgm rl table runs/mujoco`` what ``… runs/mujoco/*`` does.
    """
    expanded = []
    for path in map(Path, paths):
        if (path / SWEEP_DIR).is_dir() and not (path / "config.json").exists():
            expanded += sorted(p for p in path.iterdir() if p.is_dir() and p.name != SWEEP_DIR)
        elif (
            path.is_dir()
            and not (path / "config.json").exists()
            and (runs := sorted(p for p in path.iterdir() if (p / "config.json").is_file()))
        ):
            expanded += runs
        else:
            expanded.append(path)
    return expanded
