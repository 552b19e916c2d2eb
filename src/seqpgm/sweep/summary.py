"""A sweep's record of its runs: the table printed at the end and ``.sweep/summary.json``."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from seqpgm._util.io import write_json

__all__ = ["STATUSES", "RunRecord", "format_table", "write_summary"]

STATUSES = {
    "done": "trained to its end before this call; skipped",
    "finished": "trained to its end in this call",
    "interrupted": "stopped by a signal after saving; the next call resumes it",
    "failed": "raised an error (see its log)",
    "died": "its worker ended without reporting (killed, crashed; see its log)",
    "not started": "the sweep stopped before it began",
}
"""What each status of a run means."""


@dataclass
class RunRecord:
    """How one run of a sweep call went.

    Attributes
    ----------
    name, run_dir : str
        The run's directory name and path.
    status : str
        One of :data:`STATUSES`.
    attempts : int
        Workers started for it in this call (0, 1, or 2 when the first one died or failed).
    wall_s : float
        Seconds its workers ran in this call, all attempts together.
    error : str or None
        Why its last attempt did not finish.
    results : dict
        The plan's result columns read from the run directory (e.g. steps, final return).
    """

    name: str
    run_dir: str
    status: str
    attempts: int = 0
    wall_s: float = 0.0
    error: str | None = None
    results: dict[str, Any] = field(default_factory=dict)


def format_table(records: list[RunRecord], result_columns: tuple[str, ...]) -> str:
    """A plain-text table: run, status, attempts, the result columns and wall time."""
    header = ["run", "status", "attempts", *result_columns, "wall_s"]
    rows = [
        [
            record.name,
            record.status,
            str(record.attempts),
            *(_cell(record.results.get(column)) for column in result_columns),
            f"{record.wall_s:.1f}",
        ]
        for record in records
    ]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    lines = [
        "  ".join(cell.ljust(width) for cell, width in zip(row, widths, strict=True))
        for row in [header, *rows]
    ]
    return "\n".join(line.rstrip() for line in lines) + "\n"


def _cell(value: Any) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    if isinstance(value, float):
        return f"{value:.2f}"
    return str(value)


def write_summary(path: Path, records: list[RunRecord], about: dict[str, Any]) -> None:
    """Write ``about`` (config, backend, times) and one entry per run as JSON, atomically."""
    counts = {status: sum(r.status == status for r in records) for status in STATUSES}
    runs = [{**asdict(record), **record.results} for record in records]
    for run in runs:
        del run["results"]
    write_json(path, {**about, "counts": counts, "statuses": STATUSES, "runs": runs})
