"""Kill rate per mutated file from a finished ``mutmut run`` (``make mutation``).

Reads the ``*.meta`` files mutmut leaves under ``mutants/`` and the list of mutants judged
equivalent (``docs/mutation-equivalent.txt``: one mutant name a line, ``#`` starts the reason),
and prints one JSON object per file: mutants in all, killed (a failing test, a timeout or a
crash), survived, not covered by any test, equivalent, and the kill rate over the
non-equivalent mutants. A survivor that is listed as equivalent does not count against the rate;
a listed name that was killed is reported, since the list is then stale.

Usage: ``python tools/mutation_report.py [--mutants DIR] [--equivalent FILE]``
"""

from __future__ import annotations

import argparse
import json
from collections import Counter
from pathlib import Path

KILLED_CODES = {1, 3, 36, 24, -24, 152, 255, -11, -9, 37}  # failed test, timeout, crash


def _equivalent(path: Path) -> set[str]:
    if not path.exists():
        return set()
    names = (line.split("#", 1)[0].strip() for line in path.read_text().splitlines())
    return {name for name in names if name}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mutants", type=Path, default=Path("mutants"))
    parser.add_argument("--equivalent", type=Path, default=Path("docs/mutation-equivalent.txt"))
    args = parser.parse_args()
    equivalent = _equivalent(args.equivalent)
    metas = sorted(args.mutants.rglob("*.py.meta"))
    if not metas:
        raise SystemExit(f"no mutmut results under {args.mutants}: run `make mutation` first")
    for meta in metas:
        codes = json.loads(meta.read_text())["exit_code_by_key"]
        counts: Counter[str] = Counter()
        stale = []
        for name, code in codes.items():
            if code in KILLED_CODES:
                counts["killed"] += 1
                if name in equivalent:
                    stale.append(name)
            elif code == 0:
                counts["equivalent" if name in equivalent else "survived"] += 1
            elif code in (5, 33):
                counts["no_tests"] += 1
            else:
                counts["not_checked"] += 1
        judged = counts["killed"] + counts["survived"] + counts["no_tests"]
        if not judged and not counts["equivalent"]:
            continue  # a file of which no mutant was selected for this run
        record = {
            "file": str(meta.relative_to(args.mutants)).removesuffix(".meta"),
            "mutants": len(codes),
            **{key: counts[key] for key in ("killed", "survived", "no_tests", "equivalent")},
            "not_checked": counts["not_checked"],
            "kill_rate": round(counts["killed"] / judged, 4) if judged else None,
        }
        if stale:
            record["listed_equivalent_but_killed"] = stale
        print(json.dumps(record))


if __name__ == "__main__":
    main()
