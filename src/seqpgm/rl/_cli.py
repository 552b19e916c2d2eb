"""``seqpgm rl …`` commands."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(
    rich_markup_mode=None,  # plain help: square brackets stay, flags get no <bool>
    help="Skill-Action and PPO on gymnasium and DeepMind Control tasks: train and evaluate.",
    no_args_is_help=True,
)


class Algo(StrEnum):
    """Algorithms of seqpgm.rl.algos."""

    ppo = "ppo"
    sa = "sa"


@app.command("train")
def train_command(
    env: Annotated[str, typer.Option(help="gymnasium id (Box actions) or dmc:domain/task.")],
    out: Annotated[Path, typer.Option(help="Run directory (must be empty unless --resume).")],
    algo: Annotated[Algo, typer.Option(help="Algorithm.")] = Algo.sa,
    steps: Annotated[int, typer.Option(help="Environment steps in total (all envs).")] = 1_000_000,
    seed: Annotated[int, typer.Option(help="Seed of networks, sampling and environments.")] = 0,
    num_envs: Annotated[int, typer.Option(help="Parallel environments (async when > 1).")] = 1,
    config: Annotated[
        Path | None, typer.Option(help="TOML or JSON file of hyper-parameters.")
    ] = None,
    resume: Annotated[bool, typer.Option(help="Continue the run in --out.")] = False,
    snapshot_every: Annotated[int, typer.Option(help="Steps between kept checkpoints.")] = 100_000,
    progress: Annotated[bool, typer.Option(help="Show a progress bar.")] = True,
) -> None:
    """Train one agent; writes config.json, progress.csv, skills.csv, tb/, checkpoints, final.pt."""
    from seqpgm.rl.training import load_hparams, train

    summary = train(
        algo.value,
        env,
        steps,
        seed,
        out,
        num_envs,
        load_hparams(config),
        resume,
        snapshot_every,
        progress,
    )
    typer.echo(
        f"{algo.value} on {env}: {summary['steps']} steps, {summary['episodes']} episodes, "
        f"mean return of the last 20 episodes {summary['final_return_20']:.2f}; run in {out}"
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
