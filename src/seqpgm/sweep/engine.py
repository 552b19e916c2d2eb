"""Run a sweep's plan on a backend: skip finished runs, resume the others, retry a run whose
worker died once, stop cleanly on SIGINT / SIGTERM, and record every run.

The engine is the same for every part of seqpgm: a planner (e.g.
:func:`seqpgm.sweep.rl.plan_rl_sweep`) turns a config into a :class:`~seqpgm.sweep.plan.SweepPlan`
and the engine never looks inside a run. Backends: ``local`` (a process per run on this
machine, :mod:`seqpgm.sweep._local`) and ``ray`` (a Ray task per run, :mod:`seqpgm.sweep._ray`).
"""

from __future__ import annotations

import errno
import fcntl
import os
import signal
import threading
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from datetime import datetime
from pathlib import Path
from typing import Any, Protocol

from seqpgm.errors import InputError, InterruptedRunError, SeqpgmError
from seqpgm.sweep.plan import SWEEP_DIR, SweepPlan, SweepRun
from seqpgm.sweep.summary import RunRecord, format_table, write_summary

__all__ = ["BACKENDS", "Planner", "check_backend_options", "default_workers", "run_sweep"]

BACKENDS = ("local", "ray")

Planner = Callable[[Path, Path], SweepPlan]
"""``planner(config, out)``: the checked plan of a config for the sweep directory ``out``."""

_POLL_S = 0.5  # how often the loop looks at signals while runs go on


class _Backend(Protocol):
    def has_room(self) -> bool: ...

    def running(self) -> int: ...

    def start(self, run: SweepRun, run_dir: Path, log_path: Path, attempt: int) -> None: ...

    def wait(self, timeout: float) -> list[tuple[SweepRun, dict[str, Any]]]: ...

    def stop_all(self) -> None: ...

    def close(self) -> list[tuple[SweepRun, dict[str, Any]]]: ...


def default_workers() -> int:
    """The cores this process may use: the local backend's runs at once by default."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS has no affinity masks
        return os.cpu_count() or 1


def check_backend_options(backend: str, workers: int | None, address: str | None) -> None:
    """Refuse a backend, ``--workers`` or ``--address`` that cannot work, before any planning.

    Raises
    ------
    InputError
        For an unknown backend, ``workers`` < 1, an ``address`` with the local backend, or an
        address that is not of a Ray cluster's form.
    DependencyError
        For ``--backend ray`` without Ray installed.
    """
    if backend not in BACKENDS:
        raise InputError(f"--backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
    if workers is not None and (
        isinstance(workers, bool) or not isinstance(workers, int) or workers < 1
    ):
        raise InputError(f"--workers must be an integer ≥ 1 (runs at once), got {workers!r}")
    if backend == "local" and address is not None:
        raise InputError("--address names a Ray cluster; it needs --backend ray")
    if backend == "ray":
        from seqpgm.sweep._ray import check_address, import_ray

        import_ray()
        if address is not None:
            check_address(address)


def run_sweep(
    config: str | os.PathLike[str],
    out: str | os.PathLike[str],
    planner: Planner,
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    echo: Callable[[str], None] = print,
) -> list[RunRecord]:
    """Train every run of a sweep config to its end, one directory each under ``out``.

    Everything that can be refused (options, the config, every run of it, what ``out`` holds)
    is refused before the first run starts. Runs that ``out`` holds finished are skipped,
    unfinished ones resume from their checkpoints; a run whose worker dies or fails with an
    unexpected error is retried once. SIGINT / SIGTERM asks every running run to save a
    checkpoint and stop (a second signal stops them at once); calling again with the same
    arguments finishes the grid.

    Parameters
    ----------
    config : path
        The sweep config (TOML), read by ``planner``.
    out : path
        The sweep directory: absent, empty, or one this config's sweep wrote; it holds one
        directory per run and ``.sweep/`` (``summary.json``, ``logs/RUN.log``).
    planner : callable
        ``planner(config, out)`` → :class:`~seqpgm.sweep.plan.SweepPlan`.
    backend : {"local", "ray"}
        ``local``: a process per run on this machine, ``workers`` at once (default: one per
        core). ``ray``: a Ray task per run, with the run's CPU request, on the cluster at
        ``address`` or on a local Ray instance; ``workers`` caps the runs in flight.
    echo : callable
        Receives the progress lines and the closing table.

    Returns
    -------
    list of RunRecord
        One per run, in the plan's order (also written to ``out/.sweep/summary.json``).

    Raises
    ------
    InterruptedRunError
        When SIGINT / SIGTERM stopped the sweep (after the summary is written).
    SeqpgmError
        When runs failed or died twice (after the summary is written), and for bad input.
    """
    check_backend_options(backend, workers, address)
    out = Path(out)
    plan = planner(Path(config), out)
    _check_out(out, plan)
    state = out.resolve() / SWEEP_DIR
    (state / "logs").mkdir(parents=True, exist_ok=True)
    records = {
        run.name: RunRecord(
            run.name, str(out.resolve() / run.name), "done" if run.finished else "not started"
        )
        for run in plan.runs
    }
    todo = [run for run in plan.runs if not run.finished]
    echo(
        f"sweep of {len(plan.runs)} runs from {plan.source or config}: "
        f"{len(plan.runs) - len(todo)} finished already, {len(todo)} to train on the "
        f"{backend} backend"
    )
    started_at = datetime.now().isoformat(timespec="seconds")
    with _sweep_lock(state):
        stopped_by = None
        if todo:
            runner = _make_backend(backend, workers, address)
            stopped_by = _drive(runner, todo, records, out.resolve(), state, echo)
        for run in plan.runs:
            records[run.name].results = _read_results(plan, out / run.name)
        ordered = [records[run.name] for run in plan.runs]
        about = {
            "config": plan.source or str(config),
            "backend": backend,
            "address": address,
            "started": started_at,
            "ended": datetime.now().isoformat(timespec="seconds"),
            "stopped_by": signal.Signals(stopped_by).name if stopped_by else None,
        }
        write_summary(state / "summary.json", ordered, about)
    echo(format_table(ordered, plan.result_columns).rstrip("\n"))
    echo(f"summary: {state / 'summary.json'}")
    _raise_for_unfinished(ordered, stopped_by, state)
    return ordered


def _make_backend(backend: str, workers: int | None, address: str | None) -> _Backend:
    if backend == "ray":
        from seqpgm.sweep._ray import RayBackend

        return RayBackend(workers, address)
    from seqpgm.sweep._local import LocalBackend

    return LocalBackend(workers or default_workers())


def _drive(
    runner: _Backend,
    todo: list[SweepRun],
    records: dict[str, RunRecord],
    root: Path,
    state: Path,
    echo: Callable[[str], None],
) -> int | None:
    """Start runs while the backend has room until every one ended; the signal that stopped
    the sweep, if one did."""
    from seqpgm._util.interrupt import stop_requests

    queue = deque(todo)
    stopping = False
    with stop_requests() as stop:
        try:
            while queue or runner.running():
                if stop.signal_number is not None and not stopping:
                    stopping = True
                    queue.clear()
                    echo(
                        f"{stop.signal_name}: asking {runner.running()} running run(s) to save "
                        "a checkpoint and stop (a second signal stops them at once)"
                    )
                    runner.stop_all()
                while queue and runner.has_room():
                    run = queue.popleft()
                    record = records[run.name]
                    record.attempts += 1
                    record.status = "running"
                    runner.start(run, root / run.name, _log_path(state, run), record.attempts)
                    echo(f"started {run.name} (attempt {record.attempts})")
                for run, outcome in runner.wait(_POLL_S):
                    if _record(records[run.name], outcome, stopping, state, echo):
                        queue.appendleft(run)
        except KeyboardInterrupt:  # the second signal: the runs stop at once
            for record in records.values():
                if record.status == "running":
                    record.status = "interrupted"
            return stop.signal_number or signal.SIGINT
        finally:
            with _signals_ignored():  # closing is bounded; a third signal must not cut it short
                for run, outcome in runner.close():
                    _record(records[run.name], outcome, True, state, echo)
        return stop.signal_number


@contextmanager
def _signals_ignored() -> Iterator[None]:
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {sig: signal.signal(sig, signal.SIG_IGN) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _record(
    record: RunRecord,
    outcome: dict[str, Any],
    stopping: bool,
    state: Path,
    echo: Callable[[str], None],
) -> bool:
    """Note how an attempt ended; whether to try the run again."""
    record.wall_s += float(outcome.get("wall_s", 0.0))
    record.error = outcome.get("error")
    status = outcome["status"]
    if status == "died" and stopping:
        status = "interrupted"  # killed while stopping: its last checkpoint stays
    record.status = status
    log = state / "logs" / f"{record.name}.log"
    if (
        status in ("died", "failed")
        and outcome.get("retry")
        and record.attempts < 2
        and not stopping
    ):
        _append(log, f"== the sweep: {record.error}; retrying once ==")
        echo(f"{record.name} {status}: {record.error}; retrying it once (log: {log})")
        record.status = "not started"
        return True
    if status in ("died", "failed"):
        _append(log, f"== the sweep: {status}: {record.error} ==")
        echo(f"{record.name} {status}: {record.error} (log: {log})")
    else:
        echo(f"{record.name} {status} in {float(outcome.get('wall_s', 0.0)):.1f} s")
    return False


def _log_path(state: Path, run: SweepRun) -> Path:
    return state / "logs" / f"{run.name}.log"


def _append(path: Path, line: str) -> None:
    with open(path, "a", encoding="utf-8") as log:
        log.write(line + "\n")


def _read_results(plan: SweepPlan, run_dir: Path) -> dict[str, Any]:
    empty = dict.fromkeys(plan.result_columns)
    if not run_dir.is_dir():
        return empty
    try:
        return {**empty, **plan.read_results(run_dir)}
    except SeqpgmError:  # a run that never wrote its logs has no results yet
        return empty


def _check_out(out: Path, plan: SweepPlan) -> None:
    """``out`` must hold nothing but this sweep's runs and its ``.sweep`` directory."""
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a directory")
    if not out.exists():
        return
    names = {run.name for run in plan.runs} | {SWEEP_DIR}
    foreign = sorted(entry.name for entry in out.iterdir() if entry.name not in names)
    if foreign:
        shown = ", ".join(foreign[:5]) + (
            f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
        )
        raise InputError(
            f"--out {out} holds {shown}, which {'is' if len(foreign) == 1 else 'are'} not a run "
            "of this sweep; give an empty directory, or the one this config's sweep wrote"
        )


@contextmanager
def _sweep_lock(state: Path) -> Iterator[None]:
    """One sweep per directory at a time (the lock ends with the process, however it ends)."""
    with open(state / "lock", "a", encoding="utf-8") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            if exc.errno not in (errno.EAGAIN, errno.EACCES):
                raise
            raise InputError(
                f"another sweep is running in {state.parent}; wait for it or stop it first"
            ) from None
        handle.truncate(0)
        handle.write(f"{os.getpid()}\n")
        handle.flush()
        yield


def _raise_for_unfinished(records: list[RunRecord], stopped_by: int | None, state: Path) -> None:
    if stopped_by is not None:
        left = sum(r.status not in ("done", "finished") for r in records)
        raise InterruptedRunError(
            f"sweep stopped by {signal.Signals(stopped_by).name} with {left} run(s) left; run "
            "the same command again to finish the grid (finished runs are skipped, the others "
            "resume from their checkpoints)",
            stopped_by,
        )
    bad = [r for r in records if r.status in ("failed", "died")]
    if bad:
        names = ", ".join(r.name for r in bad[:5]) + (" …" if len(bad) > 5 else "")
        raise SeqpgmError(
            f"{len(bad)} of {len(records)} runs did not finish ({names}); their logs are in "
            f"{state / 'logs'}; run the same command again to retry them"
        )
