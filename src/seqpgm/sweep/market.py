"""Market sweeps: model × feature set × seed × dataset grids of ``seqpgm market train`` runs
(``seqpgm market sweep``).

The config (``experiments/market_table52.toml`` is one)::

    [grid]                          # required
    models = ["darnn", "mmpl", "mmpl-mrf"]
    features = ["market", "indicator"]
    seeds = [0, 1, 2]
    epochs = 5
    threads = 1                     # optional: torch threads of each run (its CPU request)

    [datasets.synthetic]            # required, one table or more: a synthetic market …
    synthetic = { sectors = 4, stocks_per_sector = 6, days = 20, seed = 0 }

    # (regimes = true: with the sector volatility regimes of `market synth --regimes`)
    [datasets.shuffled]             # … the same bars with shuffled sector labels (a control) …
    synthetic = { sectors = 4, stocks_per_sector = 6, days = 20, seed = 0, shuffle_sectors = 0 }

    [datasets.csi]                  # … or bar data of your own
    bars = "data/csi/bars.parquet"  # a bar file or a directory of them
    sectors = "data/csi/sectors.csv"  # optional ("auto": clustered); the MRF models need it
    tz = "Asia/Shanghai"            # optional, as `market train`: tz, adjust, policy, n_sectors

    [train]                         # optional: `market train` settings of every model …
    batch_size = 256
    [train.mmpl]                    # … and of one, overriding them
    dropout = 0.2

Relative paths are relative to the config file's directory. A synthetic market is written
once, by the first run that needs it, into ``OUT/.sweep/markets/NAME/`` (the options of
``seqpgm market synth``). A run is named ``DATASET_MODEL_FEATURES_sSEED``
(``synthetic_mmpl-mrf_market_s0``) and is an ordinary ``market train`` run directory, so
``seqpgm market table OUT/*`` (or ``OUT`` itself) tabulates the grid as table 5.2. Runs start
seed by seed, so that a grid stopped early has every (dataset, features, model) once.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

from seqpgm._util.keys import check_known_keys
from seqpgm._util.threads import torch_threads
from seqpgm.errors import ConfigError, SeqpgmError
from seqpgm.sweep._locks import wait_for_lock
from seqpgm.sweep.plan import (
    SWEEP_DIR,
    SweepPlan,
    SweepRun,
    check_run_fits,
    read_sweep_config,
    run_config,
    run_name,
    sweep_run_dirs,
)

__all__ = [
    "MARKETS_DIR",
    "plan_market_sweep",
    "read_market_results",
    "sweep_run_dirs",
    "train_market_run",
]

MARKETS_DIR = "markets"
"""Where, under ``OUT/.sweep/``, the sweep's synthetic markets are written."""

_TABLES = ("grid", "datasets", "train")
_GRID_REQUIRED = ("models", "features", "seeds", "epochs")
_GRID_OPTIONAL = ("threads",)
_RESULT_COLUMNS = ("epochs", "accuracy_%", "f1_%")
_SYNTHETIC_OPTIONS = {
    "sectors": 1, "stocks_per_sector": 1, "days": 2, "seed": 0, "shuffle_sectors": 0,
    "regimes": None,
}  # fmt: skip
"""The options of ``seqpgm market synth`` a synthetic dataset takes, with the least values of
the integer ones (``regimes`` is a boolean)."""
_SYNTHETIC_DEFAULTS = {"sectors": 4, "stocks_per_sector": 6, "days": 20, "seed": 0}
"""Those a dataset that leaves them out gets; ``shuffle_sectors`` and ``regimes`` have none
(absent: the planted sectors, no volatility regimes), so that the spec of a market without
them stays what it was."""
_DATA_KEYS = ("bars", "sectors", "n_sectors", "tz", "adjust", "policy")
_SPEC_FILE = "spec.json"  # written last: a market with it is complete
_LOCK_WAIT_S = 600.0  # writing the largest synthetic market the thesis needs takes seconds


def plan_market_sweep(config: Path, out: Path) -> SweepPlan:
    """The checked runs of a market sweep config for the sweep directory ``out``.

    Every run's settings are checked as ``market train`` checks them (model, feature set,
    every ``[train]`` key and value, sectors for the MRF models), and every data and sectors
    file is looked at, so a typo anywhere in the grid is refused before any run starts; a run
    directory that ``out`` already holds must be a run of the same settings. Planning writes
    nothing.

    Raises
    ------
    ConfigError
        Naming the file, the table and the key or value that is wrong, or the run directory
        that does not match the config.
    """
    tables = read_sweep_config(config)
    where = str(config)
    check_known_keys(tables, _TABLES, f"{where}: tables", what="table")
    grid = _table(tables, "grid", where, "models, features, seeds, epochs")
    missing = [key for key in _GRID_REQUIRED if key not in grid]
    if missing:
        raise ConfigError(
            f"{where}: [grid] needs {', '.join(missing)} (models, features, seeds: lists; "
            "epochs: an int)"
        )
    check_known_keys(grid, [*_GRID_REQUIRED, *_GRID_OPTIONAL], f"{where}: [grid]")
    models = _choices(grid["models"], f"{where}: grid.models", "model", _run_models())
    features = _choices(grid["features"], f"{where}: grid.features", "feature set", _features())
    seeds = _seeds(grid["seeds"], f"{where}: grid.seeds")
    epochs = _positive_int(grid["epochs"], f"{where}: grid.epochs")
    threads = _positive_int(grid.get("threads", 1), f"{where}: grid.threads")
    datasets = _datasets(tables, config.parent, out.resolve(), models, where)
    settings = _train_settings(tables, models, where)

    runs = []
    for seed in seeds:
        for name, data in datasets.items():
            for feature_set in features:
                for model in models:
                    run = run_name(name, model, feature_set, f"s{seed}")
                    values = {
                        **settings[model],
                        **data["train"],
                        "model": model,
                        "features": feature_set,
                        "seed": seed,
                        "epochs": epochs,
                    }
                    train_config = _train_config(values, f"{where}: run {run}")
                    arguments = {
                        "config": train_config,
                        "threads": threads,
                        "synthetic": data["synthetic"],
                    }
                    finished = _existing_run(out / run, train_config)
                    target = f"{__name__}:train_market_run"
                    runs.append(SweepRun(run, target, arguments, threads, finished))
    return SweepPlan(runs, _RESULT_COLUMNS, read_market_results, source=where)


def train_market_run(
    run_dir: Path,
    echo: Callable[[str], None],
    *,
    config: dict[str, Any],
    threads: int,
    synthetic: dict[str, Any] | None,
) -> None:
    """A sweep worker's target: train (or resume) the ``market train`` run in ``run_dir``.

    Parameters
    ----------
    run_dir : Path
        The run directory (empty for a new run).
    echo : callable
        Receives the run's progress lines.
    config : dict
        A :class:`~seqpgm.market.training.TrainConfig` as :meth:`to_dict` gives it.
    threads : int
        torch CPU threads of the run.
    synthetic : dict or None
        The options of the synthetic market at ``config["data"]``, written first when it is
        not there yet (by whichever run gets to it first; the others wait for it).
    """
    from seqpgm.market.training import TrainConfig, train

    train_config = TrainConfig.from_dict(config)
    if synthetic is not None:
        _ensure_synthetic(Path(train_config.data).parent, synthetic, echo)
    if _finished(run_dir, train_config.epochs):
        echo(f"{run_dir} is finished already")
        return
    resume = (run_dir / "config.json").is_file()
    with torch_threads(threads):
        metrics = train(train_config, run_dir, resume=resume, echo=echo, progress=False)
    echo(f"test accuracy {100 * metrics['accuracy']:.2f} %, F1 {100 * metrics['f1']:.2f} %")


def read_market_results(run_dir: Path) -> dict[str, Any]:
    """``epochs`` (trained so far, from curves.csv), and the test ``accuracy_%`` and ``f1_%``
    (percent, from metrics.json; None before the run finished)."""
    curves = run_dir / "curves.csv"
    metrics = run_dir / "metrics.json"
    try:
        lines = curves.read_text(encoding="utf-8").splitlines() if curves.is_file() else []
        values = json.loads(metrics.read_text(encoding="utf-8")) if metrics.is_file() else {}
        accuracy, f1 = values.get("accuracy"), values.get("f1")
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, AttributeError) as exc:
        raise SeqpgmError(f"{run_dir}'s results cannot be read: {exc!r}") from None
    return {
        "epochs": max(len(lines) - 1, 0),  # a header, then one line per epoch
        "accuracy_%": None if accuracy is None else 100 * float(accuracy),
        "f1_%": None if f1 is None else 100 * float(f1),
    }


# -- the config's parts --------------------------------------------------------------------------


def _run_models() -> tuple[str, ...]:
    from seqpgm.market.models import RUN_MODELS

    return tuple(RUN_MODELS)


def _features() -> tuple[str, ...]:
    from seqpgm.market.indicators import FEATURE_SETS

    return tuple(FEATURE_SETS)


def _table(tables: dict[str, Any], name: str, where: str, needs: str | None = None) -> dict:
    if name not in tables:
        if needs is not None:
            raise ConfigError(f"{where} has no [{name}] table ({needs})")
        return {}
    table = tables[name]
    if not isinstance(table, dict):
        raise ConfigError(f"{where}: {name} must be a table ([{name}]), got {table!r}")
    return table


def _choices(values: Any, where: str, what: str, valid: tuple[str, ...]) -> list[str]:
    if (
        not isinstance(values, list)
        or not values
        or not all(isinstance(v, str) and v for v in values)
    ):
        raise ConfigError(f"{where} must be a non-empty list of names, got {values!r}")
    twice = sorted({v for v in values if values.count(v) > 1})
    if twice:
        raise ConfigError(f"{where} lists {', '.join(map(repr, twice))} more than once")
    check_known_keys(values, valid, where, what=what)
    return list(values)


def _seeds(values: Any, where: str) -> list[int]:
    ok = (
        isinstance(values, list)
        and values
        and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in values)
    )
    if not ok:
        raise ConfigError(f"{where} must be a non-empty list of integers ≥ 0, got {values!r}")
    if len(set(values)) != len(values):
        raise ConfigError(f"{where} lists a seed more than once: {values!r}")
    return list(values)


def _positive_int(value: Any, where: str, least: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < least:
        raise ConfigError(f"{where} must be an integer ≥ {least}, got {value!r}")
    return value


def _datasets(
    tables: dict[str, Any], base: Path, out: Path, models: list[str], where: str
) -> dict[str, dict[str, Any]]:
    """Each dataset's ``market train`` data settings and, for a synthetic one, its options."""
    table = _table(
        tables,
        "datasets",
        where,
        "one [datasets.NAME] table or more, each with bars = FILE (and sectors = FILE) or "
        "synthetic = {days = …}",
    )
    if not table:
        raise ConfigError(f"{where}: [datasets] names no dataset; add a [datasets.NAME] table")
    seen: dict[str, str] = {}
    datasets = {}
    for name, spec in table.items():
        here = f"{where}: [datasets.{name}]"
        safe = run_name(name)
        if not safe:
            raise ConfigError(f"{here}: the name must hold a letter or digit")
        if safe in seen:
            raise ConfigError(
                f"{where}: datasets {seen[safe]!r} and {name!r} give the same run directory "
                f"names ({safe}_…); rename one of them"
            )
        seen[safe] = name
        if not isinstance(spec, dict):
            raise ConfigError(f"{here} must be a table, got {spec!r}")
        if "synthetic" in spec:
            datasets[name] = _synthetic_dataset(spec, out / SWEEP_DIR / MARKETS_DIR / safe, here)
        elif "bars" in spec:
            datasets[name] = _file_dataset(spec, base, models, here)
        else:
            raise ConfigError(
                f"{here} needs bars = FILE (a bar file or directory, with sectors = FILE for "
                "the MRF models) or synthetic = {sectors = …, stocks_per_sector = …, days = …, "
                "seed = …}"
            )
    return datasets


def _synthetic_dataset(spec: dict[str, Any], directory: Path, where: str) -> dict[str, Any]:
    check_known_keys(spec, ["synthetic"], where)
    options = spec["synthetic"]
    if not isinstance(options, dict):
        raise ConfigError(f"{where}: synthetic must be a table of options, got {options!r}")
    check_known_keys(options, _SYNTHETIC_OPTIONS, f"{where}: synthetic", what="option")
    options = {**_SYNTHETIC_DEFAULTS, **options}
    if options.get("regimes") is False:
        del options["regimes"]  # the spec of the market without them
    for key, value in options.items():
        if key == "regimes":
            if not isinstance(value, bool):
                raise ConfigError(
                    f"{where}: synthetic.regimes must be true or false, got {value!r}"
                )
        else:
            _positive_int(value, f"{where}: synthetic.{key}", _SYNTHETIC_OPTIONS[key])
    existing = directory / _SPEC_FILE
    if existing.is_file():
        try:
            saved = json.loads(existing.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise ConfigError(f"{existing} cannot be read: {exc!r}; move it away") from None
        if saved != options:
            raise ConfigError(
                f"{where}: the sweep's market in {directory} was written with {saved}, the "
                f"config gives {options}; use another --out, or move the sweep away"
            )
    return {
        "train": {
            "data": str(directory / "bars.parquet"),
            "sectors": str(directory / "sectors.csv"),
        },
        "synthetic": options,
    }


def _file_dataset(
    spec: dict[str, Any], base: Path, models: list[str], where: str
) -> dict[str, Any]:
    """A dataset of the user's files, loaded once here as ``market train`` loads it, so that bad
    data, or sectors that do not fit it, fail the sweep before any run starts."""
    from seqpgm.market.data import LoadPolicy, load_bars, read_sectors
    from seqpgm.market.models import MRF_MODELS
    from seqpgm.market.mrf_head import sector_assignment
    from seqpgm.market.training import AUTO_SECTORS

    check_known_keys(spec, _DATA_KEYS, where)
    bars_path = _path(spec["bars"], base, f"{where}: bars")
    if not bars_path.exists():
        raise ConfigError(f"{where}: bars {bars_path} does not exist")
    values: dict[str, Any] = {"data": str(bars_path)}
    sectors = spec.get("sectors")
    if sectors is not None and sectors != AUTO_SECTORS:
        sectors = str(_path(sectors, base, f"{where}: sectors"))
    values["sectors"] = sectors
    values.update(
        {key: spec[key] for key in ("n_sectors", "tz", "adjust", "policy") if key in spec}
    )
    adjust = values.get("adjust", False)
    if not isinstance(adjust, bool):
        raise ConfigError(f"{where}: adjust must be true or false, got {adjust!r}")
    try:
        policy = LoadPolicy.parse(values.get("policy", {}))
        bars = load_bars(bars_path, policy, values.get("tz"), adjust)
        if sectors is not None and sectors != AUTO_SECTORS:
            found = read_sectors(sectors, bars.symbols)
            if any(model in MRF_MODELS for model in models):  # the MRF's cliques: disjoint
                sector_assignment(found, bars.symbols)
    except SeqpgmError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    return {"train": values, "synthetic": None}


def _path(value: Any, base: Path, where: str) -> Path:
    if not isinstance(value, str) or not value:
        raise ConfigError(f"{where} must be a path (a string), got {value!r}")
    path = Path(value).expanduser()
    return (path if path.is_absolute() else base / path).resolve()


def _train_settings(
    tables: dict[str, Any], models: list[str], where: str
) -> dict[str, dict[str, Any]]:
    """Each model's ``market train`` settings: [train]'s plain keys, then its own sub-table."""
    import dataclasses

    from seqpgm.market.training import TrainConfig

    table = _table(tables, "train", where)
    fixed = {"data", "model", "features", "seed", "epochs", *_DATA_KEYS}
    settable = sorted(f.name for f in dataclasses.fields(TrainConfig) if f.name not in fixed)
    run_models = _run_models()
    shared = {key: value for key, value in table.items() if key not in run_models}
    by_model = {key: value for key, value in table.items() if key in run_models}
    for key in shared:
        if key in fixed:
            raise ConfigError(
                f"{where}: [train] cannot set {key}: it is the grid's ([grid] models, features, "
                "seeds, epochs) or a dataset's ([datasets.NAME] bars, sectors, tz, …)"
            )
    check_known_keys(shared, settable, f"{where}: [train]", what="setting")
    check_known_keys(by_model, models, f"{where}: [train] sub-tables", what="model of the grid")
    merged = {}
    for model in models:
        own = by_model.get(model, {})
        if not isinstance(own, dict):
            raise ConfigError(f"{where}: train.{model} must be a table, got {own!r}")
        check_known_keys(own, settable, f'{where}: [train."{model}"]', what="setting")
        merged[model] = {**shared, **own}
    return merged


def _train_config(values: dict[str, Any], where: str) -> dict[str, Any]:
    """The run's TrainConfig, checked, as the plain JSON values its config.json records."""
    from seqpgm.market.training import TrainConfig

    try:
        checked = TrainConfig.from_dict(values, where=where)
    except ConfigError as exc:
        message = str(exc)
        raise ConfigError(message if message.startswith(where) else f"{where}: {message}") from None
    return json.loads(json.dumps(checked.to_dict()))  # tuples as lists, as config.json has them


# -- runs that --out holds -----------------------------------------------------------------------


def _existing_run(run_dir: Path, config: dict[str, Any]) -> bool:
    """Whether the run is finished already; a directory that holds another run (different
    settings), or files that are not a run, is refused."""
    config_path = run_config(run_dir)
    if config_path is None:
        return False
    try:
        saved = json.loads(config_path.read_text(encoding="utf-8"))["config"]
        differ = sorted(
            key for key in {*saved, *config} - {"epochs"} if saved.get(key) != config.get(key)
        )
        saved_epochs = int(saved["epochs"])
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ConfigError(f"{config_path} cannot be read as a run's config: {exc!r}") from None
    check_run_fits(
        run_dir,
        {key: (saved.get(key), config.get(key)) for key in differ},
        "epochs",
        saved_epochs,
        config["epochs"],
    )
    return _finished(run_dir, config["epochs"])


def _finished(run_dir: Path, epochs: int) -> bool:
    """The checkpoint holds ``epochs`` whole epochs and metrics.json was written after it
    (a run resumed for more epochs keeps its older metrics.json until it ends)."""
    import torch

    checkpoint, metrics = run_dir / "checkpoint.pt", run_dir / "metrics.json"
    if not (checkpoint.is_file() and metrics.is_file()):
        return False
    if metrics.stat().st_mtime_ns < checkpoint.stat().st_mtime_ns:
        return False
    try:
        state = torch.load(checkpoint, map_location="cpu", weights_only=True)
    except Exception:  # unreadable: not finished; resuming says what is wrong with it
        return False
    return isinstance(state, dict) and state.get("epoch") == epochs and state.get("partial") is None


# -- synthetic markets ---------------------------------------------------------------------------


def _ensure_synthetic(
    directory: Path, options: dict[str, Any], echo: Callable[[str], None]
) -> None:
    """Write the synthetic market of ``options`` into ``directory`` unless it is there; runs of
    the sweep that need it at once wait for the first (one ``flock`` per market)."""
    from seqpgm._util.io import write_json
    from seqpgm.market.synthetic import write_synthetic

    directory.parent.mkdir(parents=True, exist_ok=True)
    with open(directory.parent / f"{directory.name}.lock", "a", encoding="utf-8") as handle:
        wait_for_lock(
            handle,
            _LOCK_WAIT_S,
            f"the synthetic market in {directory} was held by another process",
            poll_s=0.2,
        )
        spec = directory / _SPEC_FILE
        if spec.is_file() and json.loads(spec.read_text(encoding="utf-8")) == options:
            return
        spec.unlink(missing_ok=True)  # the market is incomplete until its spec is back
        write_synthetic(
            directory,
            overwrite=True,
            n_sectors=options["sectors"],
            stocks_per_sector=options["stocks_per_sector"],
            days=options["days"],
            seed=options["seed"],
            shuffle_sectors=options.get("shuffle_sectors"),
            regimes=options.get("regimes", False),
        )
        write_json(spec, options)
        size = math.prod(options[key] for key in ("sectors", "stocks_per_sector"))
        echo(f"wrote the synthetic market {directory} ({size} symbols × {options['days']} days)")
