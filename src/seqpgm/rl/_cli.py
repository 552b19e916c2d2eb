"""``seqpgm rl …`` commands (imports nothing heavy until a command runs)."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from seqpgm.rl._registry import ALGORITHM_PATHS

app = typer.Typer(
    rich_markup_mode=None,  # plain help: square brackets stay, flags get no <bool>
    help="Skill-Action and PPO on gymnasium and DeepMind Control tasks: train and evaluate.",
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
