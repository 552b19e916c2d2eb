"""The local backend: each run in its own spawned process, at most ``workers`` at once.

For one machine and CI only; more machines are Ray's (:mod:`seqpgm.sweep._ray`). A process per
run (not a pool of long-lived workers) means a run that crashes or is killed takes nothing else
down, and its death is seen at once through the process sentinel.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection, wait
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

from seqpgm.sweep.plan import SweepRun

__all__ = ["LocalBackend"]

_STOP_GRACE_S = 60.0
"""How long :meth:`LocalBackend.close` waits for runs to save and stop before it kills them."""
_BLAS_THREADS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")


@dataclass
class _Child:
    run: SweepRun
    process: BaseProcess
    results: Connection
    started: float


class LocalBackend:
    """Runs on this machine, one spawned process each.

    Parameters
    ----------
    workers : int
        Runs at once.
    """

    def __init__(self, workers: int) -> None:
        self.workers = workers
        self._context = multiprocessing.get_context("spawn")  # no forked torch / MuJoCo state
        self._children: dict[int, _Child] = {}

    def has_room(self) -> bool:
        return len(self._children) < self.workers

    def running(self) -> int:
        return len(self._children)

    def start(self, run: SweepRun, run_dir: Path, log_path: Path, attempt: int) -> None:
        receive, send = self._context.Pipe(duplex=False)
        process = self._context.Process(
            target=_child_main,
            args=(run, str(run_dir), str(log_path), attempt, send, os.getpid()),
            name=f"seqpgm-sweep {run.name}",
        )
        process.start()
        send.close()  # the child holds the only writer: EOF when it dies
        self._children[process.sentinel] = _Child(run, process, receive, time.monotonic())

    def wait(self, timeout: float) -> list[tuple[SweepRun, dict[str, Any]]]:
        """The runs that ended within ``timeout`` seconds, each with its outcome (see
        :func:`seqpgm.sweep._worker.execute`; ``"died"`` when the process ended without one)."""
        ended = []
        for sentinel in wait(list(self._children), timeout):
            child = self._children.pop(sentinel)  # type: ignore[arg-type]
            child.process.join()
            try:  # poll() is also true at the end of the pipe of a process that never wrote
                outcome = child.results.recv() if child.results.poll() else _death(child.process)
            except EOFError:
                outcome = _death(child.process)
            child.results.close()
            outcome.setdefault("wall_s", time.monotonic() - child.started)
            ended.append((child.run, outcome))
        return ended

    def stop_all(self) -> None:
        """Ask every running run to save a checkpoint and stop (SIGTERM, as ``rl train`` takes
        it)."""
        for child in self._children.values():
            if child.process.pid is not None and child.process.is_alive():
                os.kill(child.process.pid, signal.SIGTERM)

    def close(self) -> list[tuple[SweepRun, dict[str, Any]]]:
        """End what still runs: a second SIGTERM (a run then stops at once, keeping its last
        checkpoint), then SIGKILL for a process that outlives the grace period; the outcomes
        of the runs it ended, as :meth:`wait` gives them."""
        self.stop_all()
        deadline = time.monotonic() + _STOP_GRACE_S
        for child in self._children.values():
            child.process.join(max(0.0, deadline - time.monotonic()))
            if child.process.is_alive():
                child.process.kill()
                child.process.join()
        return self.wait(timeout=0)


def _death(process: BaseProcess) -> dict[str, Any]:
    code = process.exitcode
    if code is not None and code < 0:
        how = f"killed by {signal.Signals(-code).name}"
    else:
        how = f"exited with status {code} without reporting"
    return {"status": "died", "error": f"its worker process {how}", "retry": True}


def _child_main(
    run: SweepRun,
    run_dir: str,
    log_path: str,
    attempt: int,
    results: Connection,
    sweep_pid: int,
) -> None:
    """The spawned process of one run."""
    # Its own process group: Ctrl-C at the terminal reaches the sweep only, which passes one
    # SIGTERM on; a run that got both would take the second as "stop at once".
    os.setpgrp()
    for name in _BLAS_THREADS:
        os.environ[name] = "1"  # torch's threads are the run's num_threads (1 by default)
    with open(log_path, "a", encoding="utf-8") as log:
        # whatever the run or its env workers print (warnings, a segfault's trace) lands here
        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(log.fileno(), 1)
        os.dup2(log.fileno(), 2)
    threading.Thread(target=_stop_when_orphaned, args=(sweep_pid,), daemon=True).start()

    from seqpgm.sweep._worker import execute

    outcome = execute(run, run_dir, log_path, attempt)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # the run is over: a late stop changes nothing
    with contextlib.suppress(BrokenPipeError):  # the sweep is gone: the next call reads the run
        results.send(outcome)
    results.close()


def _stop_when_orphaned(sweep_pid: int) -> None:
    """SIGTERM this process (checkpoint and stop) once the sweep is gone, e.g. killed with
    SIGKILL, so that no run goes on training unwatched into the next call's directories."""
    while os.getppid() == sweep_pid:
        time.sleep(1.0)
    os.kill(os.getpid(), signal.SIGTERM)
