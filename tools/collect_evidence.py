"""Copy a sweep's finished runs into the repository's evidence, so tables rebuild from it.

For every run directory of ``SWEEP`` that holds ``final.pt`` (a finished run), copies its
``config.json`` and ``progress.csv`` to ``EVIDENCE/<run name>/``, and for HalfCheetah runs
``final.pt`` too (the agent the upside-down check of ``seqpgm rl table`` evaluates; it is
the agent at the run's last step). Runs already in ``EVIDENCE`` are checked, not rewritten:
a copy whose files differ from the run's is an error, so no finished run is silently
replaced.

Usage: ``python tools/collect_evidence.py SWEEP EVIDENCE``, e.g.
``python tools/collect_evidence.py runs/table31 evidence/table31``.
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import sys
from pathlib import Path

KEPT = ("config.json", "progress.csv")


def collect(sweep: Path, evidence: Path) -> tuple[list[str], list[str]]:
    """(copied, already there) run names."""
    copied, present = [], []
    for run in sorted(p for p in sweep.iterdir() if (p / "final.pt").is_file()):
        env = json.loads((run / "config.json").read_text(encoding="utf-8"))["env"]
        names = [*KEPT, "final.pt"] if env.split("-")[0] == "HalfCheetah" else list(KEPT)
        target = evidence / run.name
        if target.exists():
            differ = [n for n in names if not filecmp.cmp(run / n, target / n, shallow=False)]
            if differ:
                raise SystemExit(f"{target}: {', '.join(differ)} differ from {run}; not replaced")
            present.append(run.name)
            continue
        target.mkdir(parents=True)
        for name in names:
            shutil.copy2(run / name, target / name)
        copied.append(run.name)
    return copied, present


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep", type=Path)
    parser.add_argument("evidence", type=Path)
    args = parser.parse_args()
    if not args.sweep.is_dir():
        raise SystemExit(f"{args.sweep} is not a directory")
    copied, present = collect(args.sweep, args.evidence)
    print(json.dumps({"copied": copied, "already_there": len(present)}), file=sys.stdout)


if __name__ == "__main__":
    main()
