"""Table 5.2's layout from run directories: models × datasets, four metrics, best in bold.

Every run is placed by what its own files say: the row by its ``config.json`` (feature set,
model, and every other setting but the seed and the data), the column by the data source its
``config.json`` records; never by the name of its directory. Runs that agree on both (seeds)
are pooled: mean ± sample std (n). The majority-class baseline of each dataset and feature
set gets a row of its own at the head of the feature set's rows: the best constant answer on
the *test* samples (their majority class, from the up share ``metrics.json`` records), so
that no constant predictor can beat it; the indicator set has fewer test samples, the first
bars of each day being the indicators' warm-up. A cell whose runs include one that answers
one class for at least 99 % of its test samples is marked constant and is never bold. For
each dataset and metric the best model row is in bold (ties all bold) where it beats the
majority row. Runs whose training has not finished (no metrics.json yet, a checkpoint
stopped inside an epoch or short of its epochs) are listed below the table, not in it. On
request an MRF model's run also gives rows of its earlier stages (its network alone, the two
stages before the end-to-end one), read from the same ``metrics.json``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from seqpgm.errors import DataError, InputError
from seqpgm.market.metrics import best_constant, constant_class

__all__ = ["METRICS", "RunResult", "format_runs_table", "read_runs"]

METRICS = ("accuracy", "precision", "recall", "f1")
_METRIC_NAMES = {"accuracy": "Accuracy", "precision": "Precision", "recall": "Recall", "f1": "F1"}
_MODEL_ORDER = (
    "lstm", "alstm", "darnn", "trend+multi", "volat+multi", "mmpl", "mmpl-mrf", "darnn-mrf",
)  # fmt: skip
_MODEL_NAMES = {
    "lstm": "LSTM",
    "alstm": "LSTM Encoder_Decoder",
    "darnn": "DARNN",
    "trend+multi": "DARNN_trend + DARNN_multi",
    "volat+multi": "DARNN_volat + DARNN_multi",
    "mmpl": "MMPL",
    "mmpl-mrf": "MMPL+MRFs",
    "darnn-mrf": "DARNN+MRFs",
}
_STAGES = {"without_mrf": "network alone", "without_e2e": "two stages, no end-to-end"}
"""``metrics.json`` entries of an MRF model's earlier stages → the suffix of their rows:
stage 1's network alone, and the two-stage model before the end-to-end stage."""
_FEATURE_NAMES = {"indicator": "Indicator", "market": "Market"}
# Not a model's setting: the seed, and what belongs to the dataset (which bars and how they
# were loaded), which the columns show. The sectors stay (a shuffled or clustered list is a
# row of its own), by file name.
_IGNORED = ("seed", "data", "policy", "tz", "adjust")
MAJORITY = "majority class"


@dataclass(frozen=True)
class RunResult:
    """What one run contributes: where it belongs and its test metrics (fractions)."""

    path: Path
    features: str
    model: str
    settings: tuple[tuple[str, str], ...]
    dataset: str
    metrics: dict[str, float]
    majority: dict[str, float]
    stage: str | None = None
    """None for the run's model; a key of ``metrics.json`` (``without_mrf``, ``without_e2e``)
    for one of an MRF model's earlier stages."""
    majority_class: str = "not up"
    """What the majority row predicts: the test samples' majority class."""
    constant: str | None = None
    """``'up'`` / ``'not up'`` when the model gives that class for ≥ 99 % of the samples."""
    unfinished: str | None = None
    """Why the run is not finished (it is then listed below the table, not in it)."""


def _majority(up_rate: float) -> tuple[str, dict[str, float]]:
    """The test samples' best constant answer and its metrics, from their up share."""
    predicts = best_constant(up_rate)
    if predicts == "up":  # every sample answered up: precision is the up share, recall 1
        return predicts, {
            "accuracy": up_rate,
            "precision": up_rate,
            "recall": 1.0,
            "f1": 2 * up_rate / (1 + up_rate),
        }
    return predicts, {"accuracy": 1 - up_rate, "precision": 0.0, "recall": 0.0, "f1": 0.0}


def _unfinished(run: Path, config: dict[str, Any]) -> str | None:
    """Why the run's training has not finished, or None when it has.

    A run resumed for more epochs keeps the metrics.json of its earlier end until it ends,
    so the checkpoint decides: whole epochs up to the config's, not stopped inside one, and
    metrics.json written after it.
    """
    checkpoint, metrics = run / "checkpoint.pt", run / "metrics.json"
    if not checkpoint.is_file():
        return None if metrics.is_file() else "no metrics.json and no checkpoint.pt"
    import torch  # here only: a table of hand-made or copied runs needs no torch

    try:
        state = torch.load(checkpoint, map_location="cpu", weights_only=True)
        epoch, partial = int(state["epoch"]), state.get("partial")
        epochs = int(config["epochs"])
    except Exception as exc:  # torch raises many kinds for a truncated file
        return f"checkpoint.pt cannot be read ({type(exc).__name__})"
    if partial is not None:
        return (
            f"stopped in epoch {epoch + 1} of {epochs}, batch {partial['batch']} of "
            f"{partial['n_batches']}"
        )
    if epoch < epochs:
        return f"{epoch} of {epochs} epochs done"
    if not metrics.is_file():
        return "trained, but stopped before metrics.json was written"
    if metrics.stat().st_mtime_ns < checkpoint.stat().st_mtime_ns:
        return "metrics.json is older than checkpoint.pt (resumed, not finished)"
    return None


def _read(path: Path) -> dict[str, Any]:
    try:
        value = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DataError(f"cannot read {path}: {exc.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise DataError(f"{path} is not valid JSON: {exc}") from None
    if not isinstance(value, dict):
        raise DataError(f"{path} does not hold a JSON object")
    return value


def _settings(config: dict[str, Any]) -> tuple[tuple[str, str], ...]:
    """The config's settings that make a row, as sortable strings (sectors by file name)."""
    out = []
    for key, value in sorted(config.items()):
        if key in (*_IGNORED, "model", "features"):
            continue
        if key == "sectors" and value not in (None, "auto"):
            value = Path(str(value)).name
        out.append((key, json.dumps(value, sort_keys=True)))
    return tuple(out)


def read_runs(runs: Sequence[str | os.PathLike[str]], stages: bool = False) -> list[RunResult]:
    """Read the config and test metrics of each run directory.

    Parameters
    ----------
    runs : sequence of path-like
        Run directories written by ``seqpgm market train``.
    stages : bool
        Also give, for each MRF model run, results of its earlier stages, from the same run's
        ``metrics.json``: its network alone (``stage="without_mrf"``) and, when the
        end-to-end stage ran, the two-stage model before it (``stage="without_e2e"``). Their
        rows come before the model's own in the table.

    Returns
    -------
    list of RunResult
        A run whose training has not finished gives one result with ``unfinished`` set (and
        no metrics): :func:`format_runs_table` lists it below the table.

    Raises
    ------
    InputError
        For no run directories.
    DataError
        For a directory without a readable config.json, or a finished run's metrics that
        lack a value of table 5.2.
    """
    if not runs:
        raise InputError("give at least one run directory")
    out = []
    for run in map(Path, runs):
        if not (run / "config.json").is_file():
            raise DataError(f"{run} holds no config.json: it is not a seqpgm market run")
        saved = _read(run / "config.json")
        try:
            config = saved["config"]
            source = str(saved["data"]["source"])
            features, model = str(config["features"]), str(config["model"])
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(
                f"{run}: config.json lacks {exc} (written by an older seqpgm?)"
            ) from None
        settings = _settings(config)
        why = _unfinished(run, config)
        if why is not None:
            out.append(RunResult(run, features, model, settings, source, {}, {}, unfinished=why))
            continue
        metrics = _read(run / "metrics.json")
        try:
            majority_class, majority = _majority(float(metrics["up_rate"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise DataError(
                f"{run}: metrics.json lacks {exc} (written by an older seqpgm?)"
            ) from None
        if metrics.get("split", "test") != "test":
            raise DataError(f"{run / 'metrics.json'} holds {metrics['split']!r} metrics, not test")
        levels = [(None, metrics)]
        levels += [(stage, metrics.get(stage)) for stage in (_STAGES if stages else ())]
        for stage, level in levels:
            if not isinstance(level, dict):
                continue  # not an MRF model, or no end-to-end stage
            try:
                scores = {k: float(level[k]) for k in METRICS}
            except (KeyError, TypeError, ValueError) as exc:
                what = f"{stage} lacks" if stage else "the test metrics lack"
                raise DataError(f"{run / 'metrics.json'}: {what} {exc}") from None
            rate = level.get("predicted_up_rate")
            constant = None if rate is None else constant_class(float(rate))
            result = RunResult(run, features, model, settings, source, scores, majority, stage)
            out.append(replace(result, majority_class=majority_class, constant=constant))
    return out


def _dataset_labels(sources: Sequence[str]) -> dict[str, str]:
    """The shortest trailing parts of the data paths that tell the datasets apart.

    A file name that every source shares (``bars.parquet``, as ``seqpgm market synth``
    writes it) says nothing: the folders name the datasets then (``csi200``, ``csi300``).
    """
    parts = {s: Path(s).parts for s in sources}
    names = {p[-1] for p in parts.values() if p}
    if len(names) == 1 and all(len(p) > 1 for p in parts.values()):
        parts = {s: p[:-1] for s, p in parts.items()}
    depth = 1
    while depth < max(len(p) for p in parts.values()):
        labels = {s: "/".join(p[-depth:]) for s, p in parts.items()}
        if len(set(labels.values())) == len(labels):
            return labels
        depth += 1
    return {s: s for s in sources}


@dataclass(frozen=True)
class _Cell:
    mean: float
    std: float  # NaN for one run: a sample std needs two
    n: int
    constant: tuple[str, ...] = ()  # the constant answer of each run that gives one


def _cell(values: list[float], constant: tuple[str, ...] = ()) -> _Cell:
    array = 100.0 * np.asarray(values)
    std = float(array.std(ddof=1)) if array.size > 1 else float("nan")
    return _Cell(float(array.mean()), std, int(array.size), constant)


_RowKey = tuple[str, str, str, tuple[tuple[str, str], ...]]
"""A row: (features, model, stage or "", settings)."""


def _row_key(result: RunResult) -> _RowKey:
    return (result.features, result.model, result.stage or "", result.settings)


def _row_keys(results: list[RunResult]) -> list[_RowKey]:
    def order(key: _RowKey) -> tuple:
        features, model, stage, settings = key
        rank = _MODEL_ORDER.index(model) if model in _MODEL_ORDER else len(_MODEL_ORDER)
        # a model's earlier stages first (network alone, two stages), then the model
        stage_rank = list(_STAGES).index(stage) if stage else len(_STAGES)
        return (features != "indicator", features, rank, model, settings, stage_rank)

    return sorted({_row_key(r) for r in results}, key=order)


def _row_label(key: _RowKey, keys: list[_RowKey]) -> str:
    """Model name, with the settings that tell it apart from rows of the same model."""
    _, model, stage, settings = key
    label = _MODEL_NAMES.get(model, model) + (f": {_STAGES[stage]}" if stage else "")
    others = [k[3] for k in keys if k[:3] == key[:3] and k != key]
    if others:
        differ = [
            f"{name}={json.loads(value)}"
            for name, value in settings
            if any(dict(o).get(name) != value for o in others)
        ]
        label += f" ({', '.join(differ)})"
    return label


def _majority_label(results: list[RunResult], features: str, labels: dict[str, str]) -> str:
    """``majority class ('not up')``, or the class per dataset where the datasets differ."""
    chosen = {r.dataset: r.majority_class for r in results if r.features == features}
    classes = sorted(set(chosen.values()))
    if len(classes) == 1:
        return f"{MAJORITY} ({classes[0]!r})"
    per = "; ".join(f"{labels[d]}: {c!r}" for d, c in sorted(chosen.items()))
    return f"{MAJORITY} ({per})"


def _grid(results: list[RunResult]) -> tuple[list[str], list[tuple[str, str]], dict, dict]:
    """Datasets, rows (data set, label), cells and the bold flags."""
    datasets = sorted({r.dataset for r in results})
    labels = _dataset_labels(datasets)
    keys = _row_keys(results)
    rows: list[tuple[str, str]] = []
    majority_rows: dict[str, int] = {}  # feature set → the row of its majority baseline
    key_rows: dict[_RowKey, int] = {}
    for key in keys:
        group = _FEATURE_NAMES.get(key[0], key[0])
        if key[0] not in majority_rows:
            majority_rows[key[0]] = len(rows)
            rows.append((group, _majority_label(results, key[0], labels)))
        key_rows[key] = len(rows)
        rows.append((group, _row_label(key, keys)))
    cells: dict[tuple[int, str, str], _Cell] = {}
    for d in datasets:
        mine = [r for r in results if r.dataset == d]
        for metric in METRICS:
            # One test set per feature set (the indicators' warm-up bars leave samples out),
            # one baseline each: runs differ in it only by their training split.
            for features, i in majority_rows.items():
                majority = sorted({r.majority[metric] for r in mine if r.features == features})
                if majority:
                    cells[i, d, metric] = _cell(majority)
            for key, i in key_rows.items():
                chosen = [r for r in mine if _row_key(r) == key]
                if chosen:
                    constant = tuple(r.constant for r in chosen if r.constant)
                    cells[i, d, metric] = _cell([r.metrics[metric] for r in chosen], constant)
    bold = {}
    baselines = {i: features for features, i in majority_rows.items()}
    row_features = {i: key[0] for key, i in key_rows.items()}
    for d in datasets:
        for metric in METRICS:
            # A constant answer is no model, and merely tying the majority answer is no win.
            means = {
                i: c.mean
                for (i, dd, m), c in cells.items()
                if dd == d and m == metric and i not in baselines and not c.constant
            }
            best = max(means.values()) if means else None
            for i, mean in means.items():
                floor = cells.get((majority_rows[row_features[i]], d, metric))
                beats = floor is None or mean > floor.mean + 1e-9
                bold[i, d, metric] = beats and bool(np.isclose(mean, best, rtol=0, atol=1e-9))
    return datasets, rows, cells, bold


def _text(cell: _Cell, mark: bool = True) -> str:
    """``mean`` or ``mean ± std (n)``; with ``mark``, the constant runs said (the first
    metric's cell of each dataset carries the mark, not all four)."""
    constant = cell.constant if mark else ()
    if cell.n == 1:
        return f"{cell.mean:.2f}" + (f" (constant {constant[0]!r})" if constant else "")
    count = f"; {len(constant)} constant" if constant else ""
    return f"{cell.mean:.2f} ± {cell.std:.2f} ({cell.n}{count})"


CONSTANT_NOTE = (
    "constant: the model answers that class for at least 99 % of the test samples (it has "
    "learned no more than a constant); such a cell is never bold."
)


def _notes(results: list[RunResult], cells: dict) -> list[str]:
    """What goes below the table: the constant cells' meaning, the unfinished runs."""
    notes = [CONSTANT_NOTE] if any(c.constant for c in cells.values()) else []
    unfinished = [r for r in results if r.unfinished]
    if unfinished:
        notes.append(f"not in the table, training not finished ({len(unfinished)}):")
        notes += [f"  {r.path}: {r.unfinished}" for r in unfinished]
    return notes


def format_runs_table(results: list[RunResult], fmt: str = "markdown") -> str:
    """Table 5.2's layout of ``results`` as Markdown, CSV (long form) or LaTeX.

    Parameters
    ----------
    results : list of RunResult
        From :func:`read_runs`.
    fmt : {'markdown', 'csv', 'latex'}
        CSV gives one line per (row, dataset, metric): mean, std, n and whether it is best.

    Returns
    -------
    str
        Percentages with two decimals; ``mean ± std (n)`` for a group of several runs, and
        a cell's constant runs marked; then (Markdown, LaTeX) notes: what "constant" means,
        and the runs not finished, which are left out of the table. CSV has a ``constant``
        column (how many of the cell's runs answer one class) and an empty ``std`` for one
        run (a sample std is undefined there); its unfinished runs are left out.
    """
    if fmt not in ("markdown", "csv", "latex"):
        raise InputError(f"format must be markdown, csv or latex, got {fmt!r}")
    finished = [r for r in results if not r.unfinished]
    notes = _notes(results, {})
    if not finished:
        return "\n".join(["no finished run to tabulate", *notes])
    datasets, rows, cells, bold = _grid(finished)
    notes = _notes(results, cells)
    labels = _dataset_labels(datasets)
    if fmt == "csv":
        lines = ["data_set,model,dataset,metric,mean,std,n,constant,best"]
        for (i, d, metric), cell in cells.items():
            group, name = rows[i]
            best = bool(bold.get((i, d, metric), False))
            std = "" if cell.n == 1 else f"{cell.std:.4f}"
            lines.append(
                f'{group},"{name}","{labels[d]}",{metric},{cell.mean:.4f},{std},'
                f"{cell.n},{len(cell.constant)},{str(best).lower()}"
            )
        return "\n".join(lines)
    strong = "**{}**" if fmt == "markdown" else "\\textbf{{{}}}"
    header = ["Data set", "Model"] + [
        f"{labels[d]} {_METRIC_NAMES[m]}" for d in datasets for m in METRICS
    ]
    body = []
    for i, (group, name) in enumerate(rows):
        line = [group, name]
        for d in datasets:
            for metric in METRICS:
                cell = cells.get((i, d, metric))
                text = "" if cell is None else _text(cell, metric == METRICS[0])
                line.append(strong.format(text) if bold.get((i, d, metric)) else text)
        body.append(line)
    if fmt == "markdown":
        out = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        out += ["| " + " | ".join(line) + " |" for line in body]
        return "\n".join(out + (["", *notes] if notes else []))
    escape = str.maketrans({"_": r"\_", "%": r"\%", "&": r"\&", "±": r"$\pm$"})
    out = [
        "\\begin{tabular}{ll" + "r" * (len(header) - 2) + "}",
        "\\hline",
        " & ".join(h.translate(escape) for h in header) + " \\\\",
        "\\hline",
    ]
    out += [" & ".join(c.translate(escape) for c in line) + " \\\\" for line in body]
    out += ["\\hline", "\\end{tabular}"]
    return "\n".join(out + [f"% {note}" for note in notes])
