"""Speed of exact MAP inference on checkerboards (issue: MRF inference targets).

Prints one JSON object per measurement:

* ``checkerboard_128``: the 128×128 board of §4.4 with 64 cliques of 16×16 and an envelope of
  K = 10 lines, all active. Median wall time of ``BinaryMRF.map`` (build + solve) with the
  default backend (the closed form, as the board is separable) and with the st-mincut forced
  (``pymaxflow``, ``scipy``), next to a bare, vectorised PyMaxflow build + solve of the same
  graph that this script writes itself, measured in the same run.
* ``scaling``: 256², 512², 1024² boards with 16×16 cliques, K = 10: median time and the peak
  resident memory that one ``map`` call adds, each size in a fresh process.

Usage: ``python benchmarks/mrf_inference.py [--repeats N] [--quick]``
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from seqpgm.mrf import LowerLinearEnvelope
from seqpgm.mrf.datasets import checkerboard
from seqpgm.mrf.inference import build_st_graph

N_LINES = 10
HEIGHT = 300.0


def _median_ms(function, repeats: int) -> float:
    function()  # warm caches and lazy imports
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        function()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def _paired_median_ms(first, second, repeats: int) -> tuple[float, float]:
    """Medians of two functions timed alternately, so drift on the machine hits both alike."""
    first()
    second()
    times: tuple[list[float], list[float]] = ([], [])
    for _ in range(repeats):
        for function, bucket in ((first, times[0]), (second, times[1])):
            start = time.perf_counter()
            function()
            bucket.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times[0]), 1e3 * statistics.median(times[1])


def _bare_pymaxflow(graph) -> None:
    """Build and solve the graph with PyMaxflow directly: the floor for any wrapper."""
    import maxflow

    g = maxflow.Graph[float](graph.n_nodes, graph.tail.size)
    nodes = g.add_nodes(graph.n_nodes)
    g.add_edges(graph.tail, graph.head, graph.capacity, graph.reverse_capacity)
    g.add_grid_tedges(nodes, graph.source_capacity, graph.sink_capacity)
    g.maxflow()
    g.get_grid_segments(nodes)


def checkerboard_128(repeats: int) -> dict:
    mrf, truth = checkerboard("monotonous", size=128, square=16, seed=0)
    env = LowerLinearEnvelope.tangents(HEIGHT, N_LINES)
    assert env.n_active == N_LINES
    envelopes = mrf.envelopes(env)
    graph = build_st_graph(mrf, envelopes)
    graph_as_written = build_st_graph(mrf, envelopes, fold="first")
    results = {b: mrf.map(env, backend=b) for b in ("auto", "pymaxflow", "scipy")}
    auto_ms = _median_ms(lambda: mrf.map(env), repeats)
    pymaxflow_ms, bare_ms = _paired_median_ms(
        lambda: mrf.map(env, backend="pymaxflow"), lambda: _bare_pymaxflow(graph), repeats
    )
    bare_first_ms = _median_ms(lambda: _bare_pymaxflow(graph_as_written), max(3, repeats // 4))
    scipy_ms = _median_ms(lambda: mrf.map(env, backend="scipy"), max(3, repeats // 4))
    energies = {b: r.energy for b, r in results.items()}
    return {
        "benchmark": "mrf_inference",
        "measurement": "checkerboard_128",
        "nodes": mrf.n_nodes,
        "cliques": mrf.n_cliques,
        "lines_active": env.n_active,
        "graph_nodes": graph.n_nodes,
        "graph_edges": int(graph.tail.size),
        "repeats": repeats,
        "map_auto_ms": round(auto_ms, 3),
        "auto_backend": results["auto"].backend,
        "map_pymaxflow_ms": round(pymaxflow_ms, 3),
        "bare_pymaxflow_ms": round(bare_ms, 3),
        "pymaxflow_over_bare": round(pymaxflow_ms / bare_ms, 3),
        "bare_pymaxflow_eq_4_21_as_written_ms": round(bare_first_ms, 3),
        "map_scipy_ms": round(scipy_ms, 3),
        "scipy_energy_error_bound": results["scipy"].energy_error_bound,
        "energies": energies,
        "energies_agree": bool(
            abs(energies["auto"] - energies["pymaxflow"]) < 1e-9 * abs(energies["auto"])
        ),
        "pixel_accuracy": float(np.mean(results["auto"].labels == truth)),
        "target_map_ms": 15.0,
        "target_over_bare": 1.3,
        "meets_time_target": auto_ms <= 15.0,
        "meets_overhead_target": pymaxflow_ms <= 1.3 * bare_ms,
    }


def _rss_mib(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def _scaling_child(size: int, backend: str, repeats: int, queue: mp.Queue) -> None:
    mrf, _ = checkerboard("monotonous", size=size, square=16, seed=0)
    env = LowerLinearEnvelope.tangents(HEIGHT, N_LINES)
    before = _rss_mib("VmRSS")
    Path("/proc/self/clear_refs").write_text("5")  # reset the peak-RSS high-water mark
    result = mrf.map(env, backend=backend)
    peak = _rss_mib("VmHWM")
    times = [result.seconds]
    for _ in range(repeats - 1):
        times.append(mrf.map(env, backend=backend).seconds)
    queue.put(
        {
            "benchmark": "mrf_inference",
            "measurement": "scaling",
            "size": size,
            "nodes": mrf.n_nodes,
            "cliques": mrf.n_cliques,
            "backend": result.backend,
            "repeats": repeats,
            "median_s": round(statistics.median(times), 4),
            "build_s": round(result.build_seconds, 4),
            "solve_s": round(result.solve_seconds, 4),
            "peak_extra_rss_mib": round(peak - before, 1),
            "target_s": 2.0 if size == 1024 else None,
        }
    )


def scaling(sizes: list[int], repeats: int) -> list[dict]:
    context = mp.get_context("spawn")
    rows = []
    for size in sizes:
        for backend in ("auto", "pymaxflow"):
            queue = context.Queue()
            n_repeats = repeats if size <= 512 else max(1, repeats // 2)
            proc = context.Process(target=_scaling_child, args=(size, backend, n_repeats, queue))
            proc.start()
            rows.append(queue.get())
            proc.join()
    return rows


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--quick", action="store_true", help="fewer repeats, sizes up to 512")
    args = parser.parse_args(argv)
    repeats = 5 if args.quick else args.repeats
    print(json.dumps(checkerboard_128(repeats)), flush=True)
    sizes = [256, 512] if args.quick else [256, 512, 1024]
    for row in scaling(sizes, 3 if args.quick else 5):
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    sys.exit(main())
