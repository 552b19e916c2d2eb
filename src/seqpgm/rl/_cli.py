"""``seqpgm rl …`` commands (imports nothing heavy until a command runs)."""

from __future__ import annotations

from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import typer

from seqpgm._util.options import Threads
from seqpgm._util.sweep_options import Address, Backend, SweepBackend, Workers
from seqpgm._util.threads import DEFAULT_THREADS, use_threads
from seqpgm.rl._registry import ALGORITHM_PATHS
from seqpgm.rl.presets import PRESETS

app = typer.Typer(
    rich_markup_mode=None,  # plain help: square brackets stay, flags get no <bool>
    help="Skill-Action and its baselines on gymnasium and DeepMind Control tasks: train, "
    "evaluate, and plot and tabulate runs.",
    no_args_is_help=True,
)

# the --algo choices: the algorithm registry's names, without importing the algorithms
Algo = StrEnum("Algo", {name: name for name in ALGORITHM_PATHS})  # type: ignore[misc]
PresetName = StrEnum("PresetName", {name: name for name in PRESETS})  # type: ignore[misc]
# rl eval --mode: seqpgm.rl.training.EVAL_MODES (named here, so that --help imports no torch)
EvalMode = StrEnum("EvalMode", {name: name for name in ("sampled", "mean_action", "deterministic")})  # type: ignore[misc]


@app.command("train", short_help="Train one agent into a run directory, or resume a run.")
def train_command(
    out: Annotated[Path, typer.Option(help="Run directory (must be empty unless --resume).")],
    env: Annotated[
        str | None,
        typer.Option(
            help="gymnasium id (Box actions), dmc:domain/task, or dmc-transfer:PAIR (half the "
            "steps on each task of the pair); --resume: the run's."
        ),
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
        Path | None,
        typer.Option(
            help="TOML or JSON file of hyper-parameters: any field of the algorithm's config, "
            "e.g. time_limit = 'bootstrap' (default) | 'terminal' (a time-limit end as a "
            "termination, as the upstream codes), value_target = 'lambda_return' (default) | "
            "'discounted_return' (PPO family), log_prob = 'exact' (default) | "
            "'density_plus_1e-5' (PPOC, AHP, DAC's ratio as DAC's repository); "
            "docs/deviations.md."
        ),
    ] = None,
    preset: Annotated[
        PresetName | None,
        typer.Option(
            help="Named settings under --config's: 'author' (SA as the author's code: skill "
            "entropy 0.01, two-token query, state-dependent std, time limit terminal, the "
            "author's env counts) or 'upstream' (the baselines as DAC's repository: time "
            "limit terminal, discounted-return targets, log(p + 1e-5)); --resume: the run's."
        ),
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
    threads: Annotated[
        int | None,
        typer.Option(
            min=1,
            help="torch CPU threads of the run, its num_threads (default 1; --resume: the "
            "run's). 1 was the fastest measured with other processes on the cores (README).",
        ),
    ] = None,
) -> None:
    """Train one agent; writes config.json, progress.csv, skills.csv, tb/, checkpoints, final.pt.

    Ctrl-C or SIGTERM saves a checkpoint and stops; --resume continues from it.
    """
    from seqpgm.rl.training import load_hparams, train

    hparams = _with_threads(load_hparams(config), threads)
    use_threads(threads or DEFAULT_THREADS)  # training itself runs with the run's num_threads
    summary = train(
        algo.value if algo is not None else None,
        env,
        steps,
        seed,
        out,
        num_envs,
        hparams,
        resume,
        snapshot_every,
        progress,
        checkpoint_every=checkpoint_every,
        echo=lambda message: typer.echo(f"seqpgm: {message}", err=True),
        preset=preset.value if preset is not None else None,
    )
    typer.echo(_summary_line(summary))


def _with_threads(hparams: dict[str, Any], threads: int | None) -> dict[str, Any]:
    """``hparams`` with ``--threads`` as their ``num_threads``; a --config that says otherwise
    is refused rather than overridden."""
    if threads is None:
        return hparams
    given = hparams.get("num_threads", threads)
    if given != threads:
        from seqpgm.errors import ConfigError

        raise ConfigError(f"--threads {threads} contradicts the config's num_threads = {given!r}")
    return {**hparams, "num_threads": threads}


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


@app.command("eval", short_help="Evaluate a trained agent on fresh episodes.")
def eval_command(
    run: Annotated[Path, typer.Option(help="A run directory written by `seqpgm rl train`.")],
    episodes: Annotated[int, typer.Option(help="Episodes to run.")] = 10,
    deterministic: Annotated[
        bool,
        typer.Option(
            help="Mean actions and most likely skills instead of samples (--mode deterministic)."
        ),
    ] = False,
    mode: Annotated[
        EvalMode | None,
        typer.Option(
            help="sampled (skills and actions as in training), mean_action (sampled skills, "
            "mean actions) or deterministic (most likely skills, mean actions); default: "
            "sampled, or deterministic with --deterministic."
        ),
    ] = None,
    threads: Threads = DEFAULT_THREADS,
) -> None:
    """Evaluate a trained agent on fresh episodes; prints mean ± std return and, for a
    hierarchical agent, how long it keeps a skill."""
    use_threads(threads)
    from seqpgm.rl.training import evaluate

    result = evaluate(run, episodes, deterministic, mode=mode.value if mode else None)
    typer.echo(
        f"return over {episodes} episodes ({result['mode']}): {result['mean']:.2f} ± "
        f"{result['std']:.2f} (mean length {sum(result['lengths']) / len(result['lengths']):.1f})"
    )
    durations = result["skill_durations"]
    if durations is not None:
        use = ", ".join(f"{share:.2f}" for share in result["skill_use"])
        typer.echo(
            f"skills: kept {sum(durations) / len(durations):.1f} steps on average (median "
            f"{sorted(durations)[len(durations) // 2]}, longest {max(durations)}); share of "
            f"steps per skill {use}"
        )


@app.command(
    "modes", short_help="Evaluate agents in three modes: sampled, mean actions, deterministic."
)
def modes_command(
    run_dirs: Annotated[
        list[Path],
        typer.Argument(help="Run directories (or a sweep's --out).", show_default=False),
    ],
    episodes: Annotated[int, typer.Option(help="Episodes per run and mode.")] = 10,
    seed_offset: Annotated[int, typer.Option(help="Added to each run's seed.")] = 10_000,
    csv: Annotated[Path | None, typer.Option(help="Also write the rows as CSV.")] = None,
    threads: Threads = DEFAULT_THREADS,
) -> None:
    """Evaluate each run's agent sampled, with mean actions and sampled skills, and
    deterministic (most likely skills, mean actions), with how long it keeps a skill in each:
    SA's argmax skill can be far worse than its samples."""
    use_threads(threads)
    from seqpgm.rl.analysis.modes import evaluation_modes, modes_table
    from seqpgm.sweep.plan import sweep_run_dirs

    if csv is not None:
        _check_output_file(csv, "--csv")
    frame = evaluation_modes(sweep_run_dirs(run_dirs), episodes, seed_offset)
    typer.echo(modes_table(frame), nl=False)
    if csv is not None:
        frame.to_csv(csv, index=False)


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


@app.command("plot", short_help="Learning curves over runs (fig. 3.1).")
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
    from seqpgm.sweep.plan import sweep_run_dirs

    label_by = label_by or []
    run_dirs = sweep_run_dirs(run_dirs)  # a sweep's --out stands for its runs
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


@app.command("table", short_help="Final returns, algorithms × environments (tables 3.1-3.2).")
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
        int,
        typer.Option(
            help="Evaluation episodes of the upside-down check (a run's share varies from "
            "episode to episode: 3 are too few for a stable flag)."
        ),
    ] = 20,
    upside_down_mode: Annotated[
        EvalMode,
        typer.Option(
            help="How the agent acts in the upside-down check: sampled (as in the training "
            "episodes the table averages), mean_action or deterministic."
        ),
    ] = EvalMode.sampled,
    label_by: LabelBy = None,
    steps_to: Annotated[
        list[str] | None,
        typer.Option(
            help="Also a table of the steps at which each run's smoothed curve (20 episodes) "
            "first reaches a return: RETURN, or [F*]LABEL (F times that row's mean final "
            "return in each environment, e.g. 0.9*ppo), and ENV=RETURN for one environment; "
            "repeatable."
        ),
    ] = None,
    threads: Threads = DEFAULT_THREADS,
) -> None:
    """Tables 3.1/3.2: mean ± std (n) of the final return at --at (the mean of each run's last
    20 training episodes), algorithms × environments, best in bold; runs that have not
    reached --at are listed below."""
    use_threads(threads)
    from seqpgm.rl.analysis import final_returns, results_table
    from seqpgm.rl.analysis._runs import group_notes, load_runs
    from seqpgm.rl.analysis.returns import agent_step_notes
    from seqpgm.sweep.plan import sweep_run_dirs

    label_by = label_by or []
    run_dirs = sweep_run_dirs(run_dirs)  # a sweep's --out stands for its runs
    runs = load_runs(run_dirs, label_by)
    if out is not None:
        _check_output_file(out, "--out")
    final = final_returns(
        run_dirs,
        at,
        upside_down=upside_down,
        upside_down_episodes=upside_down_episodes,
        label_by=label_by,
        upside_down_mode=upside_down_mode.value,
    )
    text = results_table(final, fmt.value)
    if steps_to:
        from seqpgm.rl.analysis.speed import steps_to_return, steps_to_table

        speed = steps_to_return(run_dirs, steps_to, final=final, label_by=label_by)
        speed_format = "csv" if fmt.value == "csv" else "markdown"
        text += "\n" + steps_to_table(speed, speed_format)
    for note in [*group_notes(runs), *agent_step_notes(final, runs)]:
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


# -- seqpgm rl skills: the interpretation tools of thesis §3.1.2-3.1.3 -----------------------------

skills_app = typer.Typer(
    rich_markup_mode=None,
    help="Interpret the skills of a hierarchical run (thesis §3.1.2-3.1.3, figs. 3.2-3.6): "
    "durations over training, activation sequences, the heatmap of W_S, and perturbed "
    "skill context vectors decoded into actions.",
    no_args_is_help=True,
)
app.add_typer(
    skills_app, name="skills", short_help="Interpret a hierarchical run's skills (figs. 3.2-3.6)."
)

SkillRun = Annotated[
    Path,
    typer.Argument(
        help="A run directory of sa, wsa, oc, ppoc, ahp or dac written by `seqpgm rl train`.",
        metavar="RUN",
        show_default=False,
    ),
]
FigureOut = Annotated[Path, typer.Option(help="The PNG to write.")]
DataOut = Annotated[Path | None, typer.Option(help="Also write the figure's data as CSV.")]
Deterministic = Annotated[
    bool,
    typer.Option(
        "--deterministic/--stochastic",
        help="Fresh episodes with the most likely skill and the mean action, or with sampled "
        "skills and actions as in training.",
    ),
]
SeedOffset = Annotated[
    int, typer.Option(help="Added to the training seed to seed the fresh episodes.")
]


class States(StrEnum):
    """Which recorded states ``rl skills perturb`` decodes on."""

    active = "active"
    all = "all"


def _write_figure_data(out: Path, csv: Path | None, frame: Any, index: bool = False) -> str:
    """Write the CSV (if asked); the "wrote …" part of a skills command's closing line."""
    if csv is None:
        return f"wrote {out}"
    from seqpgm._util.io import atomic_write

    atomic_write(csv, lambda tmp: frame.to_csv(tmp, index=index))
    return f"wrote {out} and {csv}"


def _check_outputs(out: Path, csv: Path | None) -> None:
    _check_output_file(out, "--out")
    if csv is not None:
        _check_output_file(csv, "--csv")


@skills_app.command(
    "duration", short_help="Skill durations per training episode, over training (fig. 3.2)."
)
def skills_duration_command(
    run: SkillRun,
    out: FigureOut,
    csv: DataOut = None,
    window: Annotated[
        int, typer.Option(help="Episodes in a rolling mean of each line (1: raw).")
    ] = 1,
    log_y: Annotated[bool, typer.Option(help="A logarithmic duration axis.")] = False,
    title: Annotated[str | None, typer.Option(help="A title above the figure.")] = None,
) -> None:
    """Fig. 3.2: the mean duration of each skill (consecutive steps of one episode with it)
    per training episode, over training, from the run's skills.csv."""
    from seqpgm.rl.analysis import plot_skill_durations, skill_durations

    _check_outputs(out, csv)
    durations = skill_durations(run)
    plot_skill_durations(
        durations, out, window=window, log_scale=log_y, title=title or f"{run.name}: durations"
    )
    written = _write_figure_data(out, csv, durations)
    episodes = durations["training_episode"].nunique()
    typer.echo(f"{written}: {episodes} training episodes, {durations['skill'].nunique()} skills")


@skills_app.command(
    "sequence", short_help="Skill activation sequences of fresh episodes (fig. 3.3)."
)
def skills_sequence_command(
    run: SkillRun,
    out: FigureOut,
    episodes: Annotated[int, typer.Option(help="Fresh episodes, one row each.")] = 4,
    deterministic: Deterministic = False,
    max_steps: Annotated[
        int | None,
        typer.Option(help="End each episode after this many steps (the thesis showed 512)."),
    ] = None,
    seed_offset: SeedOffset = 10_000,
    csv: DataOut = None,
    title: Annotated[str | None, typer.Option(help="A title above the figure.")] = None,
    threads: Threads = DEFAULT_THREADS,
) -> None:
    """Fig. 3.3: skill activation sequences of the trained agent (final.pt, else
    checkpoint.pt) on fresh episodes, one row per episode, one colour per skill."""
    use_threads(threads)
    from seqpgm.rl.analysis import plot_skill_sequences, skill_sequences
    from seqpgm.rl.analysis.skills import hierarchical_config

    _check_outputs(out, csv)
    _, num_skills = hierarchical_config(run)
    sequences = skill_sequences(run, episodes, deterministic, seed_offset, max_steps)
    mode = "deterministic" if deterministic else "stochastic"
    plot_skill_sequences(sequences, out, num_skills, title=title or f"{run.name} ({mode})")
    written = _write_figure_data(out, csv, sequences)
    typer.echo(f"{written}: {episodes} {mode} episodes, {len(sequences)} steps")


@skills_app.command("heatmap", short_help="Heatmap of W_S (fig. 3.4), or --usage: option usage.")
def skills_heatmap_command(
    run: SkillRun,
    out: FigureOut,
    usage: Annotated[
        bool,
        typer.Option(
            help="Instead of W_S, plot how often each skill / option is active and "
            "terminates (from skills.csv; what the option baselines, which have no W_S, offer)."
        ),
    ] = False,
    last_episodes: Annotated[
        int | None, typer.Option(help="--usage: count only the last N training episodes.")
    ] = None,
    csv: DataOut = None,
    title: Annotated[str | None, typer.Option(help="A title above the figure.")] = None,
    threads: Threads = DEFAULT_THREADS,
) -> None:
    """Fig. 3.4: the heatmap of the skill context matrix W_S (skills × context dimensions)
    of the trained SA agent; --usage: option usage, for any hierarchical run."""
    use_threads(threads)
    from seqpgm.rl.analysis import (
        option_usage,
        plot_option_usage,
        plot_skill_context_matrix,
        skill_context_matrix,
    )

    _check_outputs(out, csv)
    if usage:
        table = option_usage(run, last_episodes)
        plot_option_usage(table, out, title=title or f"{run.name}: option usage")
        typer.echo(f"{_write_figure_data(out, csv, table)}: {len(table)} options")
        return
    if last_episodes is not None:
        from seqpgm.errors import InputError

        raise InputError("--last-episodes applies to --usage only")
    matrix = skill_context_matrix(run)
    plot_skill_context_matrix(matrix, out, title=title or f"{run.name}: W_S")
    written = _write_figure_data(out, csv, matrix, index=True)
    typer.echo(f"{written}: {matrix.shape[0]} skills × {matrix.shape[1]} dimensions")


@skills_app.command(
    "perturb", short_help="Perturbed skill context vectors decoded into actions (figs. 3.5-3.6)."
)
def skills_perturb_command(
    run: SkillRun,
    out: FigureOut,
    skill: Annotated[int, typer.Option(help="The skill whose context vector is perturbed.")],
    dims: Annotated[
        list[str],
        typer.Option(
            help="Context dimensions to perturb, one at a time (one panel each): "
            "--dims 11 15 22, --dims 11,15,22 or --dims 11 --dims 15.",
            show_default=False,
        ),
    ],
    # the values after the first one of `--dims 11 15 22` arrive as arguments
    more_dims: Annotated[
        list[str] | None,
        typer.Argument(
            metavar="DIMS", help="The further values of --dims 11 15 22.", show_default=False
        ),
    ] = None,
    step: Annotated[
        float, typer.Option(help="Perturbation step: adds −10·step … 9·step (thesis: 0.01).")
    ] = 0.01,
    states: Annotated[
        States,
        typer.Option(
            help="Decode on the states of fresh episodes where the agent chose --skill "
            "(active), or on all their states (all)."
        ),
    ] = States.active,
    episodes: Annotated[int, typer.Option(help="Fresh episodes that supply the states.")] = 4,
    deterministic: Deterministic = False,
    seed_offset: SeedOffset = 10_000,
    change: Annotated[
        bool, typer.Option(help="Plot each action's change from the unperturbed decode.")
    ] = False,
    csv: DataOut = None,
    title: Annotated[str | None, typer.Option(help="A title above the figure.")] = None,
    threads: Threads = DEFAULT_THREADS,
) -> None:
    """Figs. 3.5-3.6: add each perturbation to one dimension of a skill's context vector,
    decode with the agent's action policy on recorded states, and plot the mean primary
    action of every action dimension against the perturbation."""
    use_threads(threads)
    from seqpgm.errors import InputError
    from seqpgm.rl.analysis import perturb_skill_context, plot_perturbation

    _check_outputs(out, csv)
    parsed: list[int] = []
    for text in [*dims, *(more_dims or [])]:
        for part in text.split(","):
            try:
                parsed.append(int(part))
            except ValueError:
                raise InputError(f"--dims takes integers, got {part!r}") from None
    table = perturb_skill_context(
        run, skill, parsed, step, states.value, episodes, deterministic, seed_offset
    )
    mode = "deterministic" if deterministic else "stochastic"
    plot_perturbation(table, out, change=change, title=title or f"{run.name}: skill {skill}")
    written = _write_figure_data(out, csv, table)
    typer.echo(
        f"{written}: skill {skill}, dims {', '.join(map(str, parsed))}, decoded on "
        f"{int(table['states'].iloc[0])} state(s) ({states.value}) of {episodes} {mode} "
        "episode(s)"
    )


# -- seqpgm rl render: an episode drawn off-screen, the active skill marked ------------------------


@app.command("render", short_help="A video or frame strip of one episode, skills marked.")
def render_command(
    run: Annotated[
        Path,
        typer.Argument(
            help="A run directory written by `seqpgm rl train` (any algo; ppo has no skills).",
            metavar="RUN",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path, typer.Option(help="F.mp4 (a video) or F.png (a strip of frames): the suffix decides.")
    ],
    deterministic: Annotated[
        bool,
        typer.Option(
            "--deterministic/--stochastic",
            help="The most likely skill and the mean action, or samples as in training.",
        ),
    ] = True,
    seed: Annotated[
        int | None,
        typer.Option(
            help="Seed of the episode and of the agent's sampling (default: the run's seed + "
            "10000, the first episode of `seqpgm rl eval`)."
        ),
    ] = None,
    max_steps: Annotated[
        int | None, typer.Option(help="Stop after this many steps (default: the episode's end).")
    ] = None,
    every: Annotated[
        int | None, typer.Option(help="Steps between frames (default: 1 for .mp4, 25 for .png).")
    ] = None,
    frames: Annotated[
        int | None,
        typer.Option(
            help="At most this many frames (default: the whole episode for .mp4, 8 for .png)."
        ),
    ] = None,
    columns: Annotated[
        int | None, typer.Option(help="Frames per row of a .png strip (default: one row).")
    ] = None,
    width: Annotated[int, typer.Option(help="Frame width in pixels (even for .mp4).")] = 480,
    height: Annotated[int, typer.Option(help="Frame height in pixels (even for .mp4).")] = 320,
    camera: Annotated[
        int | None,
        typer.Option(
            help="A camera of the MuJoCo model, or -1 for a free camera following the agent "
            "(default: the model's first camera, which tracks the agent in gymnasium's tasks)."
        ),
    ] = None,
    threads: Threads = DEFAULT_THREADS,
) -> None:
    """A video or frame strip of one episode of a trained run, the active skill marked on each
    frame: a bar in the skill's colour labelled "skill k" (k as in skills.csv). Runs without
    skills (ppo) are drawn unmarked. MuJoCo draws off-screen through EGL or OSMesa: MUJOCO_GL
    chooses one; unset, egl then osmesa are tried."""
    use_threads(threads)
    from seqpgm.rl.render import render_run

    episode = render_run(
        run,
        out,
        deterministic=deterministic,
        seed=seed,
        max_steps=max_steps,
        every=every,
        frames=frames,
        columns=columns,
        width=width,
        height=height,
        camera=camera,
    )
    if episode.skills is None:
        marks = f"{episode.algo} has no skills to mark"
    else:
        shown = ", ".join(str(k) for k in sorted(set(episode.skills.tolist())))
        marks = f"skills shown: {shown} of {episode.num_skills}"
    end = "the episode's end" if episode.ended else "not the episode's end"
    typer.echo(
        f"wrote {out}: {len(episode.frames)} frames of {episode.length} steps ({end}) of "
        f"{episode.algo} on {episode.env_id}, return {episode.episode_return:.1f}; {marks}; "
        f"drawn with {episode.backend}"
    )


# -- seqpgm rl sweep: env × algo × seed grids on this machine or a Ray cluster ---------------------


@app.command("sweep", short_help="Train a grid of env × algo × seed runs, resumably.")
def sweep_command(
    config: Annotated[
        Path,
        typer.Argument(
            help="The sweep's TOML config: [grid] envs, algos, seeds, steps; optional "
            "[num_envs], [num_envs_by_algo], [hparams] (e.g. experiments/mujoco.toml).",
            metavar="CONFIG",
            show_default=False,
        ),
    ],
    out: Annotated[
        Path,
        typer.Option(
            help="The sweep directory: one run directory per (env, algo, seed), named "
            "ENV_ALGO_sSEED, and .sweep/ (summary.json, logs/)."
        ),
    ],
    backend: Backend = SweepBackend.local,
    workers: Workers = None,
    address: Address = None,
) -> None:
    """Train every run of a grid to its end, each an `rl train` run directory under --out.

    Finished runs are skipped and unfinished ones resume from their checkpoints, so the same
    command continues a stopped sweep; a run whose worker dies is retried once. Ctrl-C or
    SIGTERM makes every running run save a checkpoint and stop. Prints a table of the runs at
    the end; `seqpgm rl table OUT/* --at STEPS` tabulates the returns.
    """
    from seqpgm.sweep import run_sweep
    from seqpgm.sweep.rl import plan_rl_sweep

    run_sweep(config, out, plan_rl_sweep, backend.value, workers, address, echo=typer.echo)
