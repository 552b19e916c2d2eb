"""Sweeps: config expansion, run names, skip / resume, retry-once, signals, both backends."""

from __future__ import annotations

import fcntl
import glob
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from seqpgm.cli import app
from seqpgm.errors import (
    ConfigError,
    DependencyError,
    InputError,
    InterruptedRunError,
    SeqpgmError,
)
from seqpgm.sweep import SweepPlan, SweepRun, run_name, run_sweep
from seqpgm.sweep.rl import plan_rl_sweep

ROOT = Path(__file__).resolve().parents[1]
SEQPGM = [sys.executable, "-m", "seqpgm"]

TINY = """
[grid]
envs = ["InvertedPendulum-v5"]
algos = ["ppo", "sa"]
seeds = [0, 1]
steps = 2000
checkpoint_every = 1

[hparams]
rollout_length = 256
epochs = 2
"""
TINY_RUNS = [f"InvertedPendulum-v5_{algo}_s{seed}" for seed in (0, 1) for algo in ("ppo", "sa")]


def _write(path: Path, text: str) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


# -- fake runs: the engine on real worker processes, without training anything ------------------


def fake_train(run_dir: Path, echo, *, mode: str) -> None:
    """A worker target whose behaviour the test picks."""
    tried = run_dir / "tried"
    first = not tried.exists()
    tried.write_text("1")
    if mode == "die" or (mode == "die_once" and first):
        os.kill(os.getpid(), signal.SIGKILL)
    if mode == "error":
        raise RuntimeError("a bug")
    if mode == "bad_input":
        raise ConfigError("a bad value")
    if mode == "wait_for_stop":
        from seqpgm._util.interrupt import stop_requests

        with stop_requests() as stop:
            (run_dir / "started").write_text("1")
            while stop.signal_number is None:
                time.sleep(0.05)
        (run_dir / "saved").write_text("1")
        raise InterruptedRunError("stopped", stop.signal_number)
    (run_dir / "final").write_text("1")


def _fake_results(run_dir: Path) -> dict[str, object]:
    return {"final": (run_dir / "final").exists()}


def fake_planner(modes: dict[str, str]):
    def plan(config: Path, out: Path) -> SweepPlan:
        runs = [
            SweepRun(
                name, f"{__name__}:fake_train", {"mode": mode}, 1, (out / name / "final").exists()
            )
            for name, mode in modes.items()
        ]
        return SweepPlan(runs, ("final",), _fake_results, source="fake")

    return plan


def stoppable_sweep(out: str) -> None:
    """``python -c`` entry of the SIGTERM test: a sweep of two runs that wait for a signal."""
    planner = fake_planner({"a": "wait_for_stop", "b": "wait_for_stop", "c": "ok"})
    try:
        run_sweep("fake.toml", out, planner, workers=2, echo=lambda line: None)
    except InterruptedRunError as exc:
        sys.exit(128 + exc.signal_number)


def _records(out: Path) -> dict[str, dict]:
    summary = json.loads((out / ".sweep" / "summary.json").read_text())
    return {run["name"]: run for run in summary["runs"]}


def test_a_worker_killed_once_is_retried_and_one_killed_twice_is_reported(tmp_path):
    modes = {"once": "die_once", "always": "die", "bug": "error", "input": "bad_input", "ok": "ok"}
    lines: list[str] = []
    with pytest.raises(SeqpgmError, match=r"3 of 5 runs did not finish \(always, bug, input\)"):
        run_sweep("fake.toml", tmp_path, fake_planner(modes), workers=2, echo=lines.append)
    records = _records(tmp_path)
    assert records["once"]["status"] == "finished" and records["once"]["attempts"] == 2
    assert records["always"]["status"] == "died" and records["always"]["attempts"] == 2
    assert "killed by SIGKILL" in records["always"]["error"]
    assert records["bug"]["status"] == "failed" and records["bug"]["attempts"] == 2
    # an error in the user's input fails the same way twice: no retry
    assert records["input"]["status"] == "failed" and records["input"]["attempts"] == 1
    assert records["input"]["error"] == "a bad value"
    assert records["ok"] == {**records["ok"], "status": "finished", "attempts": 1, "final": True}
    assert any("once died: its worker process killed by SIGKILL; retrying" in x for x in lines)
    log = (tmp_path / ".sweep" / "logs" / "bug.log").read_text()
    assert "RuntimeError: a bug" in log and "Traceback" in log
    table = lines[-2]
    assert table.splitlines()[0].split() == ["run", "status", "attempts", "final", "wall_s"]

    # the next call skips what finished and tries the rest again
    lines.clear()
    with pytest.raises(SeqpgmError, match="3 of 5"):
        run_sweep("fake.toml", tmp_path, fake_planner(modes), workers=2, echo=lines.append)
    assert _records(tmp_path)["once"]["status"] == "done"
    assert lines[0].endswith("2 finished already, 3 to train on the local backend")


def test_sigterm_stops_the_runs_after_they_save_and_a_second_call_finishes(tmp_path):
    out = tmp_path / "sweep"
    code = f"from tests.test_sweep import stoppable_sweep; stoppable_sweep({str(out)!r})"
    sweep = subprocess.Popen([sys.executable, "-c", code], cwd=ROOT)
    deadline = time.monotonic() + 60
    while not all((out / name / "started").exists() for name in "ab"):
        assert time.monotonic() < deadline and sweep.poll() is None
        time.sleep(0.1)
    sweep.send_signal(signal.SIGTERM)
    assert sweep.wait(60) == 128 + signal.SIGTERM
    records = _records(out)
    assert [records[n]["status"] for n in "abc"] == ["interrupted", "interrupted", "not started"]
    assert (out / "a" / "saved").exists() and (out / "b" / "saved").exists()
    assert not (out / "c").exists()

    run_sweep("fake.toml", out, fake_planner(dict.fromkeys("abc", "ok")), echo=lambda x: None)
    assert {r["status"] for r in _records(out).values()} == {"finished"}


# -- the RL planner --------------------------------------------------------------------------------


def test_run_names_are_readable_and_path_safe():
    assert run_name("HalfCheetah-v5", "sa", "s0") == "HalfCheetah-v5_sa_s0"
    assert run_name("dmc:cheetah/run", "ppo", "s12") == "dmc-cheetah-run_ppo_s12"


def test_a_config_expands_into_one_run_per_env_algo_and_seed(tmp_path):
    config = _write(
        tmp_path / "grid.toml",
        """
[grid]
envs = ["InvertedPendulum-v5", "Hopper-v5"]
algos = ["ppo", "sa"]
seeds = [3, 4]
steps = 5000
snapshot_every = 1000

[num_envs]
"Hopper-v5" = 2

[num_envs_by_algo]
ppo = 1

[hparams]
rollout_length = 128
[hparams.sa]
num_skills = 3
rollout_length = 64
""",
    )
    plan = plan_rl_sweep(config, tmp_path / "out")
    # seed by seed: a grid stopped early has every (env, algo) once
    assert [run.name for run in plan.runs][:4] == [
        "InvertedPendulum-v5_ppo_s3",
        "InvertedPendulum-v5_sa_s3",
        "Hopper-v5_ppo_s3",
        "Hopper-v5_sa_s3",
    ]
    assert len(plan.runs) == 8 and not any(run.finished for run in plan.runs)
    runs = {run.name: run for run in plan.runs}
    hopper_sa = runs["Hopper-v5_sa_s4"]
    assert hopper_sa.arguments == {
        "algo": "sa",
        "env": "Hopper-v5",
        "seed": 4,
        "steps": 5000,
        "num_envs": 2,
        "hparams": {"rollout_length": 64, "num_skills": 3},
        "preset": None,
        "snapshot_every": 1000,
        "checkpoint_every": 5,
    }
    assert hopper_sa.cpus == 2
    assert runs["Hopper-v5_ppo_s4"].arguments["num_envs"] == 1  # [num_envs_by_algo] wins
    assert runs["Hopper-v5_ppo_s4"].arguments["hparams"] == {"rollout_length": 128}
    assert runs["InvertedPendulum-v5_sa_s3"].arguments["num_envs"] == 1
    assert not (tmp_path / "out").exists()  # planning writes nothing


def test_the_experiments_read_unchanged(tmp_path):
    plan = plan_rl_sweep(ROOT / "experiments" / "mujoco.toml", tmp_path / "out")
    assert len(plan.runs) == 10 * 7 * 10
    runs = {run.name: run for run in plan.runs}
    # the thesis form of SA on 1 env; the author's form with the author's worker counts
    assert runs["HalfCheetah-v5_sa_s9"].arguments["num_envs"] == 1
    assert runs["HalfCheetah-v5_sa+author_s9"].arguments["num_envs"] == 4
    assert runs["Swimmer-v5_sa+author_s9"].arguments["num_envs"] == 1
    assert runs["HalfCheetah-v5_sa+author_s9"].arguments["preset"] == "author"
    assert runs["HalfCheetah-v5_ppo_s9"].arguments["num_envs"] == 1
    assert runs["Swimmer-v5_oc_s0"].arguments["num_envs"] == 4
    assert {run.arguments["steps"] for run in plan.runs} == {1_000_000}

    plan = plan_rl_sweep(ROOT / "experiments" / "table31.toml", tmp_path / "out")
    runs = {run.name: run.arguments for run in plan.runs}
    # 4 tasks: sa and ppo seeds 0-2, the presets and the option baselines seeds 0-1
    assert len(runs) == 4 * (2 * 3 + 7 * 2)
    assert runs["Reacher-v5_sa_s2"]["hparams"] == {} and "Reacher-v5_oc_s2" not in runs
    assert runs["HumanoidStandup-v5_dac+upstream_s1"]["hparams"]["log_prob"] == (
        "density_plus_1e-5"
    )
    assert runs["HalfCheetah-v5_sa+author_s0"]["num_envs"] == 4

    plan = plan_rl_sweep(ROOT / "experiments" / "dmc_transfer.toml", tmp_path / "out")
    assert len(plan.runs) == 6 * 6 * 10
    runs = {run.name: run for run in plan.runs}
    assert runs["dmc-transfer-cheetah_dac_s0"].arguments["hparams"] == {"activation": "relu"}
    assert runs["dmc-transfer-walker2_sa_s9"].arguments["hparams"] == {}


GRID = '[grid]\nenvs = ["InvertedPendulum-v5"]\nalgos = ["ppo"]\nseeds = [0]\nsteps = 100\n'


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('[grid]\nenvs = ["InvertedPendulum-v5"]\nalgos = ["ppo"]\nsteps = 100\n', "needs seeds"),
        (GRID + "step = 3\n", r"unknown key 'step' \(did you mean 'steps'\?\)"),
        (GRID + "[hparam]\n", r"unknown table 'hparam' \(did you mean 'hparams'\?\)"),
        (GRID.replace('["ppo"]', '["ppo", "td3"]'), "unknown algorithm 'td3'"),
        (GRID.replace("InvertedPendulum-v5", "InvertedPendulum-v9"), "did you mean"),
        (GRID.replace("[0]", "[0, 0]"), "more than once"),
        (GRID.replace("= 100", "= 0"), r"grid.steps must be an integer ≥ 1"),
        (GRID + "[hparams]\nrollout_lenght = 3\n", r"hyper-parameters of ppo .*rollout_length"),
        (GRID + "[hparams]\nepochs = 0\n", "epochs must be a positive integer"),
        (GRID + "[hparams.sa]\nnum_skills = 2\n", "unknown entry of the grid 'sa'"),
        (GRID + '[num_envs]\n"Hopper-v5" = 2\n', "unknown grid name 'Hopper-v5'"),
        (GRID.replace('["ppo"]', '["ppo+upstrem"]'), "unknown preset 'upstrem'"),
        (GRID.replace('["ppo"]', '["ppo+author"]'), "preset 'author' is for sa, not 'ppo'"),
        (GRID + "[seeds_by_algo]\nsa = [0]\n", "unknown grid name 'sa'"),
        (GRID + "[seeds_by_algo]\nppo = [-1]\n", "seeds_by_algo.'ppo' must be"),
        ("[grid\n", "not valid TOML"),
        (GRID.replace('"InvertedPendulum-v5"', '"dmc:a/b", "dmc-a/b"'), "same run directory"),
    ],
)
def test_bad_configs_are_refused_before_any_run(tmp_path, text, message):
    config = _write(tmp_path / "bad.toml", text)
    with pytest.raises(ConfigError, match=message):
        run_sweep(config, tmp_path / "out", plan_rl_sweep)
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    ("options", "message"),
    [
        ({"workers": 0}, r"--workers must be an integer ≥ 1"),
        ({"address": "ray://head:10001"}, "it needs --backend ray"),
        ({"backend": "slurm"}, "--backend must be one of local, ray"),
    ],
)
def test_bad_options_are_refused(tmp_path, options, message):
    config = _write(tmp_path / "grid.toml", GRID)
    with pytest.raises(InputError, match=message):
        run_sweep(config, tmp_path / "out", plan_rl_sweep, **options)


def test_the_command_line_reports_a_bad_option_in_one_line(tmp_path):
    config = _write(tmp_path / "grid.toml", GRID)
    command = [*SEQPGM, "rl", "sweep", str(config), "--out", str(tmp_path / "out")]
    result = subprocess.run([*command, "--workers", "0"], capture_output=True, text=True)
    assert result.returncode == 1
    assert (
        result.stderr == "seqpgm: error: --workers must be an integer ≥ 1 (runs at once), got 0\n"
    )


def test_an_out_that_holds_other_files_or_another_run_is_refused(tmp_path):
    config = _write(tmp_path / "grid.toml", GRID)
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    with pytest.raises(InputError, match=r"holds notes\.txt, which is not a run of this sweep"):
        run_sweep(config, out, plan_rl_sweep)
    (out / "notes.txt").unlink()
    run = out / "InvertedPendulum-v5_ppo_s0"
    run.mkdir()
    settings = {"algo": "ppo", "env": "InvertedPendulum-v5", "seed": 1, "steps": 100}
    settings |= {"num_envs": 1, "hparams": {}, "snapshot_every": 100_000, "checkpoint_every": 5}
    (run / "config.json").write_text(json.dumps(settings))
    with pytest.raises(
        ConfigError, match=r"is a run of other settings: seed = 1 \(the config: 0\)"
    ):
        run_sweep(config, out, plan_rl_sweep)
    (run / "config.json").write_text(json.dumps({**settings, "seed": 0, "steps": 200}))
    with pytest.raises(ConfigError, match="steps may only grow"):
        run_sweep(config, out, plan_rl_sweep)


def test_ray_backend_without_ray_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    config = _write(tmp_path / "grid.toml", GRID)
    with pytest.raises(DependencyError, match=r'pip install "seqpgm\[ray\]"'):
        run_sweep(config, tmp_path / "out", plan_rl_sweep, backend="ray")


# -- the tiny grid of CI, on both backends -------------------------------------------------------


def _update_steps(run_dir: Path) -> list[int]:
    lines = (run_dir / "progress.csv").read_text().splitlines()[1:]
    return [int(line.split(",")[0]) for line in lines if line.split(",")[2] == "update"]


def _wait_until_released(run_dirs: list[Path]) -> None:
    """Until no process holds a run directory (the workers of a killed sweep stop at their next
    update, saving a checkpoint, or finish when that was their last one)."""
    for run_dir in run_dirs:
        if not run_dir.exists():
            continue
        descriptor = os.open(run_dir, os.O_RDONLY)
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX)  # blocks while a worker holds it
        finally:
            os.close(descriptor)


def test_a_killed_sweep_is_finished_by_a_second_call_without_redoing_finished_runs(tmp_path):
    config = _write(tmp_path / "tiny.toml", TINY)
    out = tmp_path / "runs"
    command = [*SEQPGM, "rl", "sweep", str(config), "--out", str(out), "--workers", "2"]
    sweep = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 300
    while not any((out / name / "final.pt").exists() for name in TINY_RUNS):
        assert time.monotonic() < deadline and sweep.poll() is None, sweep.stdout.read()
        time.sleep(0.05)
    sweep.kill()  # SIGKILL: no summary, no goodbye; its workers stop themselves
    sweep.wait()
    sweep.stdout.close()
    _wait_until_released([out / name for name in TINY_RUNS])
    finished = {
        n: (out / n / "final.pt").stat().st_mtime_ns
        for n in TINY_RUNS
        if (out / n / "final.pt").exists()
    }
    assert 1 <= len(finished) < len(TINY_RUNS)

    result = subprocess.run(command, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stdout + result.stderr
    records = _records(out)
    for name in TINY_RUNS:
        expected = "done" if name in finished else "finished"
        assert records[name]["status"] == expected, result.stdout
        assert records[name]["steps"] == 2000 and records[name]["final_return"] > 0
        steps = _update_steps(out / name)
        assert steps == sorted(set(steps)) and steps[-1] == 2000  # no update logged twice
    for name, mtime in finished.items():
        assert (out / name / "final.pt").stat().st_mtime_ns == mtime
    assert f"{len(finished)} finished already" in result.stdout
    assert re.search(r"^InvertedPendulum-v5_sa_s1 +finished +1 +2000 ", result.stdout, re.M)

    # a third call has nothing to do, and the runs tabulate as any runs do
    again = CliRunner().invoke(app, ["rl", "sweep", str(config), "--out", str(out)])
    assert again.exit_code == 0, again.output
    assert "4 finished already, 0 to train" in again.output
    run_dirs = sorted(glob.glob(str(out / "*")))  # as the shell expands runs/*: no .sweep
    table = CliRunner().invoke(app, ["rl", "table", *run_dirs, "--at", "2000"])
    assert table.exit_code == 0, table.output
    assert "| ppo |" in table.output and "(2)" in table.output
    # the sweep's --out itself stands for its runs
    whole = CliRunner().invoke(app, ["rl", "table", str(out), "--at", "2000"])
    assert whole.exit_code == 0 and whole.output == table.output, whole.output
    plot = CliRunner().invoke(app, ["rl", "plot", str(out), "--out", str(tmp_path / "c.png")])
    assert plot.exit_code == 0 and "4 runs" in plot.output, plot.output


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray", reason='Ray is not installed (pip install "seqpgm[ray]")')
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield ray
    ray.shutdown()


def test_the_tiny_grid_on_ray_lands_in_the_same_run_directories(tmp_path, ray_instance):
    config = _write(tmp_path / "tiny.toml", TINY)
    out = tmp_path / "runs"
    records = run_sweep(config, out, plan_rl_sweep, backend="ray", echo=lambda line: None)
    assert [(r.name, r.status, r.attempts) for r in records] == [
        (n, "finished", 1) for n in TINY_RUNS
    ]
    for name in TINY_RUNS:
        assert (out / name / "final.pt").exists() and _update_steps(out / name)[-1] == 2000
        assert "finished" in (out / ".sweep" / "logs" / f"{name}.log").read_text()
    again = run_sweep(config, out, plan_rl_sweep, backend="ray", echo=lambda line: None)
    assert {r.status for r in again} == {"done"}


def test_a_bad_ray_address_is_refused_before_connecting(tmp_path):
    pytest.importorskip("ray", reason='Ray is not installed (pip install "seqpgm[ray]")')
    config = _write(tmp_path / "grid.toml", GRID)
    with pytest.raises(InputError, match="is not a Ray cluster address; give ray://HOST:10001"):
        run_sweep(config, tmp_path / "out", plan_rl_sweep, backend="ray", address="http://head")


def test_a_directory_of_runs_stands_for_its_runs(tmp_path):
    from seqpgm.sweep.plan import sweep_run_dirs

    for name in ("b_run", "a_run"):
        (tmp_path / "evidence" / name).mkdir(parents=True)
        (tmp_path / "evidence" / name / "config.json").write_text("{}")
    (tmp_path / "evidence" / "notes").mkdir()  # not a run: left out
    (tmp_path / "empty").mkdir()
    evidence = tmp_path / "evidence"
    assert sweep_run_dirs([evidence]) == [evidence / "a_run", evidence / "b_run"]
    assert sweep_run_dirs([evidence / "a_run"]) == [evidence / "a_run"]  # a run is itself
    assert sweep_run_dirs([tmp_path / "empty"]) == [tmp_path / "empty"]  # refused later, named
