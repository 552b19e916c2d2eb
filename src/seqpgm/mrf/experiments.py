"""The checkerboard experiments of thesis §4.4: LSSVM against the Gould-2015 SSVM.

For every seed s a board of the chosen kind is generated for training (noise seed 2s) and a
fresh one for testing (seed 2s + 1); each method is fitted on the first and scored on both: on
the fresh board (``test_accuracy``) and on the training board (``train_accuracy``, what the
author's code reported). Each seed also records the accuracy of three labellings that need no
learning (``reference``): one colour for the whole board, and each square's majority or minority
colour. :func:`run_checkerboard` writes ``results.json`` and the figures and returns the results.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import tomllib
import warnings
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from seqpgm._util.io import output_dir, write_json
from seqpgm._util.keys import check_known_keys
from seqpgm.errors import ConfigError
from seqpgm.mrf.datasets import CHECKERBOARD_KINDS, checkerboard
from seqpgm.mrf.learning import ConvergenceWarning, EnvelopeSSVM, LatentSSVM
from seqpgm.mrf.model import BinaryMRF

__all__ = [
    "METHODS",
    "CheckerboardConfig",
    "load_config",
    "reference_accuracies",
    "run_checkerboard",
]

METHODS = ("lssvm", "ssvm")
_OUTPUTS = ("results.json", "boards.png", "envelopes.png")


@dataclass(frozen=True)
class BoardConfig:
    """The board of §4.4.1: 8×8 squares of 16×16 pixels, η = (0.1, 0.1)."""

    size: int = 128
    square: int = 16
    eta: tuple[float, float] = (0.1, 0.1)
    black_majority: float = 0.75


@dataclass(frozen=True)
class LSSVMConfig:
    """Hyper-parameters of :class:`~seqpgm.mrf.learning.LatentSSVM` (the author's settings)."""

    n_lines: int = 10
    C: float = 1000.0
    max_outer: int = 100
    max_inner: int = 100
    tol: float = 1e-7
    eps: float = 1e-15


@dataclass(frozen=True)
class SSVMConfig:
    """Hyper-parameters of :class:`~seqpgm.mrf.learning.EnvelopeSSVM` (Gould 2015)."""

    n_samples: int = 10
    C: float = 1000.0
    max_iter: int = 100
    tol: float = 1e-7


@dataclass(frozen=True)
class CheckerboardConfig:
    """Everything one checkerboard experiment depends on."""

    board: BoardConfig = field(default_factory=BoardConfig)
    lssvm: LSSVMConfig = field(default_factory=LSSVMConfig)
    ssvm: SSVMConfig = field(default_factory=SSVMConfig)

    def to_dict(self) -> dict[str, Any]:
        """Plain dictionaries, for JSON."""
        return dataclasses.asdict(self)


_SECTIONS = {"board": BoardConfig, "lssvm": LSSVMConfig, "ssvm": SSVMConfig}
_RUN_KEYS = {"kinds", "methods", "seeds"}


def _section(cls: type, values: Mapping[str, Any], where: str) -> Any:
    fields = {f.name: f for f in dataclasses.fields(cls)}
    check_known_keys(values, fields, where)
    converted: dict[str, Any] = {}
    for name, value in values.items():
        default = getattr(cls(), name)
        if isinstance(default, tuple):
            if not isinstance(value, list | tuple) or len(value) != len(default):
                raise ConfigError(f"{where}.{name} must be a list of {len(default)} numbers")
            value = tuple(float(v) for v in value)
        elif isinstance(default, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}.{name} must be a number, got {value!r}")
        elif isinstance(default, int) and not isinstance(default, bool):
            if not isinstance(value, int) or isinstance(value, bool):
                raise ConfigError(f"{where}.{name} must be an integer, got {value!r}")
        else:
            value = float(value)
        converted[name] = value
    return cls(**converted)


def load_config(path: str | os.PathLike[str]) -> tuple[CheckerboardConfig, dict[str, Any]]:
    """Read a checkerboard TOML file (see ``experiments/checkerboard.toml``).

    Returns
    -------
    config : CheckerboardConfig
    run : dict
        The optional ``[run]`` section (kinds, methods, seeds).

    Raises
    ------
    ConfigError
        For an unreadable file, invalid TOML, unknown sections or keys, or wrong types.
    """
    source = Path(path)
    try:
        data = tomllib.loads(source.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"cannot read config {source}: {exc.strerror}") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{source} is not valid TOML: {exc}") from None
    unknown = sorted(set(data) - set(_SECTIONS) - {"run"})
    if unknown:
        raise ConfigError(
            f"{source}: unknown section(s) {', '.join(unknown)}; valid: "
            f"{', '.join([*_SECTIONS, 'run'])}"
        )
    sections = {}
    for name, cls in _SECTIONS.items():
        values = data.get(name, {})
        if not isinstance(values, dict):
            raise ConfigError(f"{source}: [{name}] must be a table")
        sections[name] = _section(cls, values, f"{source} [{name}]")
    run = data.get("run", {})
    check_known_keys(run, _RUN_KEYS, f"{source} [run]")
    return CheckerboardConfig(**sections), dict(run)


def _mean_std(values: Sequence[float]) -> dict[str, float]:
    return {
        "mean": float(statistics.fmean(values)),
        "std": float(statistics.pstdev(values)) if len(values) > 1 else 0.0,
        "min": float(min(values)),
        "max": float(max(values)),
    }


def _board(kind: str, board: BoardConfig, seed: int):
    return checkerboard(
        kind, board.size, board.square, board.eta, seed, black_majority=board.black_majority
    )


def _make_learner(method: str, config: CheckerboardConfig, seed: int) -> LatentSSVM | EnvelopeSSVM:
    if method == "lssvm":
        return LatentSSVM(**dataclasses.asdict(config.lssvm), random_state=seed)
    return EnvelopeSSVM(**dataclasses.asdict(config.ssvm))


def reference_accuracies(mrf: BinaryMRF, truth: np.ndarray) -> dict[str, float]:
    """Pixel accuracy of labellings that need no learning, on one board.

    Returns
    -------
    dict
        ``one_colour``: the better of all-0 and all-1; ``square_majority`` and
        ``square_minority``: every square (clique) labelled with its own majority or minority
        colour of the ground truth (ties count as majority). The squares tile the board.
    """
    share = mrf.clique_values(truth)  # uniform weights: the share of ones of every square
    majority = np.maximum(share, 1.0 - share) @ mrf.clique_index.sizes / truth.size
    ones = float(np.mean(truth))
    return {
        "one_colour": max(ones, 1.0 - ones),
        "square_majority": float(majority),
        "square_minority": float(1.0 - majority),
    }


def _fit(learner: LatentSSVM | EnvelopeSSVM, train: BinaryMRF, truth: np.ndarray) -> str | None:
    """Fit; a ConvergenceWarning becomes the returned note (the row records ``converged``)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        learner.fit([train], [truth])
    notes = [str(w.message) for w in caught if issubclass(w.category, ConvergenceWarning)]
    for w in caught:
        if not issubclass(w.category, ConvergenceWarning):
            warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
    return notes[0] if notes else None


def run_checkerboard(
    kind: str,
    methods: Sequence[str] = METHODS,
    seeds: int = 1,
    out: str | os.PathLike[str] | None = None,
    config: CheckerboardConfig | None = None,
    echo: Callable[[str], None] = print,
    overwrite: bool = False,
) -> dict[str, Any]:
    """Train each method on a board of ``kind`` and test it on a fresh one, for each seed.

    Parameters
    ----------
    kind : {'monotonous', 'unbalanced', 'uniform', 'banded'}
    methods : sequence of {'lssvm', 'ssvm'}
    seeds : int
        Number of train/test board pairs (seed s trains on board 2s, tests on 2s + 1).
    out : path-like, optional
        Directory for ``results.json``, ``boards.png`` and ``envelopes.png`` (seed 0).
    config : CheckerboardConfig, optional
        Board and learner settings; the thesis' when omitted.
    echo : callable
        Where progress lines go.
    overwrite : bool
        Allow ``out`` to hold the results of an earlier run (refused otherwise, before any work).

    Returns
    -------
    dict
        ``runs`` (one entry per seed and method: test and train accuracy, iterations,
        ``converged`` and, when a learner stopped at an iteration cap, its warning in
        ``note``), ``reference`` (per seed, :func:`reference_accuracies` of the training and of
        the test board) and ``summary`` (per method: mean, std, min, max of test and train
        accuracy, iterations, fit seconds and active lines).
    """
    if kind not in CHECKERBOARD_KINDS:
        raise ConfigError(f"kind must be one of {', '.join(CHECKERBOARD_KINDS)}; got {kind!r}")
    bad = [m for m in methods if m not in METHODS]
    if bad or not methods:
        raise ConfigError(f"methods must be among {', '.join(METHODS)}; got {list(methods)}")
    if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
        raise ConfigError(f"seeds must be a positive integer, got {seeds!r}")
    config = config or CheckerboardConfig()
    directory = None
    if out is not None:
        directory = output_dir(out, owns=_OUTPUTS, overwrite=overwrite)
    board = config.board
    runs: list[dict[str, Any]] = []
    reference: list[dict[str, Any]] = []
    figures: dict[str, Any] = {}
    for seed in range(seeds):
        train, train_truth = _board(kind, board, 2 * seed)
        test, test_truth = _board(kind, board, 2 * seed + 1)
        reference.append(
            {
                "seed": seed,
                "train": reference_accuracies(train, train_truth),
                "test": reference_accuracies(test, test_truth),
            }
        )
        for method in methods:
            learner = _make_learner(method, config, seed)
            note = _fit(learner, train, train_truth)
            prediction = learner.predict([test])[0].reshape(-1)  # truth is one label per node
            row = {
                "kind": kind,
                "seed": seed,
                "method": method,
                "test_accuracy": float(np.mean(prediction == test_truth)),
                "train_accuracy": learner.score([train], [train_truth]),
                "n_outer": learner.n_outer_,
                "n_inner": learner.n_inner_,
                "fit_seconds": learner.fit_seconds_,
                "active_lines": learner.envelope_.n_active,
                "converged": learner.converged_,
                "unary_weight": learner.unary_weight_,
                "theta": learner.theta_.tolist(),
            }
            if note is not None:
                row["note"] = note
            runs.append(row)
            echo(
                f"{kind} seed {seed} {method}: test accuracy {row['test_accuracy']:.2%} "
                f"(train board {row['train_accuracy']:.2%}), "
                f"{row['n_outer']} outer / {row['n_inner']} inner iterations, "
                f"{row['active_lines']} active lines, {row['fit_seconds']:.2f} s"
                + ("" if note is None else " — not converged (see note in results.json)")
            )
            if seed == 0:
                figures[method] = (learner.envelope_, prediction)
        if seed == 0:
            figures["_boards"] = (train, train_truth, test, test_truth)
    summary = {
        method: {
            key: _mean_std([r[key] for r in runs if r["method"] == method])
            for key in (
                "test_accuracy",
                "train_accuracy",
                "n_outer",
                "n_inner",
                "fit_seconds",
                "active_lines",
            )
        }
        for method in methods
    }
    for method, stats in summary.items():
        acc, train_acc = stats["test_accuracy"], stats["train_accuracy"]
        echo(
            f"{kind} {method} over {seeds} seed(s): test accuracy {acc['mean']:.2%} ± "
            f"{acc['std']:.2%} (train board {train_acc['mean']:.2%} ± {train_acc['std']:.2%}), "
            f"inner iterations {stats['n_inner']['mean']:.1f}, active lines "
            f"{stats['active_lines']['mean']:.1f}, fit {stats['fit_seconds']['mean']:.2f} s"
        )
    results = {
        "kind": kind,
        "seeds": seeds,
        "config": config.to_dict(),
        "runs": runs,
        "reference": reference,
        "summary": summary,
    }
    if directory is not None:
        _write_outputs(directory, kind, methods, figures, results)
        echo(f"wrote {directory / 'results.json'}, boards.png and envelopes.png")
    return results


def _write_outputs(
    directory: Path,
    kind: str,
    methods: Sequence[str],
    figures: dict[str, Any],
    results: dict[str, Any],
) -> None:
    from seqpgm.mrf.plots import save_boards, save_envelopes

    train, train_truth, test, test_truth = figures["_boards"]
    shape = test.grid_shape
    panels = [
        ("test ground truth", test_truth.reshape(shape)),
        ("noisy input: −x", -test.unary[:, 1].reshape(shape)),
    ]
    for method in methods:
        accuracy = float(np.mean(figures[method][1] == test_truth))
        panels.append((f"{method.upper()}: {accuracy:.1%}", figures[method][1].reshape(shape)))
    save_boards(directory / "boards.png", panels, title=f"{kind} checkerboard (seed 0)")
    save_envelopes(
        directory / "envelopes.png",
        [(method.upper(), figures[method][0]) for method in methods],
        train.clique_values(train_truth),
        title=f"learned envelopes, {kind} checkerboard (seed 0)",
    )
    write_json(directory / "results.json", results)
