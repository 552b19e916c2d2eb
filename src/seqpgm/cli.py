"""The ``seqpgm`` command line: one sub-command group per part (``mrf``, ``rl``, ``market``)
and ``demo``.

Errors a user can cause end the command with one line on stderr and exit status 1, never a
traceback; wrong options are reported by the parser with exit status 2.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from seqpgm import __version__
from seqpgm._util.options import Threads
from seqpgm._util.threads import DEFAULT_THREADS, use_threads
from seqpgm.errors import InterruptedRunError, SeqpgmError
from seqpgm.market._cli import app as market_app
from seqpgm.mrf._cli import app as mrf_app
from seqpgm.rl._cli import app as rl_app

app = typer.Typer(
    rich_markup_mode=None,  # plain help: square brackets stay, flags get no <bool>
    name="seqpgm",
    help="Skill-Action RL, higher-order MRFs and MRF-coupled stock prediction "
    "(the systems of the thesis 'Sequence learning using deep neural networks with "
    "flexibility and interpretability').",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    context_settings={"help_option_names": ["-h", "--help"]},
)
# click would cut a group's help at its first period ("thesis ch."): each summary is given whole
app.add_typer(mrf_app, name="mrf", short_help="Binary MRFs with lower linear envelope potentials.")
app.add_typer(
    rl_app, name="rl", short_help="Skill-Action RL and its baselines: train, evaluate, plot."
)
app.add_typer(
    market_app,
    name="market",
    short_help="Stock movement prediction (thesis ch. 5): data to tables.",
)


def _print_version(value: bool) -> None:
    if value:
        typer.echo(f"seqpgm {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_print_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """seqpgm command line."""


@app.command(short_help="Run the main jobs end to end on built-in data (minutes).")
def demo(
    out: Annotated[Path, typer.Option(help="Directory for the demo's outputs.")] = Path("demo-out"),
    quick: Annotated[
        bool, typer.Option(help="A tiny market and one epoch for the market chain (for tests).")
    ] = False,
    threads: Threads = DEFAULT_THREADS,
) -> None:
    """Run the main jobs end to end on built-in data, each for a short while.

    The demo's own outputs in OUT are replaced on every run.
    """
    use_threads(threads)
    from seqpgm.mrf._cli import run_inference_demo
    from seqpgm.mrf.experiments import run_checkerboard

    typer.echo("== MRF: exact MAP inference on a noisy 128x128 checkerboard ==")
    run_inference_demo(out / "mrf")
    typer.echo("== MRF: learning the envelope, LSSVM vs Gould-2015 SSVM (thesis §4.4.2) ==")
    run_checkerboard(
        "monotonous", ("lssvm", "ssvm"), 1, out / "mrf-learning", echo=typer.echo, overwrite=True
    )
    typer.echo("== RL: a short Skill-Action run on InvertedPendulum-v5 (thesis Algorithm 1) ==")
    _rl_demo(out / "rl-sa", threads)
    typer.echo(
        "== Market: DARNN and DARNN+MRFs on a synthetic lead-lag market, table 5.2's layout "
        "and fig. 5.3 (thesis §5.2-5.4) =="
    )
    from seqpgm.market._cli import run_market_demo

    run_market_demo(out / "market", epochs=1 if quick else 3, quick=quick, threads=threads)
    typer.echo(f"demo outputs are in {out}")


def _rl_demo(out: Path, threads: int) -> None:
    import shutil

    from seqpgm.rl.training import evaluate, train

    shutil.rmtree(out, ignore_errors=True)  # the demo's own run, replaced each time
    hparams = {"num_threads": threads}
    summary = train("sa", "InvertedPendulum-v5", 20_480, 0, out, hparams=hparams, progress=False)
    result = evaluate(out, episodes=5, deterministic=True)
    typer.echo(
        f"SA, {summary['steps']} steps: mean training return of the last 20 episodes "
        f"{summary['final_return_20']:.1f} (a random policy: ≈ 8); evaluation over 5 "
        f"episodes {result['mean']:.1f} ± {result['std']:.1f}; run directory {out}"
    )


def main(argv: list[str] | None = None) -> None:
    """Entry point of the ``seqpgm`` script and of ``python -m seqpgm``."""
    try:
        app(args=argv, prog_name="seqpgm")
    except InterruptedRunError as exc:
        typer.echo(f"seqpgm: {exc}", err=True)
        sys.exit(128 + exc.signal_number)
    except SeqpgmError as exc:
        typer.echo(f"seqpgm: error: {exc}", err=True)
        sys.exit(1)
