"""What a worker does with one run, on either backend: lock the run directory, call the run's
target, and report how it ended as a small dict (never an exception)."""

from __future__ import annotations

import importlib
import os
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import Any

from seqpgm.errors import InterruptedRunError, SeqpgmError
from seqpgm.sweep._locks import wait_for_lock
from seqpgm.sweep.plan import SweepRun

__all__ = ["LOCK_WAIT_S", "execute"]

LOCK_WAIT_S = 120.0
"""How long a worker waits for a run directory that another process holds: a run whose sweep
was killed stops itself at its next update (its worker watches the sweep), which takes seconds
on the tasks of the thesis; a run that is still held after this is reported as failed."""

_MAX_ERROR_CHARS = 2000


def execute(run: SweepRun, run_dir: str, log_path: str, attempt: int) -> dict[str, Any]:
    """Train ``run`` in ``run_dir`` in this process; what happened, for the sweep's record.

    Parameters
    ----------
    run : SweepRun
        The run; ``run.target`` is imported and called as ``target(run_dir, echo,
        **run.arguments)``.
    run_dir, log_path : str
        Absolute paths (a Ray worker may run elsewhere) of the run directory and of the log
        that receives the run's notes and, if it fails, its traceback.
    attempt : int
        1 for the first try in this sweep call, 2 for the retry.

    Returns
    -------
    dict
        ``status``: ``"finished"`` (trained to its end), ``"interrupted"`` (SIGINT / SIGTERM
        stopped it after a checkpoint) or ``"failed"``; ``error``: the message when it did not
        finish; ``retry``: whether another try could help (False for an error in the user's
        input, which would fail the same way); ``wall_s``: seconds it took here.
    """
    started = time.monotonic()
    outcome = _execute(run, run_dir, log_path, attempt)
    outcome["wall_s"] = time.monotonic() - started
    return outcome


def _execute(run: SweepRun, run_dir: str, log_path: str, attempt: int) -> dict[str, Any]:
    with open(log_path, "a", encoding="utf-8", buffering=1) as log:
        stamp = datetime.now().isoformat(timespec="seconds")
        log.write(f"== {run.name}: attempt {attempt}, {stamp}, pid {os.getpid()} ==\n")

        def echo(message: str) -> None:
            log.write(f"{message}\n")

        try:
            with _run_directory_lock(Path(run_dir)):
                module_name, _, function_name = run.target.partition(":")
                target = getattr(importlib.import_module(module_name), function_name)
                target(Path(run_dir), echo, **run.arguments)
        except (InterruptedRunError, KeyboardInterrupt) as exc:
            # KeyboardInterrupt: a second signal, which stops a run at once (its last
            # checkpoint stays); either way the run resumes on the next call
            why = str(exc) or "stopped at once by a signal; its last checkpoint stays"
            echo(f"stopped: {why}")
            return {"status": "interrupted", "error": why, "retry": False}
        except SeqpgmError as exc:
            echo(f"error: {exc}")
            return {"status": "failed", "error": _short(str(exc)), "retry": False}
        except Exception as exc:
            log.write(traceback.format_exc())
            return {
                "status": "failed",
                "error": _short(f"{type(exc).__name__}: {exc}"),
                "retry": True,
            }
        echo("finished")
        return {"status": "finished", "error": None, "retry": False}


def _short(message: str) -> str:
    return message if len(message) <= _MAX_ERROR_CHARS else message[:_MAX_ERROR_CHARS] + " …"


@contextmanager
def _run_directory_lock(run_dir: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on the run directory, so that two processes never train one
    run: a worker left over from a killed sweep and the worker of the next call, or two sweeps
    over one ``--out``. The lock goes with the process, however it ends."""
    run_dir.mkdir(parents=True, exist_ok=True)  # an empty directory is a new run's to fill
    descriptor = os.open(run_dir, os.O_RDONLY)
    try:
        wait_for_lock(
            descriptor,
            LOCK_WAIT_S,
            f"{run_dir} is held by another process (a run of another sweep, or of a killed one "
            "that did not stop)",
        )
        yield
    finally:
        os.close(descriptor)
