"""Convergence speed: the steps at which a run's smoothed curve first reaches a return."""

import numpy as np
import pandas as pd
import pytest

from seqpgm.errors import InputError
from seqpgm.rl.analysis import final_returns
from seqpgm.rl.analysis.speed import parse_steps_to, steps_to_return, steps_to_table
from tests.rl.test_analysis import write_run


def _linear_run(path, algo, seed, slope, env="Swimmer-v5", episodes=100):
    """Episode k (step 1000·k) returns slope·k: the 20-episode mean at episode k is
    slope·(k − 9.5), so it first reaches R at k = ceil(R/slope + 9.5)."""
    rows = [(1000 * k, slope * k) for k in range(1, episodes + 1)]
    return write_run(path, algo=algo, env=env, seed=seed, steps=1000 * episodes, episodes=rows)


def test_the_first_step_of_the_smoothed_curve_at_the_target(tmp_path):
    runs = [
        _linear_run(tmp_path / "a", "ppo", 0, slope=1.0),
        _linear_run(tmp_path / "b", "ppo", 1, slope=2.0),
        _linear_run(tmp_path / "c", "sa", 0, slope=0.5),
    ]
    frame = steps_to_return(runs, ["40"])
    # slope 1: mean(k−19 … k) = k − 9.5 ≥ 40 first at k = 50; slope 2: 2k − 19 ≥ 40 at k = 30
    # slope 0.5: 0.5k − 4.75 ≥ 40 at k = 90
    assert frame["steps"].tolist() == [50_000.0, 30_000.0, 90_000.0]
    assert frame["target"].tolist() == [40.0] * 3
    never = steps_to_return(runs, ["Swimmer-v5=1000"])
    assert never["steps"].isna().all()


def test_a_full_window_is_needed(tmp_path):
    """One lucky first episode does not count: the curve starts at the 20th episode."""
    rows = [(1000, 500.0)] + [(1000 * k, 0.0) for k in range(2, 40)]
    run = write_run(tmp_path / "r", "Swimmer-v5", "ppo", steps=40_000, episodes=rows)
    assert steps_to_return([run], ["100"])["steps"].isna().all()
    assert steps_to_return([run], ["25"])["steps"].tolist() == [20_000.0]  # 500 / 20


def test_a_fraction_of_a_rows_final_return(tmp_path):
    runs = [
        _linear_run(tmp_path / "a", "ppo", 0, slope=1.0),  # final (last 20): 90.5
        _linear_run(tmp_path / "b", "sa", 0, slope=2.0),
    ]
    final = final_returns(runs, at=100_000, upside_down=False)
    frame = steps_to_return(runs, ["0.5*ppo"], final=final)
    target = 0.5 * 90.5
    assert frame["target"].tolist() == [target, target]
    # ppo: k − 9.5 ≥ 45.25 at k = 55; sa: 2k − 19 ≥ 45.25 at k = 33
    assert frame["steps"].tolist() == [55_000.0, 33_000.0]
    table = steps_to_table(frame)
    assert "| ppo | 55k ± 0k (1 of 1) |" in table and "| sa | **33k ± 0k** (1 of 1) |" in table
    csv = pd.read_csv(__import__("io").StringIO(steps_to_table(frame, "csv")))
    assert csv["reached"].tolist() == [1, 1] and csv["mean"].tolist() == [55_000.0, 33_000.0]


def test_bold_only_where_every_run_reached(tmp_path):
    runs = [
        _linear_run(tmp_path / "a", "ppo", 0, slope=1.0),
        _linear_run(tmp_path / "b", "sa", 0, slope=3.0),
        _linear_run(tmp_path / "c", "sa", 1, slope=0.1),  # never reaches 40
    ]
    table = steps_to_table(steps_to_return(runs, ["40"]))
    assert "| ppo | **50k ± 0k** (1 of 1) |" in table  # sa is faster, but 1 of 2 never got there
    assert "(1 of 2)" in table


@pytest.mark.parametrize(
    ("specs", "message"),
    [
        (["40", "50"], "a second default target"),
        (["0.5*"], "is none of RETURN"),
        (["20*ppo"], "must be in (0, 10]"),
        (["Hopper-v5=3"], "names Hopper-v5, which no run is on"),
        (["Swimmer-v5=3", "3=ppo"], "is none of RETURN"),
    ],
)
def test_bad_targets_are_refused(tmp_path, specs, message):
    run = _linear_run(tmp_path / "a", "ppo", 0, slope=1.0)
    with pytest.raises(InputError, match=__import__("re").escape(message)):
        steps_to_return([run], specs)


def test_label_targets_need_the_label_and_a_positive_return(tmp_path):
    up = _linear_run(tmp_path / "a", "ppo", 0, slope=1.0)
    down = _linear_run(tmp_path / "b", "ppo", 0, slope=-1.0, env="Reacher-v5")
    final = final_returns([up, down], at=100_000, upside_down=False)
    with pytest.raises(InputError, match="no target for Reacher-v5"):
        steps_to_return([up, down], ["Swimmer-v5=5"], final=final)
    with pytest.raises(InputError, match="'dac': no run of that row"):
        steps_to_return([up, down], ["dac"], final=final)
    with pytest.raises(InputError, match="mean final return on Reacher-v5 is negative"):
        steps_to_return([up, down], ["0.9*ppo"], final=final)
    frame = steps_to_return([up, down], ["ppo"], final=final)  # the row's own final return
    assert np.isfinite(frame["steps"]).all()
    assert parse_steps_to(["Reacher-v5=-4.6", "0.9*ppo"]) == ({"Reacher-v5": -4.6}, (0.9, "ppo"))


def test_rl_table_prints_the_steps_table_on_request(tmp_path):
    from typer.testing import CliRunner

    from seqpgm.cli import app

    runs = [str(_linear_run(tmp_path / name, "ppo", seed, 1.0)) for seed, name in enumerate("ab")]
    args = ["rl", "table", *runs, "--at", "100000"]
    plain = CliRunner().invoke(app, args)
    assert plain.exit_code == 0, plain.output
    assert "Steps to" not in plain.output
    result = CliRunner().invoke(app, [*args, "--steps-to", "Swimmer-v5=40"])
    assert result.exit_code == 0, result.output
    assert "Steps to the target return (Swimmer-v5 40)" in result.output
    assert "| ppo | **50k ± 0k** (2 of 2) |" in result.output
    bad = CliRunner().invoke(app, [*args, "--steps-to", "40", "--steps-to", "50"])
    assert bad.exit_code != 0 and "a second default target" in str(bad.exception)


def test_the_committed_table31_evidence_rebuilds_its_table():
    """evidence/table31 holds finished runs of experiments/table31.toml: each reads back as a
    run of 1M steps, and the table and its steps-to table build from them alone."""
    from pathlib import Path

    from seqpgm.rl.analysis import results_table
    from seqpgm.sweep.plan import sweep_run_dirs

    evidence = Path(__file__).resolve().parents[2] / "evidence" / "table31"
    runs = sweep_run_dirs([evidence])
    assert runs and all((run / "progress.csv").is_file() for run in runs)
    final = final_returns(runs, at=1_000_000, upside_down=False)
    assert final["reached"].all() and final["final_return"].notna().all()
    assert set(final["env"]) <= {"HalfCheetah-v5", "Swimmer-v5", "HumanoidStandup-v5", "Reacher-v5"}
    assert "| sa |" in results_table(final)
    targets = [f"{env}=0" for env in set(final["env"])]  # every env's column, whatever it holds
    assert "Steps to the target return" in steps_to_table(steps_to_return(runs, targets, final))
