"""seqpgm.rl.analysis and `seqpgm rl plot` / `seqpgm rl table`: hand-written run directories
with known returns (exact numbers), one real tiny training run end to end, and the
HalfCheetah upside-down check with the torso pinned at known angles."""

import csv
import io
import json
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from seqpgm.cli import app
from seqpgm.errors import DataError, InputError
from seqpgm.rl.analysis import (
    final_returns,
    learning_curves,
    plot_learning_curves,
    read_runs,
    results_table,
    upside_down_share,
)
from seqpgm.rl.training import PROGRESS_COLUMNS

REPO = Path(__file__).resolve().parents[2]
runner = CliRunner()


def write_run(
    path,
    env,
    algo,
    seed=0,
    steps=1000,
    episodes=(),
    updates=(),
    hparams=None,
    num_envs=1,
):
    """A run directory by hand: config.json and progress.csv with the given
    (step, return) episodes and update steps, in step order."""
    path.mkdir(parents=True)
    config = {
        "algo": algo,
        "env": env,
        "seed": seed,
        "steps": steps,
        "num_envs": num_envs,
        "hparams": hparams or {},
    }
    (path / "config.json").write_text(json.dumps(config))
    rows = [(step, 0, "episode", ret) for step, ret in episodes]
    rows += [(step, 1, "update", "") for step in updates]
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(PROGRESS_COLUMNS)
    for step, _, kind, ret in sorted(rows, key=lambda row: (row[0], row[1])):
        row = dict.fromkeys(PROGRESS_COLUMNS, "")
        row.update(step=step, task=env, kind=kind, episode_return=ret)
        writer.writerow(row.values())
    (path / "progress.csv").write_text(buffer.getvalue())
    return path


# -- read_runs ------------------------------------------------------------------------------------


def test_read_runs_takes_the_settings_from_config_json_not_the_names(tmp_path):
    liar = write_run(
        tmp_path / "sa-HalfCheetah-v5-seed9",
        "Hopper-v5",
        "ppo",
        seed=3,
        steps=5000,
        episodes=[(100, 1.0), (300, 2.0)],
        updates=[256, 512],
        hparams={"epochs": 2},
        num_envs=2,
    )
    runs = read_runs([liar])
    assert runs.to_dict("records") == [
        {
            "run": str(liar),
            "env": "Hopper-v5",
            "algo": "ppo",
            "label": "ppo",
            "seed": 3,
            "num_envs": 2,
            "steps_planned": 5000,
            "steps_reached": 512,  # the last step of any row
            "episodes": 2,
            "hparams": '{"epochs": 2}',
        }
    ]


def test_label_by_splits_variants_with_the_algorithms_defaults(tmp_path):
    plain = write_run(tmp_path / "a", "HalfCheetah-v5", "sa", episodes=[(1, 1.0)])
    bonus = write_run(
        tmp_path / "b",
        "HalfCheetah-v5",
        "sa",
        episodes=[(1, 1.0)],
        hparams={"skill_entropy_coef": 0.01},
    )
    ppo = write_run(tmp_path / "c", "HalfCheetah-v5", "ppo", episodes=[(1, 1.0)])
    labels = read_runs([plain, bonus, ppo], label_by=["skill_entropy_coef"])["label"]
    assert list(labels) == [
        "sa [skill_entropy_coef=0.0]",
        "sa [skill_entropy_coef=0.01]",
        "ppo",  # PPO has no such hyper-parameter: its label stays plain
    ]
    with pytest.raises(InputError, match="no run's algorithm has a hyper-parameter 'skil'"):
        read_runs([plain], label_by=["skil"])


def _config(**changes):
    config = {"algo": "ppo", "env": "Hopper-v5", "seed": 0, "steps": 100, "hparams": {}}
    config.update(changes)
    return json.dumps(config)


HEADER = ",".join(PROGRESS_COLUMNS)
BLANKS = "," * (len(PROGRESS_COLUMNS) - 3)  # the empty cells after step, task and kind


@pytest.mark.parametrize(
    ("config", "progress", "error", "message"),
    [
        (None, HEADER, InputError, "holds no config.json"),
        ("{not json", HEADER, DataError, "config.json is not valid JSON"),
        ("[1, 2]", HEADER, DataError, "must hold a JSON object"),
        (_config(env=""), HEADER, DataError, "config.json: 'env' must be a non-empty string"),
        (_config(seed=-1), HEADER, DataError, "config.json: 'seed' must be an integer ≥ 0"),
        (_config(steps="1e6"), HEADER, DataError, "'steps' must be an integer ≥ 1, got '1e6'"),
        (_config(hparams=[1]), HEADER, DataError, "'hparams' must be an object"),
        (_config(), None, DataError, "progress.csv is missing"),
        (_config(), "", DataError, "progress.csv is empty"),
        (_config(), "step,kind\n1,episode\n", DataError, "lacks the column(s) episode_return"),
        (
            _config(),
            f"{HEADER}\n5,Hopper-v5,update{BLANKS}\nabc,Hopper-v5,update{BLANKS}\n",
            DataError,
            "progress.csv line 3: step must be a non-negative integer, got 'abc'",
        ),
        (
            _config(),
            f"{HEADER}\n5,Hopper-v5,evaluation{BLANKS}\n",
            DataError,
            "line 2: kind must be episode or update, got 'evaluation'",
        ),
        (
            _config(),
            f"{HEADER}\n50,Hopper-v5,update{BLANKS}\n20,Hopper-v5,update{BLANKS}\n",
            DataError,
            "line 3: the step goes back from 50 to 20",
        ),
        (
            _config(),
            f"{HEADER}\n50,Hopper-v5,episode,,10\n",
            DataError,
            "line 2: an episode row needs a finite episode_return, got ''",
        ),
    ],
)
def test_bad_run_files_name_the_file_and_what_is_wrong(tmp_path, config, progress, error, message):
    run = tmp_path / "run"
    run.mkdir()
    if config is not None:
        (run / "config.json").write_text(config)
    if progress is not None:
        (run / "progress.csv").write_text(progress)
    with pytest.raises(error, match="^" + re.escape(str(run))) as caught:
        read_runs([run])
    assert message in str(caught.value)


def test_bad_run_lists(tmp_path):
    run = write_run(tmp_path / "run", "Hopper-v5", "ppo")
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="no run directories given"):
        read_runs([])
    with pytest.raises(InputError, match="is given twice"):
        read_runs([run, tmp_path / "." / "run"])
    with pytest.raises(InputError, match="file is not a directory"):
        read_runs([tmp_path / "file"])
    with pytest.raises(InputError, match="absent is not a directory"):
        read_runs([tmp_path / "absent"])


# -- learning curves ------------------------------------------------------------------------------


@pytest.fixture
def curve_runs(tmp_path):
    """Three ppo runs on Hopper (named as if they were SA's), one SA run, and one ppo run on
    Swimmer with two episodes ending at one step (two envs)."""
    return [
        write_run(
            tmp_path / "sa-0",
            "Hopper-v5",
            "ppo",
            0,
            episodes=[(100, 0), (200, 10), (300, 20), (400, 30)],
        ),
        write_run(tmp_path / "sa-1", "Hopper-v5", "ppo", 1, episodes=[(100, 10), (300, 30)]),
        write_run(tmp_path / "sa-2", "Hopper-v5", "ppo", 2, episodes=[(200, 6), (400, 12)]),
        write_run(tmp_path / "ppo-0", "Hopper-v5", "sa", 0, episodes=[(100, 5), (400, 8)]),
        write_run(
            tmp_path / "x",
            "Swimmer-v5",
            "ppo",
            0,
            episodes=[(100, 0), (100, 10), (200, 20)],
            num_envs=2,
        ),
    ]


def test_learning_curves_rolling_mean_interpolation_and_spread(curve_runs):
    curves = learning_curves(curve_runs, window=2, points=4)
    hopper_ppo = curves[(curves["env"] == "Hopper-v5") & (curves["label"] == "ppo")]
    assert list(hopper_ppo["step"]) == [100, 200, 300, 400]
    # each run's rolling mean of 2 episodes, interpolated; NaN outside the run's own data
    per_run = np.array(
        [
            [0.0, 5.0, 15.0, 25.0],  # 0, 10, 20, 30 -> 0, 5, 15, 25
            [10.0, 15.0, 20.0, np.nan],  # 10, 30 -> 10, 20 at 100, 300
            [np.nan, 6.0, 7.5, 9.0],  # 6, 12 -> 6, 9 at 200, 400
        ]
    )
    n = np.array([2, 3, 3, 2])
    mean = np.nanmean(per_run, axis=0)
    np.testing.assert_allclose(hopper_ppo["mean"], mean)
    np.testing.assert_allclose(hopper_ppo["mean"], [5.0, 26 / 3, 85 / 6, 17.0])
    assert list(hopper_ppo["n"]) == list(n)
    std = np.sqrt(np.nanmean((per_run - mean) ** 2, axis=0))
    np.testing.assert_allclose(hopper_ppo["std"], std)
    np.testing.assert_allclose(hopper_ppo["std"].iloc[0], 5.0)
    sample_std = np.sqrt(np.nansum((per_run - mean) ** 2, axis=0) / (n - 1))
    np.testing.assert_allclose(hopper_ppo["sem"], sample_std / np.sqrt(n))
    np.testing.assert_allclose(hopper_ppo["sem"].iloc[1], np.sqrt(182 / 9 * 3 / 2) / np.sqrt(3))
    np.testing.assert_allclose(hopper_ppo["lower"], mean - std)
    np.testing.assert_allclose(hopper_ppo["upper"], mean + std)
    # SA on Hopper: one run on the same grid; its sem is undefined
    hopper_sa = curves[(curves["env"] == "Hopper-v5") & (curves["label"] == "sa")]
    np.testing.assert_allclose(hopper_sa["mean"], [5.0, 5.5, 6.0, 6.5])
    assert list(hopper_sa["n"]) == [1] * 4 and hopper_sa["sem"].isna().all()
    assert (hopper_sa["std"] == 0).all()
    # Swimmer has its own grid; at step 100 the mean after both episodes that ended there
    swimmer = curves[curves["env"] == "Swimmer-v5"]
    assert list(swimmer["step"]) == [100, 133, 167, 200]  # 4 points, rounded to steps
    # 0, 10 -> 5 at step 100; 10, 20 -> 15 at step 200
    np.testing.assert_allclose(swimmer["mean"], [5.0, 8.3, 11.7, 15.0])
    # rows: Hopper first (as given), ppo before sa
    assert list(curves.drop_duplicates(["env", "label"])[["env", "label"]].itertuples(False)) == [
        ("Hopper-v5", "ppo"),
        ("Hopper-v5", "sa"),
        ("Swimmer-v5", "ppo"),
    ]


def test_learning_curves_sem_band_and_default_window(curve_runs):
    curves = learning_curves(curve_runs[:3], band="sem", points=4)
    # window 20 > episodes: the rolling mean is the running mean
    np.testing.assert_allclose(
        curves["mean"],
        np.nanmean([[0, 5, 10, 15], [10, 15, 20, np.nan], [np.nan, 6, 7.5, 9]], axis=0),
    )
    np.testing.assert_allclose(curves["lower"], curves["mean"] - curves["sem"])
    assert curves["upper"].iloc[0] == curves["mean"].iloc[0] + curves["sem"].iloc[0]


def test_learning_curve_errors(curve_runs, tmp_path):
    with pytest.raises(InputError, match="band must be one of std, sem"):
        learning_curves(curve_runs, band="ci")
    with pytest.raises(InputError, match="window must be an integer ≥ 1"):
        learning_curves(curve_runs, window=0)
    with pytest.raises(InputError, match="points must be an integer ≥ 2"):
        learning_curves(curve_runs, points=1)
    empty = write_run(tmp_path / "empty", "Hopper-v5", "ppo", updates=[64])
    with pytest.raises(DataError, match=r"no finished training episode yet \(run reached step 64"):
        learning_curves([*curve_runs, empty])


# -- final returns and the table ------------------------------------------------------------------


def test_final_return_is_the_mean_of_the_last_20_episodes_at_the_step(tmp_path):
    full = write_run(
        tmp_path / "a",
        "Hopper-v5",
        "ppo",
        steps=300,
        episodes=[(10 * k, k) for k in range(1, 26)],
        updates=[300],
    )
    short = write_run(
        tmp_path / "b",
        "Hopper-v5",
        "ppo",
        steps=1000,
        episodes=[(20, 4.0), (40, 6.0)],
        updates=[120],
    )
    at_200 = final_returns([full, short], at=200)
    assert list(at_200["final_return"]) == [10.5, 5.0]  # episodes 1..20; both of b's
    assert list(at_200["episodes"]) == [20, 2]
    assert list(at_200["reached"]) == [True, False]  # b is kept, flagged
    assert list(at_200["steps_reached"]) == [300, 120]
    assert at_200["upside_down_share"].isna().all()  # Hopper: no check
    at_250 = final_returns([full], at=250)
    assert at_250["final_return"].iloc[0] == 15.5  # episodes 6..25
    assert final_returns([full], at=5)["final_return"].isna().all()  # none finished yet
    for bad in (0, -5, 2.5, True):
        with pytest.raises(InputError, match="at must be a positive integer"):
            final_returns([full], at=bad)


@pytest.fixture
def table_runs(tmp_path):
    """Final returns at step 100 known by construction, in directories whose names lie."""
    spec = [
        ("HalfCheetah-v5", "ppo", [10.0, 20.0]),
        ("HalfCheetah-v5", "sa", [30.0]),
        ("HalfCheetah-v5", "dac", [1500.0, 2500.0]),
        ("Hopper-v5", "zzz", [0.5, 0.7]),
        ("Hopper-v5", "ppo", [-6.2, -6.8]),
        ("Hopper-v5", "sa", [-5.0]),
    ]
    runs = []
    for env, algo, returns in spec:
        for seed, value in enumerate(returns):
            name = f"dac-Hopper-{len(runs)}"  # names say nothing true
            runs.append(write_run(tmp_path / name, env, algo, seed, 100, [(100, value)], [100]))
    unreached = write_run(tmp_path / "late", "Hopper-v5", "sa", 7, 1000, [(50, 99.0)], [60])
    return [*runs, unreached]


def test_markdown_table_layout_best_in_bold_and_unreached_runs(table_runs, tmp_path):
    final = final_returns(table_runs, at=100, upside_down=False)
    assert results_table(final) == (
        "| algorithm | HalfCheetah-v5 | Hopper-v5 |\n"
        "|---|---|---|\n"
        "| ppo | 15.0 ± 5.0 (2) | -6.5 ± 0.3 (2) |\n"
        "| sa | 30.0 ± 0.0 (1) | -5.0 ± 0.0 (1) |\n"
        "| dac | **2000 ± 500 (2)** | – |\n"
        "| zzz | – | **0.60 ± 0.10 (2)** |\n"
        "\n"
        f"- not at step 100: {tmp_path / 'late'} (reached 60)\n"
    )


def test_latex_and_csv_tables(table_runs, tmp_path):
    final = final_returns(table_runs, at=100, upside_down=False)
    latex = results_table(final, "latex").splitlines()
    assert latex[0] == "\\begin{tabular}{lcc}"
    assert "dac & \\textbf{2000 $\\pm$ 500 (2)} & -- \\\\" in latex
    assert "ppo & 15.0 $\\pm$ 5.0 (2) & -6.5 $\\pm$ 0.3 (2) \\\\" in latex
    assert latex[-1] == f"% not at step 100: {tmp_path / 'late'} (reached 60)"
    table = pd.read_csv(io.StringIO(results_table(final, "csv")))
    cells = {(row.label, row.env): row for row in table.itertuples()}
    assert len(table) == 6
    assert cells["dac", "HalfCheetah-v5"].mean == 2000 and cells["dac", "HalfCheetah-v5"].std == 500
    assert [row.label for row in table.itertuples() if row.best] == ["dac", "zzz"]
    late = cells["sa", "Hopper-v5"]
    assert (late.n, late.not_reached) == (1, 1)
    assert late.not_reached_runs == f"{tmp_path / 'late'} (reached 60)"
    with pytest.raises(InputError, match="fmt must be one of markdown, csv, latex"):
        results_table(final, "html")


def test_table_counts_upside_down_runs(table_runs):
    final = final_returns(table_runs, at=100, upside_down=False)
    cheetah = final["env"] == "HalfCheetah-v5"
    shares = {"ppo": [0.9, 0.05], "sa": [0.11], "dac": [0.1, 0.0]}  # 0.1 is not > 0.1
    for algo, values in shares.items():
        final.loc[cheetah & (final["algo"] == algo), "upside_down_share"] = values
    text = results_table(final)
    assert "| ppo | 15.0 ± 5.0 (2; 1 upside down) | -6.5 ± 0.3 (2) |" in text
    assert "| sa | 30.0 ± 0.0 (1; 1 upside down) |" in text
    assert "| dac | **2000 ± 500 (2; 0 upside down)** | – |" in text
    assert text.count("- upside down: ") == 2 and "(90% of its evaluation steps)" in text


def test_results_table_refuses_mixed_steps(table_runs):
    final = pd.concat(
        [
            final_returns(table_runs[:2], at=100, upside_down=False),
            final_returns(table_runs[2:4], at=50, upside_down=False),
        ]
    )
    with pytest.raises(InputError, match="different steps"):
        results_table(final)


# -- a real tiny training run, end to end through the CLI -----------------------------------------

TINY = {"rollout_length": 64, "epochs": 1, "minibatch_size": 64}


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Pendulum (200-step episodes): ppo seeds 0 and 1, sa seed 0; HalfCheetah: one ppo run
    past its first 1000-step episode, with snapshots every 512 steps."""
    from seqpgm.rl.training import train

    root = tmp_path_factory.mktemp("runs")
    runs = {}
    for name, algo, env, seed, steps in [
        ("p0", "ppo", "Pendulum-v1", 0, 1000),
        ("p1", "ppo", "Pendulum-v1", 1, 1000),
        ("s0", "sa", "Pendulum-v1", 0, 1000),
        ("hc", "ppo", "HalfCheetah-v5", 0, 1024),
    ]:
        runs[name] = root / name
        train(algo, env, steps, seed, runs[name], hparams=TINY, snapshot_every=512,
              progress=False, echo=lambda _: None)  # fmt: skip
    return runs


def test_plot_and_table_commands_end_to_end(trained, tmp_path):
    pendulum = [str(trained[name]) for name in ("p0", "p1", "s0")]
    png, curves_csv = tmp_path / "curves.png", tmp_path / "curves.csv"
    args = ["rl", "plot", *pendulum, "--out", str(png), "--csv", str(curves_csv)]
    result = runner.invoke(app, [*args, "--window", "2", "--band", "sem"])
    assert result.exit_code == 0, result.output
    assert "3 runs, 1 environment(s), 2 curve(s)" in result.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    written = pd.read_csv(curves_csv)
    expected = learning_curves(pendulum, window=2, band="sem")
    pd.testing.assert_frame_equal(written, expected, check_dtype=False)
    assert list(written["step"].iloc[[0, -1]]) == [200, 1000]  # 5 episodes of 200 steps
    assert set(written.loc[written["label"] == "ppo", "n"]) == {2}

    everything = [*pendulum, str(trained["hc"])]
    table = runner.invoke(
        app, ["rl", "table", *everything, "--at", "1000", "--upside-down-episodes", "1"]
    )
    assert table.exit_code == 0, table.output
    lines = table.output.splitlines()
    assert lines[0] == "| algorithm | Pendulum-v1 | HalfCheetah-v5 |"
    final = final_returns(pendulum, at=1000)
    ppo = final[final["algo"] == "ppo"]["final_return"]
    number = ".0f" if abs(ppo.mean()) >= 1000 else ".1f"  # the table's rule
    cell = f"{ppo.mean():{number}} ± {ppo.std(ddof=0):{number}} (2)"
    if ppo.mean() > final.loc[final["algo"] == "sa", "final_return"].mean():
        cell = f"**{cell}**"
    # the one HalfCheetah run is its column's best; the check ran on it (one episode)
    cheetah = r"\*\*-?\d+(\.\d)? ± 0(\.0)? \(1; [01] upside down\)\*\*"
    assert re.fullmatch(rf"\| ppo \| {re.escape(cell)} \| {cheetah} \|", lines[2]), lines[2]
    assert lines[3].startswith("| sa | ") and lines[3].endswith(" | – |")

    out = tmp_path / "table.csv"
    csv_run = runner.invoke(
        app, ["rl", "table", *pendulum, "--at", "1200", "--format", "csv", "--out", str(out)]
    )
    assert csv_run.exit_code == 0, csv_run.output
    assert "wrote" in csv_run.output and "3 not at step 1200" in csv_run.output
    assert set(pd.read_csv(out)["not_reached"]) == {2, 1}


def test_cli_errors_are_one_line(trained, tmp_path):
    empty = write_run(tmp_path / "runs" / "empty", "Hopper-v5", "ppo", updates=[64])
    plot = runner.invoke(app, ["rl", "plot", str(empty), "--out", str(tmp_path / "f.png")])
    assert isinstance(plot.exception, DataError)
    assert "holds no finished training episode yet" in str(plot.exception)
    table = runner.invoke(app, ["rl", "table", str(trained["p0"]), "--at", "0"])
    assert isinstance(table.exception, InputError) and "at must be a positive" in str(
        table.exception
    )
    bare = tmp_path / "bare"
    bare.mkdir()
    proc = subprocess.run(
        [sys.executable, "-m", "seqpgm", "rl", "table", str(bare), "--at", "100"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 1
    assert proc.stderr == f"seqpgm: error: {bare} is not a run directory: it holds no config.json\n"
    assert not list(bare.iterdir()) and not (tmp_path / "f.png").exists()


def test_plot_colours_each_algorithm_alike_in_every_panel(tmp_path, monkeypatch):
    import seqpgm.rl.analysis.plots as plots

    runs = [
        write_run(tmp_path / "a", "Hopper-v5", "sa", 0, episodes=[(100, 1), (200, 2)]),
        write_run(tmp_path / "b", "Hopper-v5", "ppo", 0, episodes=[(100, 1), (200, 2)]),
        write_run(tmp_path / "c", "Hopper-v5", "ppo", 1, episodes=[(100, 3), (200, 4)]),
        write_run(tmp_path / "d", "Ant-v5", "sa", 0, episodes=[(100, 1), (300, 2)]),
    ]
    figures = []
    monkeypatch.setattr(plots, "_save", lambda fig, path, title: figures.append(fig) or path)
    plot_learning_curves(learning_curves(runs), tmp_path / "fig.png")
    hopper, ant = figures[0].axes[:2]
    assert [ax.get_title() for ax in (hopper, ant)] == ["Hopper-v5", "Ant-v5"]
    legend = {line.get_label(): line.get_color() for line in hopper.get_lines()}
    assert list(legend) == ["ppo (n=2)", "sa (n=1)"]
    assert [line.get_label() for line in ant.get_lines()] == ["sa (n=1)"]
    assert ant.get_lines()[0].get_color() == legend["sa (n=1)"] != legend["ppo (n=2)"]
    np.testing.assert_allclose(hopper.get_lines()[0].get_ydata()[[0, -1]], [2.0, 2.5])
    import matplotlib.pyplot as plt

    plt.close(figures[0])


# -- the upside-down check ------------------------------------------------------------------------


def _pin_pitch(monkeypatch, angle):
    """Every HalfCheetah state (after reset and after each step) gets the torso pitch
    ``angle``, set by the model's joint name so the code under test cannot share a wrong
    index with the test."""
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

    def pin(env):
        qpos = env.data.qpos.copy()
        qpos[env.model.joint("rooty").qposadr[0]] = angle
        env.set_state(qpos, env.data.qvel.copy())

    step, reset_model = HalfCheetahEnv.step, HalfCheetahEnv.reset_model

    def pinned_step(self, action):
        result = step(self, action)
        pin(self)
        return result

    def pinned_reset(self):
        reset_model(self)
        pin(self)
        return self._get_obs()

    monkeypatch.setattr(HalfCheetahEnv, "step", pinned_step)
    monkeypatch.setattr(HalfCheetahEnv, "reset_model", pinned_reset)


@pytest.mark.parametrize(("angle", "share"), [(np.pi, 1.0), (0.0, 0.0), (-2.0, 1.0), (1.2, 0.0)])
def test_upside_down_share_of_a_pinned_torso(trained, monkeypatch, angle, share):
    _pin_pitch(monkeypatch, angle)
    result = upside_down_share(trained["hc"], episodes=1)
    assert result["share"] == share and result["steps"] == 1000
    assert result["upside_down"] is (share > 0.1)
    assert result["upside_down_steps"] == int(share * 1000)


def _pin_pitch_for(monkeypatch, flipped_steps, odd_episodes_only=False):
    """The torso pitch π (upside down) for the first ``flipped_steps`` states of every episode
    (the reset state is the first), upright after; with ``odd_episodes_only``, episodes 2,
    4, … stay upright throughout."""
    from gymnasium.envs.mujoco.half_cheetah_v5 import HalfCheetahEnv

    episodes = [0]

    def pin(env):
        qpos = env.data.qpos.copy()
        skip = odd_episodes_only and episodes[0] % 2 == 0
        angle = np.pi if env.pinned_states < flipped_steps and not skip else 0.0
        qpos[env.model.joint("rooty").qposadr[0]] = angle
        env.set_state(qpos, env.data.qvel.copy())
        env.pinned_states += 1

    step, reset_model = HalfCheetahEnv.step, HalfCheetahEnv.reset_model

    def pinned_step(self, action):
        result = step(self, action)
        pin(self)
        return result

    def pinned_reset(self):
        reset_model(self)
        self.pinned_states = 0
        episodes[0] += 1
        pin(self)
        return self._get_obs()

    monkeypatch.setattr(HalfCheetahEnv, "step", pinned_step)
    monkeypatch.setattr(HalfCheetahEnv, "reset_model", pinned_reset)


@pytest.mark.parametrize(
    ("flipped", "flagged"), [(50, False), (99, False), (150, True), (300, True)]
)
def test_the_upside_down_flag_is_a_tenth_of_the_steps(trained, monkeypatch, flipped, flagged):
    """Pins UPSIDE_DOWN_FLAG: a share of 0.15 or 0.30 is flagged, 0.05 is not (a threshold of
    0.5, or 0.01, fails)."""
    _pin_pitch_for(monkeypatch, flipped)
    result = upside_down_share(trained["hc"], episodes=1)
    assert result["upside_down_steps"] == flipped and result["share"] == flipped / 1000
    assert result["upside_down"] is flagged


def test_a_flag_that_moves_with_the_episodes_is_borderline(trained, monkeypatch):
    _pin_pitch_for(monkeypatch, 1000, odd_episodes_only=True)  # episode 1 flipped, 2 not
    result = upside_down_share(trained["hc"], episodes=2)
    assert result["episode_shares"] == [1.0, 0.0] and result["share"] == 0.5
    assert result["share_se"] == pytest.approx(0.5) and result["borderline"] is True
    monkeypatch.undo()
    _pin_pitch_for(monkeypatch, 150)  # every episode alike: a clear flag
    steady = upside_down_share(trained["hc"], episodes=2)
    assert steady["share_se"] == 0.0 and steady["borderline"] is False
    assert steady["upside_down"] is True
    final = final_returns([trained["hc"]], at=512, upside_down_episodes=2)
    assert final["upside_down_borderline"].tolist() == [False]


def test_the_table_notes_a_borderline_flag(trained, monkeypatch):
    _pin_pitch_for(monkeypatch, 1000, odd_episodes_only=True)
    final = final_returns([trained["hc"]], at=512, upside_down_episodes=2)
    text = results_table(final)
    assert "borderline upside-down check: " in text and "(50% ± 50% over the episodes" in text


def test_the_upside_down_check_acts_in_the_mode_asked(trained, monkeypatch):
    from seqpgm.rl import training

    seen = []
    original = training._run_episodes

    def spy(agent_file, episodes, deterministic, *args, **kwargs):
        seen.append(deterministic)
        return original(agent_file, episodes, deterministic, *args, **kwargs)

    monkeypatch.setattr(training, "_run_episodes", spy)
    final_returns([trained["hc"]], at=512, upside_down_episodes=1, upside_down_mode="mean_action")
    final_returns([trained["hc"]], at=512, upside_down_episodes=1)
    assert seen == ["mean_action", "sampled"]
    with pytest.raises(InputError, match="mode must be one of"):
        final_returns([trained["hc"]], at=512, upside_down_mode="argmax")


def test_a_check_without_the_agent_at_the_step_says_so(trained, tmp_path):
    import shutil

    from seqpgm.rl.analysis._runs import load_runs
    from seqpgm.rl.analysis.returns import agent_step_notes

    bare = tmp_path / "hc"
    shutil.copytree(trained["hc"], bare)
    shutil.rmtree(bare / "checkpoints")  # only final.pt, at step 1024
    for run, noted in ((trained["hc"], False), (bare, True)):
        final = final_returns([run], at=512, upside_down_episodes=1)
        notes = agent_step_notes(final, load_runs([run]))
        assert bool(notes) is noted
    assert "used its agent at step 1024, not at 512" in notes[0]


def test_upside_down_share_picks_the_agent_at_the_step_and_is_seeded(trained):
    from seqpgm.rl.analysis.upside_down import agent_file_at
    from seqpgm.rl.training import evaluate

    hc = trained["hc"]
    assert agent_file_at(hc, 512) == hc / "checkpoints" / "step_512.pt"
    assert agent_file_at(hc, 600) == hc / "checkpoints" / "step_1024.pt"
    assert agent_file_at(hc, 2000) == hc / "final.pt"
    assert agent_file_at(hc, None) == hc / "final.pt"
    result = upside_down_share(hc, at=512, episodes=1)
    assert result["checkpoint"] == str(hc / "checkpoints" / "step_512.pt")
    assert result["checkpoint_step"] == 512
    assert 0.0 <= result["share"] <= 1.0
    # the loop is evaluate's: the same seeds give the same episodes
    final = upside_down_share(hc, episodes=1)
    assert final == upside_down_share(hc, episodes=1)
    assert final["returns"] == evaluate(hc, episodes=1)["returns"]
    with pytest.raises(InputError, match=r"defined for HalfCheetah runs; .* is a run on Pendulum"):
        upside_down_share(trained["p0"])


def test_final_returns_report_the_upside_down_check_for_halfcheetah_only(trained, monkeypatch):
    _pin_pitch(monkeypatch, np.pi)
    final = final_returns([trained["p0"], trained["hc"]], at=512, upside_down_episodes=1)
    assert final["upside_down_share"].isna().tolist() == [True, False]
    hc = final.iloc[1]
    assert (hc["upside_down_share"], hc["upside_down"], hc["upside_down_step"]) == (1.0, True, 512)
    assert hc["upside_down_checkpoint"].endswith("step_512.pt")
    off = final_returns([trained["hc"]], at=512, upside_down=False)
    assert off["upside_down_share"].isna().all()


# -- experiments/mujoco.toml ----------------------------------------------------------------------


def test_mujoco_experiment_grid():
    import gymnasium

    from seqpgm.rl._registry import ALGORITHM_PATHS

    grid = tomllib.loads((REPO / "experiments" / "mujoco.toml").read_text())
    envs = grid["grid"]["envs"]
    assert envs == [
        "HalfCheetah-v5",
        "Swimmer-v5",
        "HumanoidStandup-v5",
        "Reacher-v5",
        "Walker2d-v5",
        "Hopper-v5",
        "InvertedPendulum-v5",
        "InvertedDoublePendulum-v5",
        "Ant-v5",
        "Humanoid-v5",
    ]
    assert all(env in gymnasium.registry for env in envs)
    algos = grid["grid"]["algos"]
    assert algos == ["ppo", "sa", "sa+author", "oc", "ppoc", "ahp", "dac"]
    assert all(algo.partition("+")[0] in ALGORITHM_PATHS for algo in algos)
    assert grid["grid"]["seeds"] == list(range(10)) and grid["grid"]["steps"] == 1_000_000
    # the thesis form of SA on 1 env everywhere; the author's worker counts come with its preset
    assert "num_envs" not in grid
    from seqpgm.rl.presets import preset_settings

    four_workers = {"HalfCheetah-v5", "InvertedPendulum-v5", "Humanoid-v5"}  # REFERENCE.md
    author = {env: preset_settings("author", "sa", env)[1] for env in envs}
    assert author == {env: 4 if env in four_workers else 1 for env in envs}
    assert set(grid["num_envs_by_algo"]) <= set(algos) and grid["num_envs_by_algo"]["oc"] == 4
