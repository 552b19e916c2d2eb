"""``seqpgm mrf …`` commands."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

app = typer.Typer(
    rich_markup_mode=None,  # plain help: square brackets stay, flags get no <bool>
    help="Binary MRFs with lower linear envelope potentials: inference and learning.",
    no_args_is_help=True,
)


class Backend(StrEnum):
    """Max-flow backends (see seqpgm.mrf.map_inference)."""

    auto = "auto"
    separable = "separable"
    pymaxflow = "pymaxflow"
    scipy = "scipy"


def run_inference_demo(
    out: Path,
    size: int = 128,
    square: int = 16,
    eta: tuple[float, float] = (0.1, 0.1),
    seed: int = 0,
    slope: float = 300.0,
    backend: str = "auto",
    overwrite: bool = True,
) -> dict[str, float | int | str]:
    """MAP on a noisy checkerboard with the two-line envelope min(s·W, s·(1 − W)).

    Prints the pixel accuracy and writes ``inference.png`` (truth / noisy input / MAP) and
    ``inference.json`` into ``out``.
    """
    from seqpgm._util.io import output_dir, write_json
    from seqpgm.mrf.datasets import checkerboard
    from seqpgm.mrf.envelope import LowerLinearEnvelope
    from seqpgm.mrf.plots import save_boards

    out = output_dir(out, owns=("inference.png", "inference.json"), overwrite=overwrite)
    mrf, truth = checkerboard("monotonous", size=size, square=square, eta=eta, seed=seed)
    envelope = LowerLinearEnvelope([slope, -slope], [0.0, slope])
    result = mrf.map(envelope, backend=backend)
    accuracy = float(np.mean(result.labels == truth))
    noisy_accuracy = float(np.mean((mrf.unary[:, 1] < mrf.unary[:, 0]) == truth))
    summary: dict[str, float | int | str] = {
        "size": size,
        "square": square,
        "eta0": eta[0],
        "eta1": eta[1],
        "seed": seed,
        "envelope_slope": slope,
        "backend": result.backend,
        "pixel_accuracy": accuracy,
        "unary_only_accuracy": noisy_accuracy,
        "energy": result.energy,
        "map_seconds": result.seconds,
    }
    image = (size, size)
    save_boards(
        out / "inference.png",
        [
            ("ground truth", truth.reshape(image)),
            ("noisy input: evidence for white, −x", -mrf.unary[:, 1].reshape(image)),
            (f"MAP: {accuracy:.2%} correct", result.labels.reshape(image)),
        ],
    )
    write_json(out / "inference.json", summary)
    typer.echo(
        f"pixel accuracy {accuracy:.2%} ({truth.size} pixels; unary alone {noisy_accuracy:.2%}), "
        f"energy {result.energy:.4f}, MAP in {result.seconds * 1e3:.1f} ms ({result.backend})"
    )
    typer.echo(f"wrote {out / 'inference.png'} and {out / 'inference.json'}")
    return summary


@app.command(
    "infer-checkerboard",
    short_help="Exact MAP on a noisy checkerboard with a hand-set envelope (§4.4.2).",
)
def infer_checkerboard(
    out: Annotated[Path, typer.Option(help="Directory for inference.png and inference.json.")],
    size: Annotated[int, typer.Option(min=1, help="Board side in pixels.")] = 128,
    square: Annotated[int, typer.Option(min=1, help="Square (clique) side in pixels.")] = 16,
    eta0: Annotated[float, typer.Option(help="Signal-to-noise η0 of black pixels.")] = 0.1,
    eta1: Annotated[float, typer.Option(help="Signal-to-noise η1 of white pixels.")] = 0.1,
    seed: Annotated[int, typer.Option(help="Seed of the noise.")] = 0,
    slope: Annotated[
        float, typer.Option(help="Slope s of the envelope min(s·W, s·(1 − W)).")
    ] = 300.0,
    backend: Annotated[Backend, typer.Option(help="Inference backend.")] = Backend.auto,
    overwrite: Annotated[bool, typer.Option(help="Replace the outputs of an earlier run.")] = False,
) -> None:
    """Exact MAP on a noisy monotonous checkerboard (thesis §4.4.2) with a hand-set envelope."""
    run_inference_demo(out, size, square, (eta0, eta1), seed, slope, backend.value, overwrite)


class Kind(StrEnum):
    """Checkerboard kinds of thesis §4.4."""

    monotonous = "monotonous"
    unbalanced = "unbalanced"
    uniform = "uniform"
    banded = "banded"


class Method(StrEnum):
    """Learners compared in thesis §4.4."""

    lssvm = "lssvm"
    ssvm = "ssvm"
    both = "both"


@app.command(
    "checkerboard",
    short_help="Learn envelopes on checkerboards: LSSVM and Gould-2015 SSVM (§4.4).",
)
def checkerboard_experiment(
    out: Annotated[Path, typer.Option(help="Directory for results.json and the figures.")],
    kind: Annotated[
        Kind,
        typer.Option(
            help="Board kind (figs. 4.6, 4.8, 4.10; banded: fig. 4.10 as the author generated it)."
        ),
    ] = Kind.monotonous,
    method: Annotated[Method, typer.Option(help="Learner(s) to train.")] = Method.both,
    seeds: Annotated[
        int | None, typer.Option(min=1, help="Train/test board pairs (default 1 or the config's).")
    ] = None,
    config: Annotated[
        Path | None, typer.Option(help="TOML with [board], [lssvm], [ssvm] (and [run]) settings.")
    ] = None,
    black_majority: Annotated[
        float | None,
        typer.Option(min=0.0, max=1.0, help="Share of mostly-black squares (unbalanced boards)."),
    ] = None,
    overwrite: Annotated[bool, typer.Option(help="Replace the results of an earlier run.")] = False,
) -> None:
    """Learn envelopes on a checkerboard, score on it and on a fresh one (thesis §4.4)."""
    import dataclasses

    from seqpgm.mrf.experiments import CheckerboardConfig, load_config, run_checkerboard

    settings, run = load_config(config) if config is not None else (CheckerboardConfig(), {})
    if black_majority is not None:
        settings = dataclasses.replace(
            settings, board=dataclasses.replace(settings.board, black_majority=black_majority)
        )
    methods = ["lssvm", "ssvm"] if method is Method.both else [method.value]
    run_checkerboard(
        kind.value,
        methods,
        seeds or int(run.get("seeds", 1)),
        out,
        settings,
        echo=typer.echo,
        overwrite=overwrite,
    )
