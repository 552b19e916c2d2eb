"""Start-up time of the command line (issue: ``seqpgm --help`` in ≤ 1 s).

Prints one JSON object per command: the median and the worst wall time, in seconds, of
``seqpgm … --help`` run as a fresh process (the installed entry point, or ``python -m seqpgm``
when it is not on PATH), and whether the median meets the 1 s target. It also reports which
heavy modules (torch, gymnasium, pandas, scipy, matplotlib) importing ``seqpgm.cli`` loads:
none should.

Usage: ``python benchmarks/cli_startup.py [--repeats N]``
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import time
from pathlib import Path

COMMANDS = [
    [],
    ["rl"],
    ["rl", "train"],
    ["mrf"],
    ["mrf", "checkerboard"],
    ["market"],
    ["market", "train"],
]
HEAVY = ("torch", "gymnasium", "pandas", "scipy", "matplotlib", "mujoco", "dm_control")
TARGET_S = 1.0


def _entry_point() -> list[str]:
    script = Path(sys.executable).with_name("seqpgm")
    if script.exists():
        return [str(script)]
    found = shutil.which("seqpgm")
    return [found] if found else [sys.executable, "-m", "seqpgm"]


def _time(command: list[str]) -> float:
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True)
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    entry = _entry_point()
    for words in COMMANDS:
        command = [*entry, *words, "--help"]
        _time(command)  # warm the file cache
        times = [_time(command) for _ in range(args.repeats)]
        median = statistics.median(times)
        print(
            json.dumps(
                {
                    "command": " ".join(["seqpgm", *words, "--help"]),
                    "median_s": round(median, 3),
                    "max_s": round(max(times), 3),
                    "repeats": args.repeats,
                    "meets_target": median <= TARGET_S,
                }
            )
        )
    probe = f"import sys, seqpgm.cli; print(','.join(m for m in {HEAVY!r} if m in sys.modules))"
    loaded = subprocess.run(
        [sys.executable, "-c", probe], check=True, capture_output=True, text=True
    ).stdout.strip()
    print(json.dumps({"heavy_modules_loaded_by_cli_import": loaded.split(",") if loaded else []}))


if __name__ == "__main__":
    main()
