"""``seqpgm rl …`` commands (imports nothing heavy until a command runs)."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from seqpgm.rl._registry import ALGORITHM_PATHS

app = typer.Typer(
    rich_markup_mode=None,  # plain help: square brackets stay, flags get no <bool>
    help="Skill-Action and its baselines on gymnasium and DeepMind Control tasks: train, "
    "evaluate, and plot and tabulate runs.",
    no_args_is_help=True,
)

# the --algo choices: the algorithm registry's names, without importing the algorithms
Algo = StrEnum("Algo", {name: name for name in ALGORITHM_PATHS})  # type: ignore[misc]


@app.command("train")
def train_command(
    out: Annotated[Path, typer.Option(help="Run directory (must be empty unless --resume).")],
    env: Annotated[
        str | None,
        typer.Option(help="gymnasium id (Box actions) or dmc:domain/task; --resume: the run's."),
    ] = None,
    algo: Annotated[Algo | None, typer.Option(help="Algorithm (default: sa).")] = None,
    steps: Annotated[
        int | None, typer.Option(help="Environment steps in total, all envs (default: 1000000).")
    ] = None,
    seed: Annotated[
        int | None, typer.Option(help="Seed of networks, sampling and environments (default: 0).")
    ] = None,
    num_envs: Annotated[
        int | None, typer.Option(help="Parallel environments, async when > 1 (default: 1).")
    ] = None,
    config: Annotated[
        Path | None, typer.Option(help="TOML or JSON file of hyper-parameters.")
    ] = None,
    resume: Annotated[
        bool,
        typer.Option(
            help="Continue the run in --out with its own settings (config.json); options given "
            "must agree with them, and --steps may only grow."
        ),
    ] = False,
    snapshot_every: Annotated[
        int | None, typer.Option(help="Steps between kept checkpoints (default: 100000).")
    ] = None,
    checkpoint_every: Annotated[
        int | None,
        typer.Option(help="Updates between rewrites of checkpoint.pt (default: 5)."),
    ] = None,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Train one agent; writes config.json, progress.csv, skills.csv, tb/, checkpoints, final.pt.

    Ctrl-C or SIGTERM saves a checkpoint and stops; --resume continues from it.
    """
    from seqpgm.rl.training import load_hparams, train

    summary = train(
        algo.value if algo is not None else None,
        env,
        steps,
        seed,
        out,
        num_envs,
        load_hparams(config),
        resume,
        snapshot_every,
        progress,
        checkpoint_every=checkpoint_every,
        echo=lambda message: typer.echo(f"seqpgm: {message}", err=True),
    )
    typer.echo(_summary_line(summary))


def _summary_line(summary: dict[str, Any]) -> str:
    """The closing line of ``rl train``: steps, episodes and the last-20 mean return."""
    count = summary["final_return_episodes"]
    if count == 0:
        recent = "no episode finished yet"
    elif count < 20:
        plural = "s" if count > 1 else ""
        recent = f"mean return of the {count} episode{plural} so far (fewer than 20) "
        recent += f"{summary['final_return_20']:.2f}"
    else:
        recent = f"mean return of the last 20 episodes {summary['final_return_20']:.2f}"
    return (
        f"{summary['algo']} on {summary['env']}: {summary['steps']} steps, "
        f"{summary['episodes']} episodes, {recent}; run in {summary['run']}"
    )


@app.command("eval")
def eval_command(
    run: Annotated[Path, typer.Option(help="A run directory written by `seqpgm rl train`.")],
    episodes: Annotated[int, typer.Option(help="Episodes to run.")] = 10,
    deterministic: Annotated[
        bool, typer.Option(help="Mean actions and most likely skills instead of samples.")
    ] = False,
) -> None:
    """Evaluate a trained agent on fresh episodes; prints mean ± std return."""
    from seqpgm.rl.training import evaluate

    result = evaluate(run, episodes, deterministic)
    typer.echo(
        f"return over {episodes} episodes: {result['mean']:.2f} ± {result['std']:.2f} "
        f"(mean length {sum(result['lengths']) / len(result['lengths']):.1f})"
    )


class Band(StrEnum):
    """What a learning curve's band spans."""

    std = "std"
    sem = "sem"


class TableFormat(StrEnum):
    """How ``rl table`` writes the table."""

    markdown = "markdown"
    csv = "csv"
    latex = "latex"


RunDirs = Annotated[
    list[Path],
    typer.Argument(
        help="Run directories written by `seqpgm rl train`; grouped by the env and algo in "
        "their config.json (never by directory names).",
        metavar="RUN_DIR",
        show_default=False,
    ),
]
LabelBy = Annotated[
    list[str] | None,
    typer.Option(
        help="A hyper-parameter that splits an algorithm's runs into variants, e.g. "
        "skill_entropy_coef (repeatable).",
        show_default=False,
    ),
]


@app.command("plot")
def plot_command(
    run_dirs: RunDirs,
    out: Annotated[Path, typer.Option(help="The PNG to write.")],
    window: Annotated[int, typer.Option(help="Episodes in each run's rolling mean.")] = 20,
    band: Annotated[
        Band, typer.Option(help="Band: ± std over runs, or ± standard error of the mean.")
    ] = Band.std,
    points: Annotated[int, typer.Option(help="Steps in each environment's grid.")] = 200,
    csv: Annotated[
        Path | None, typer.Option(help="Also write the curves (mean, std, sem, n) as CSV.")
    ] = None,
    label_by: LabelBy = None,
    title: Annotated[str | None, typer.Option(help="A title above the panels.")] = None,
) -> None:
    """Learning curves (thesis figure 3.1): training returns, rolling mean per run, mean and band
    over runs; one panel per environment, one colour per algorithm."""
    from seqpgm.rl.analysis import learning_curves, plot_learning_curves
    from seqpgm.rl.analysis._runs import group_notes, load_runs

    label_by = label_by or []
    runs = load_runs(run_dirs, label_by)
    if csv is not None:
        _check_output_file(csv, "--csv")
    curves = learning_curves(run_dirs, window, band.value, points, label_by)
    plot_learning_curves(curves, out, title=title, band=band.value)
    for note in group_notes(runs):
        typer.echo(f"seqpgm: {note}", err=True)
    written = str(out)
    if csv is not None:
        from seqpgm._util.io import atomic_write

        atomic_write(csv, lambda tmp: curves.to_csv(tmp, index=False))
        written += f" and {csv}"
    groups = curves[["env", "label"]].drop_duplicates()
    typer.echo(
        f"wrote {written}: {len(runs)} runs, {groups['env'].nunique()} environment(s), "
        f"{len(groups)} curve(s)"
    )


@app.command("table")
def table_command(
    run_dirs: RunDirs,
    at: Annotated[int, typer.Option(help="The step of the final return (thesis: 1000000).")],
    fmt: Annotated[
        TableFormat, typer.Option("--format", help="markdown, csv or latex.")
    ] = TableFormat.markdown,
    out: Annotated[
        Path | None, typer.Option(help="Write the table here instead of printing it.")
    ] = None,
    upside_down: Annotated[
        bool,
        typer.Option(
            help="For HalfCheetah runs, evaluate the agent at --at and flag runs that spend "
            "more than 10 % of it upside down (other envs are skipped)."
        ),
    ] = True,
    upside_down_episodes: Annotated[
        int, typer.Option(help="Evaluation episodes of the upside-down check.")
    ] = 3,
    label_by: LabelBy = None,
) -> None:
    """Tables 3.1/3.2: mean ± std (n) of the final return at --at (the mean of each run's last
    20 training episodes), algorithms × environments, best in bold; runs that have not
    reached --at are listed below."""
    from seqpgm.rl.analysis import final_returns, results_table
    from seqpgm.rl.analysis._runs import group_notes, load_runs

    label_by = label_by or []
    runs = load_runs(run_dirs, label_by)
    if out is not None:
        _check_output_file(out, "--out")
    final = final_returns(
        run_dirs,
        at,
        upside_down=upside_down,
        upside_down_episodes=upside_down_episodes,
        label_by=label_by,
    )
    text = results_table(final, fmt.value)
    for note in group_notes(runs):
        typer.echo(f"seqpgm: {note}", err=True)
    if out is None:
        typer.echo(text, nl=False)
        return
    from seqpgm._util.io import atomic_write

    atomic_write(out, lambda tmp: tmp.write_text(text, encoding="utf-8"))
    typer.echo(f"wrote {out}: {len(final)} runs, {int((~final['reached']).sum())} not at step {at}")


def _check_output_file(path: Path, option: str) -> None:
    """Refuse an output path that cannot be written before any work is done."""
    from seqpgm.errors import InputError

    if path.is_dir():
        raise InputError(f"{option} {path} is a directory; give a file name")
    if not path.parent.is_dir():
        raise InputError(f"{option} {path}: the directory {path.parent} does not exist")
