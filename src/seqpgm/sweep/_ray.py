"""The Ray backend: each run a Ray task with its CPU request, on a cluster or a local instance.

Ray places the tasks; its workers write into the same run directories as the local backend
does, so ``--out`` must be a path that every node sees (a shared file system) for a cluster.
Every node needs seqpgm installed, at the sweep's version.
"""

from __future__ import annotations

import re
import time
from pathlib import Path
from typing import Any

from seqpgm.errors import DependencyError, InputError
from seqpgm.sweep.plan import SweepRun

__all__ = ["RAY_INSTALL_HINT", "RayBackend", "check_address", "import_ray"]

RAY_INSTALL_HINT = 'pip install "seqpgm[ray]"'

_ADDRESS = re.compile(r"^(auto|(ray://)?[A-Za-z0-9._-]+:[0-9]{1,5})$")


def import_ray() -> Any:
    """The ``ray`` module, or a DependencyError that says how to install it."""
    try:
        import ray
    except ImportError as exc:
        raise DependencyError(
            f"--backend ray needs Ray, which is not installed ({exc}); install it with "
            f"{RAY_INSTALL_HINT}"
        ) from None
    return ray


def check_address(address: str) -> None:
    """Refuse an ``--address`` that is not a Ray cluster address, before connecting."""
    if not _ADDRESS.match(address):
        raise InputError(
            f"--address {address!r} is not a Ray cluster address; give ray://HOST:10001 (Ray "
            "Client, from any machine), HOST:6379 (from a node of the cluster) or auto (the "
            "cluster this node belongs to)"
        )


class RayBackend:
    """Runs as Ray tasks, ``num_cpus`` = each run's ``cpus``.

    Parameters
    ----------
    workers : int or None
        Runs in flight at once, at most; None: every run is submitted and Ray starts each as
        soon as a node has its CPUs free.
    address : str or None
        The cluster to connect to (see :func:`check_address`); None: a Ray instance on this
        machine, started here and shut down at the end. A process that has already called
        ``ray.init`` keeps its instance.
    """

    def __init__(self, workers: int | None, address: str | None) -> None:
        ray = import_ray()
        self.workers = workers
        self._ray = ray
        self._owns_instance = not ray.is_initialized()
        if self._owns_instance:
            self._connect(address)
        from seqpgm.sweep._worker import execute

        # the engine retries a run once itself, the same way on either backend
        self._execute = ray.remote(max_retries=0)(execute)
        self._tasks: dict[Any, tuple[SweepRun, float]] = {}

    def _connect(self, address: str | None) -> None:
        options: dict[str, Any] = {"log_to_driver": False}  # each run has its log in .sweep/logs
        if address is None:
            options["include_dashboard"] = False
        try:
            self._ray.init(address=address, **options)
        except Exception as exc:  # the cluster is outside seqpgm: any failure says why
            where = f"the Ray cluster at --address {address}" if address else "a local Ray instance"
            raise InputError(f"cannot connect to {where}: {type(exc).__name__}: {exc}") from None

    def has_room(self) -> bool:
        return self.workers is None or len(self._tasks) < self.workers

    def running(self) -> int:
        return len(self._tasks)

    def start(self, run: SweepRun, run_dir: Path, log_path: Path, attempt: int) -> None:
        task = self._execute.options(num_cpus=run.cpus, name=f"seqpgm-sweep {run.name}")
        reference = task.remote(run, str(run_dir), str(log_path), attempt)
        self._tasks[reference] = (run, time.monotonic())

    def wait(self, timeout: float) -> list[tuple[SweepRun, dict[str, Any]]]:
        """The runs that ended within ``timeout`` seconds, with their outcomes (``"died"`` when
        Ray lost the worker or node, ``"interrupted"`` when it was cancelled before it could
        report)."""
        if not self._tasks:
            return []
        ready, _ = self._ray.wait(list(self._tasks), num_returns=1, timeout=timeout)
        if ready:  # and every other task that is done by now
            ready, _ = self._ray.wait(list(self._tasks), num_returns=len(self._tasks), timeout=0)
        ended = []
        for reference in ready:
            run, started = self._tasks.pop(reference)
            outcome = self._outcome(reference)
            outcome.setdefault("wall_s", time.monotonic() - started)
            ended.append((run, outcome))
        return ended

    def _outcome(self, reference: Any) -> dict[str, Any]:
        exceptions = self._ray.exceptions
        try:
            return dict(self._ray.get(reference))
        except exceptions.TaskCancelledError:
            return {"status": "interrupted", "error": "cancelled by the sweep", "retry": False}
        except exceptions.RayError as exc:  # worker crashed, node died, out of memory, …
            message = f"{type(exc).__name__}: {exc}"
            return {"status": "died", "error": message[:2000], "retry": True}

    def stop_all(self) -> None:
        """Cancel every task: a queued one never starts; a running one gets SIGINT, which a
        run takes as "save a checkpoint and stop"."""
        for reference in self._tasks:
            self._ray.cancel(reference, force=False)

    def close(self) -> list[tuple[SweepRun, dict[str, Any]]]:
        """Kill what still runs (its last checkpoint stays) and shut down a local instance;
        the killed runs, as interrupted."""
        ended = []
        for reference, (run, started) in self._tasks.items():
            self._ray.cancel(reference, force=True)
            outcome = {"status": "interrupted", "error": "killed", "retry": False}
            ended.append((run, {**outcome, "wall_s": time.monotonic() - started}))
        self._tasks.clear()
        if self._owns_instance:
            self._ray.shutdown()
        return ended
