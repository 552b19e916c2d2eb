"""Experiment sweeps: grids of runs on a local process pool or on a Ray cluster.

One engine (:func:`run_sweep`) for every part of seqpgm: a planner turns a TOML config into
runs (:class:`SweepPlan`), one directory each under the sweep's ``--out``; the engine skips the
finished ones, resumes the others from their checkpoints, retries a run whose worker died once,
stops cleanly on SIGINT / SIGTERM and writes ``--out/.sweep/summary.json``.

* :func:`seqpgm.sweep.rl.plan_rl_sweep` — env × algo × seed grids of ``seqpgm rl train``
  (``seqpgm rl sweep``; the config format is in :mod:`seqpgm.sweep.rl`).
* :func:`seqpgm.sweep.market.plan_market_sweep` — dataset × model × feature set × seed grids
  of ``seqpgm market train`` (``seqpgm market sweep``; the config format is in
  :mod:`seqpgm.sweep.market`).
* Backends: ``local`` (a process per run on this machine, for one machine and CI) and ``ray``
  (a Ray task per run with its CPU request; ``pip install "seqpgm[ray]"``).

A new kind of run needs a planner and a worker target (see :class:`SweepRun`), nothing else.
"""

from seqpgm.sweep.engine import BACKENDS, check_backend_options, default_workers, run_sweep
from seqpgm.sweep.plan import SweepPlan, SweepRun, read_sweep_config, run_name
from seqpgm.sweep.summary import STATUSES, RunRecord

__all__ = [
    "BACKENDS",
    "STATUSES",
    "RunRecord",
    "SweepPlan",
    "SweepRun",
    "check_backend_options",
    "default_workers",
    "read_sweep_config",
    "run_name",
    "run_sweep",
]
